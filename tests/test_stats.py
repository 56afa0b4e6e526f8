"""Paired statistics on hand-made inputs: a known difference, degenerate data, one seed,
determinism."""

import json

import jsonschema
import numpy as np
import pytest

from carshare_env.evaluation import stats
from carshare_env.evaluation.outputs import schema, summary_markdown
from carshare_env.evaluation.runner import mean_ci95

# congestion-phase peak mean AoI [s] of docs/results/paper_campus, seeds 0-4
AOI = [69.56756756756755, 72.43243243243245, 66.0, 75.86486486486484, 188.89189189189187]
SP = [
    98.83783783783781,
    100.18918918918916,
    100.10810810810813,
    109.97297297297303,
    188.89189189189187,
]


def test_known_paired_difference_and_its_percentile_interval():
    st = stats.paired_difference(SP, AOI, "lower")
    assert st["n"] == 5 and st["direction"] == "lower"
    assert st["mean_diff"] == pytest.approx(-25.0486, abs=1e-3)
    assert st["ci95"] == pytest.approx(
        [-33.14, -12.37], abs=0.01
    )  # the bootstrap percentile interval
    assert st["relative_change"] == pytest.approx(np.mean(AOI) / np.mean(SP) - 1)
    assert (st["wins"], st["ties"], st["losses"]) == (4, 1, 0)  # lower is better; seed 4 ties
    assert st["prob_improvement"] == pytest.approx(0.9)
    assert st["note"] is None


def test_a_constant_shift_is_found_exactly():
    base = [10.0, 12.0, 9.0, 15.0]
    st = stats.paired_difference(base, [b + 2.0 for b in base], "higher")
    assert st["mean_diff"] == pytest.approx(2.0) and st["ci95"] == pytest.approx([2.0, 2.0])
    assert (st["wins"], st["ties"], st["losses"]) == (4, 0, 0) and st["prob_improvement"] == 1.0
    assert "equal" in st["note"]


def test_direction_decides_wins():
    assert stats.paired_difference([1, 1, 1], [2, 0, 1], "higher")["wins"] == 1
    lower = stats.paired_difference([1, 1, 1], [2, 0, 1], "lower")
    assert (lower["wins"], lower["ties"], lower["losses"]) == (1, 1, 1) and lower[
        "prob_improvement"
    ] == 0.5
    none = stats.paired_difference([1, 1, 1], [2, 0, 1], "none")
    assert none["wins"] is None and none["prob_improvement"] is None and none["ci95"] is not None


def test_degenerate_data_give_the_point_and_a_note_never_nan():
    st = stats.paired_difference([14, 14, 14], [14, 14, 14], "higher")
    assert st["mean_diff"] == 0.0 and st["ci95"] == [0.0, 0.0] and st["relative_ci95"] == [0.0, 0.0]
    assert (st["wins"], st["ties"], st["losses"]) == (0, 3, 0) and st["prob_improvement"] == 0.5
    assert st["note"]
    zero = stats.paired_difference([0, 0, 0], [0, 1, 0], "higher")  # baseline mean 0: no ratio
    assert (
        zero["relative_change"] is None
        and zero["relative_ci95"] is None
        and "baseline mean is 0" in zero["note"]
    )
    text = json.dumps([st, zero], allow_nan=False)  # raises on NaN / inf
    assert "NaN" not in text


def test_one_seed_has_no_interval():
    st = stats.paired_difference([3.0], [5.0], "higher")
    assert st["mean_diff"] == 2.0 and st["ci95"] is None and st["relative_ci95"] is None
    assert st["prob_improvement_ci95"] is None and "one paired seed" in st["note"]
    assert mean_ci95([2.0]) == {"mean": 2.0, "ci95": [None, None]}


def test_missing_values_drop_their_seed():
    st = stats.paired_difference([1.0, None, 3.0], [2.0, 5.0, float("nan")], "higher")
    assert st["n"] == 1 and st["mean_diff"] == 1.0
    empty = stats.paired_difference([None], [1.0], "higher")
    assert empty["n"] == 0 and empty["mean_diff"] is None and empty["note"]


def test_same_inputs_give_the_same_numbers():
    a = [stats.paired_difference(SP, AOI, "lower") for _ in range(2)]
    assert a[0] == a[1]
    b = [
        stats.normalised_score([15, 15, 14, 15], [14, 13, 13, 14], [16, 15, 16, 15])
        for _ in range(2)
    ]
    assert b[0] == b[1]


def test_normalised_score_zero_one_and_between():
    zero, one = [10, 11, 10, 12, 11], [14, 15, 15, 16, 15]
    assert stats.normalised_score(zero, zero, one)["score"] == pytest.approx(0.0)
    assert stats.normalised_score(one, zero, one)["score"] == pytest.approx(1.0)
    mid = stats.normalised_score([12, 13, 12, 14, 13], zero, one)  # mean 12.8 on 10.8 -> 15.0
    assert mid["score"] == pytest.approx(2.0 / 4.2)
    lo, hi = mid["ci95"]
    assert lo <= mid["score"] <= hi


def test_normalised_score_is_na_where_the_gap_interval_includes_zero():
    st = stats.normalised_score([12, 13, 12], [10, 12, 11], [11, 11, 12])  # gap +1, -1, +1
    assert st["score"] is None and st["ci95"] is None and "includes 0" in st["note"]
    assert stats.normalised_score([1], [0], [2])["score"] is None  # one seed: no gap interval


def test_iqm_is_stratified_over_tasks():
    assert stats.iqm(np.array([0.0, 1.0, 2.0, 3.0, 100.0, -100.0, 1.5, 2.5])) == pytest.approx(1.75)
    task = ([12, 13, 12, 14, 13], [10, 11, 10, 12, 11], [14, 15, 15, 16, 15])
    one = stats.iqm_normalised_scores([task])
    two = stats.iqm_normalised_scores([task, task])
    assert one["iqm"] == pytest.approx(two["iqm"]) and two["tasks"] == 2
    assert two["ci95"][0] <= two["iqm"] <= two["ci95"][1]
    # twice the tasks, resampled independently: a narrower interval
    assert two["ci95"][1] - two["ci95"][0] < one["ci95"][1] - one["ci95"][0]


def _metrics(per_policy: dict[str, list[int]]) -> dict:
    seeds = list(range(len(next(iter(per_policy.values())))))
    return {
        "schema_version": stats.SCHEMA_VERSION,
        "scenario": "hand",
        "seeds": seeds,
        "phases": [{"name": "normal", "start_s": 0.0, "end_s": 60.0}],
        "policies": {
            name: {
                "phases": {
                    "normal": {
                        k: mean_ci95(v)
                        for k in ("throughput_tasks_per_min", "peak_mean_aoi_s", "mean_aoi_s")
                    }
                },
                "total_tasks": mean_ci95(v),
                "mean_task_time_s": mean_ci95(v),
                "mean_travel_time_s": mean_ci95(v),
                "empty_km": mean_ci95(v),
                "per_seed": [
                    {
                        "seed": s,
                        "total_tasks": x,
                        "mean_task_time_s": 1.0,
                        "empty_km": 2.0,
                        "phases": {
                            "normal": {
                                "throughput_tasks_per_min": x / 1.0,
                                "peak_mean_aoi_s": 50.0 - x,
                                "mean_aoi_s": 20.0,
                            }
                        },
                    }
                    for s, x in zip(seeds, v)
                ],
            }
            for name, v in per_policy.items()
        },
    }


def test_metrics_document_gets_paired_and_score_sections_that_match_the_schema():
    m = stats.add_statistics(
        _metrics(
            {"rule": [10, 11, 10, 12], "other": [12, 12, 11, 13], "ceiling": [14, 15, 15, 16]}
        ),
        zero="rule",
        one="ceiling",
    )
    jsonschema.validate(m, schema())
    paired = m["paired"]
    assert paired["baseline"] == "rule" and set(paired["policies"]) == {"other", "ceiling"}
    assert paired["interval"] == "percentile bootstrap" and paired["resamples"] == 10_000
    assert (
        paired["directions"]["peak_mean_aoi_s"] == "lower"
        and paired["directions"]["total_tasks"] == "higher"
    )
    assert paired["policies"]["other"]["total_tasks"]["mean_diff"] == pytest.approx(1.25)
    aoi = paired["policies"]["other"]["phases"]["normal"]["peak_mean_aoi_s"]
    assert aoi["mean_diff"] == pytest.approx(-1.25) and aoi["wins"] == 4  # lower AoI wins
    assert m["normalised_score"]["policies"]["other"]["score"] == pytest.approx(1.25 / 4.25)
    text = summary_markdown(m)
    assert (
        "## Paired against rule" in text
        and "percentile bootstrap" in text
        and "## Normalised delivery score" in text
    )
    assert "paper:" not in text  # the paper's rows only with evaluation.paper_reference
    assert "paper: proposal" in summary_markdown(m, paper_reference=True)


def test_one_seed_document_says_n_a():
    m = stats.add_statistics(_metrics({"a": [3], "b": [4]}))
    jsonschema.validate(m, schema())
    assert m["paired"]["policies"]["b"]["total_tasks"]["ci95"] is None
    assert m["policies"]["a"]["total_tasks"]["ci95"] == [None, None]
    text = summary_markdown(m)
    assert "+1.0 n/a" in text and "3.0 [n/a]" in text


def test_identical_inputs_give_an_identical_document():
    per_policy = {
        "rule": [10, 11, 10, 12, 9],
        "other": [12, 12, 11, 13, 9],
        "ceiling": [14, 15, 15, 16, 12],
    }
    docs = [
        json.dumps(stats.add_statistics(_metrics(per_policy), zero="rule", one="ceiling"))
        for _ in range(2)
    ]
    roundtrip = json.loads(json.dumps(_metrics(per_policy)))  # as the Ray path sees its inputs
    docs.append(json.dumps(stats.add_statistics(roundtrip, zero="rule", one="ceiling")))
    assert docs[0] == docs[1] == docs[2]


def test_iqm_of_relative_paired_differences():
    # per seed (x - b) / mean(b): task 1 gives 0.1 each, task 2 gives 0.5 each; 4 + 4 values pooled
    st = stats.iqm_relative_differences(
        [([11, 11, 11, 11], [10, 10, 10, 10]), ([3, 3, 3, 3], [2, 2, 2, 2])]
    )
    assert st["iqm"] == pytest.approx(0.3) and st["tasks"] == 2
    assert st["ci95"] == pytest.approx(
        [0.3, 0.3]
    )  # no spread within a task: every resample is the same
    assert stats.iqm_relative_differences([([1], [2])])["ci95"] is None
