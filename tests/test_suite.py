"""The suite command on a tiny test suite: layout, leaderboard, resume, the policy file, the CLI."""

import json

import carshare_baselines  # noqa: F401  fills the registry
import jsonschema
import pytest
import yaml

from carshare_env import benchmark
from carshare_env.config import ConfigError, load_config
from carshare_env.evaluation import suite
from carshare_env.evaluation.cli import main
from carshare_env.evaluation.outputs import schema

REFS = (
    "random",
    "aoi_shortest_path",
)  # stand-ins for the tuned rule and the perfect-information rule


def _task_yaml(path, name, task_id, extra=None):
    cfg = load_config(
        "paper_campus",
        {
            "horizon_s": 240,
            "traffic": {
                "warmup_s": 0,
                "volume": [],
                "incidents": [],
                "phases": [
                    {"name": "normal", "start_s": 0},
                    {"name": "congestion", "start_s": 120},
                ],
            },
            "task": {
                "id": task_id,
                "version": 0,
                "test_episodes": 3,
                "seeds": {
                    "train": {"start": 1000, "stop": 2000},
                    "validation": {"start": 500, "stop": 600},
                    "test": {"start": 0, "stop": 10},
                },
            },
            **(extra or {}),
        },
    )
    doc = cfg.model_dump(mode="json")
    doc["name"] = name
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return str(path)


@pytest.fixture
def tiny_suite(tmp_path, monkeypatch):
    a = _task_yaml(tmp_path / "tiny_a.yaml", "tiny_a", "test/TinyA-v0")
    b = _task_yaml(tmp_path / "tiny_b.yaml", "tiny_b", "test/TinyB-v0", {"fleet": {"n_cavs": 2}})
    monkeypatch.setitem(benchmark.SUITES, "tiny-v0", (a, b))
    return "tiny-v0"


def _counting(monkeypatch):
    calls = []
    real = suite._run_one

    def counted(job):
        calls.append(job[:2] + (job[4],))  # (scenario, policy name, seed)
        return real(job)

    monkeypatch.setattr(suite, "_run_one", counted)
    return calls


def test_suite_writes_one_file_per_task_and_policy_and_a_leaderboard(tiny_suite, tmp_path):
    out = tmp_path / "suite"
    board = suite.run_suite(
        tiny_suite, out, ["shortest_path"], workers=1, references=REFS, progress=False
    )
    files = sorted(p.relative_to(out).as_posix() for p in (out / "results").rglob("*.json"))
    assert files == [
        f"results/{t}/{p}.json"
        for t in ("TinyA-v0", "TinyB-v0")
        for p in ("aoi_shortest_path", "random", "shortest_path")
    ]
    doc = json.loads((out / "results" / "TinyA-v0" / "shortest_path.json").read_text())
    assert (
        doc["layout_version"] == 1
        and doc["task_id"] == "test/TinyA-v0"
        and doc["policy"] == "shortest_path"
    )
    assert list(doc["episodes"]) == [
        "0",
        "1",
        "2",
    ]  # the first test_episodes seeds of the test range
    assert {"summary", "tasks", "travel_times_s", "requests"} <= set(doc["episodes"]["0"])
    for t in ("TinyA-v0", "TinyB-v0"):
        metrics = json.loads((out / "tasks" / t / "metrics.json").read_text())
        jsonschema.validate(metrics, schema())
        assert (
            metrics["paired"]["baseline"] == "random"
            and metrics["normalised_score"]["zero"] == "random"
        )
    suite_doc = json.loads((out / "suite.json").read_text())
    assert [t["id"] for t in suite_doc["tasks"]] == ["test/TinyA-v0", "test/TinyB-v0"]
    text = (out / "leaderboard.md").read_text()
    assert "| test/TinyA-v0 | 3 |" in text and "**IQM**" in text and "percentile bootstrap" in text
    assert board["policies"] == ["random", "aoi_shortest_path", "shortest_path"]
    assert set(board["iqm"]) == set(board["policies"]) == set(board["iqm_relative_to_zero"])
    assert board["iqm_relative_to_zero"]["random"]["iqm"] == 0.0  # the rule against itself
    assert "IQM of the paired difference" in text


def test_resume_recomputes_nothing_finished(tiny_suite, tmp_path, monkeypatch):
    out = tmp_path / "suite"
    calls = _counting(monkeypatch)
    first = suite.run_suite(
        tiny_suite, out, ["shortest_path"], quick=True, workers=1, references=REFS, progress=False
    )
    assert len(calls) == 2 * 3 * suite.QUICK_SEEDS
    calls.clear()
    again = suite.run_suite(
        tiny_suite,
        out,
        ["shortest_path"],
        quick=True,
        resume=True,
        workers=1,
        references=REFS,
        progress=False,
    )
    assert calls == [] and again == first
    # drop one finished seed: resume runs exactly that episode, and the leaderboard is the same
    path = out / "results" / "TinyB-v0" / "random.json"
    doc = json.loads(path.read_text())
    del doc["episodes"]["1"]
    path.write_text(json.dumps(doc))
    again = suite.run_suite(
        tiny_suite,
        out,
        ["shortest_path"],
        quick=True,
        resume=True,
        workers=1,
        references=REFS,
        progress=False,
    )
    assert [c[1:] for c in calls] == [("random", 1)] and again == first
    # a full run after the quick one keeps the quick seeds (a prefix of the test seeds)
    calls.clear()
    suite.run_suite(
        tiny_suite, out, ["shortest_path"], resume=True, workers=1, references=REFS, progress=False
    )
    assert sorted({c[2] for c in calls}) == [2]


def test_out_folder_needs_resume_or_overwrite(tiny_suite, tmp_path):
    out = tmp_path / "suite"
    suite.run_suite(tiny_suite, out, [], quick=True, workers=1, references=REFS, progress=False)
    with pytest.raises(ConfigError, match="--resume"):
        suite.run_suite(tiny_suite, out, [], quick=True, workers=1, references=REFS, progress=False)
    with pytest.raises(ConfigError, match="exclude"):
        suite.run_suite(
            tiny_suite,
            out,
            [],
            quick=True,
            resume=True,
            overwrite=True,
            references=REFS,
            progress=False,
        )
    # a results file written for another policy spec is not silently reused
    path = out / "results" / "TinyA-v0" / "random.json"
    doc = json.loads(path.read_text())
    doc["spec"] = "something_else"
    path.write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match="another spec"):
        suite.run_suite(
            tiny_suite, out, [], quick=True, resume=True, workers=1, references=REFS, progress=False
        )
    (out / "results" / "TinyA-v0" / "stale.json").write_text("{}")
    (out / "notes.txt").write_text("mine")
    suite.run_suite(
        tiny_suite, out, [], quick=True, overwrite=True, workers=1, references=REFS, progress=False
    )
    assert json.loads(path.read_text())["spec"] == "random"
    assert not (out / "results" / "TinyA-v0" / "stale.json").exists()  # --overwrite starts clean
    assert (out / "notes.txt").read_text() == "mine"  # and leaves other files alone


def test_a_folder_without_suite_results_is_used_as_it_is(tiny_suite, tmp_path):
    out = tmp_path / "suite"
    out.mkdir()
    (out / "README.txt").write_text("notes")
    suite.run_suite(tiny_suite, out, [], quick=True, workers=1, references=REFS, progress=False)
    assert (out / "leaderboard.md").is_file() and (out / "README.txt").is_file()


def test_policy_file_maps_tasks_to_their_policies(tiny_suite, tmp_path):
    pf = tmp_path / "policies.yaml"
    pf.write_text("policies: [shortest_path]\ntasks:\n  TinyB-v0: {oracle: oracle_shortest_path}\n")
    board = suite.run_suite(
        tiny_suite,
        tmp_path / "suite",
        policies_file=pf,
        quick=True,
        workers=1,
        references=REFS,
        progress=False,
    )
    cells = {row["task"]: set(row["cells"]) for row in board["tasks"]}
    assert cells["test/TinyA-v0"] == {"random", "aoi_shortest_path", "shortest_path"}
    assert cells["test/TinyB-v0"] == {"random", "aoi_shortest_path", "shortest_path", "oracle"}
    assert board["iqm"]["oracle"]["skipped_tasks"] == ["test/TinyA-v0"]
    pf.write_text("tasks:\n  NoSuchTask-v0: [shortest_path]\n")
    with pytest.raises(ConfigError, match="unknown task"):
        suite.run_suite(
            tiny_suite,
            tmp_path / "suite2",
            policies_file=pf,
            quick=True,
            references=REFS,
            progress=False,
        )


def test_suite_from_the_command_line(tiny_suite, tmp_path, capsys):
    out = tmp_path / "suite"
    rc = main(
        [
            "--suite",
            tiny_suite,
            "--quick",
            "--policies",
            "shortest_path",
            "--references",
            "random,aoi_shortest_path",
            "--out",
            str(out),
            "--workers",
            "1",
        ]
    )
    assert rc == 0
    printed = capsys.readouterr().out
    assert "leaderboard" in printed and "**IQM**" in printed
    assert (
        len(json.loads((out / "suite.json").read_text())["tasks"][0]["seeds"]) == suite.QUICK_SEEDS
    )
    assert (
        main(
            [
                "--suite",
                tiny_suite,
                "--quick",
                "--out",
                str(out),
                "--references",
                "random,aoi_shortest_path",
            ]
        )
        == 2
    )
    assert "--resume" in capsys.readouterr().err
    assert main(["--suite", tiny_suite, "--set", "horizon_s=60", "--out", str(tmp_path / "x")]) == 2
    assert "does not apply to --suite" in capsys.readouterr().err
    assert main(["--suite", "no-such-suite", "--out", str(tmp_path / "y")]) == 2
    assert (
        main(
            [
                "--suite",
                tiny_suite,
                "--seeds",
                "11",
                "--references",
                "random,aoi_shortest_path",
                "--out",
                str(tmp_path / "w"),
            ]
        )
        == 2
    )  # the test range holds 10
    assert "has 10 test seeds" in capsys.readouterr().err
    assert main(["--quick", "--out", str(tmp_path / "z")]) == 2
