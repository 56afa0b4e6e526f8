"""The learned-policy report scripts: the targets' verdicts, the approach names of run folders."""

import importlib.util
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).resolve().parent.parent / "scripts"


def _load(name):
    spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _entry(d_rel, d_ci, a_rel, a_ci):
    """The paired entries of the deliveries and of the disrupted-window peak AoI."""
    return (
        {"relative_change": d_rel, "relative_ci95": d_ci},
        {"relative_change": a_rel, "relative_ci95": a_ci},
    )


@pytest.mark.parametrize(
    "entry, score, met",
    [
        (_entry(0.04, [0.01, 0.07], 0.0, [-0.01, 0.01]), {"score": 0.35}, {"D", "S", "N"}),
        (_entry(0.04, [-0.01, 0.07], 0.0, [-0.01, 0.01]), None, {"N"}),  # CI includes 0
        (_entry(0.0, [-0.019, 0.02], -0.12, [-0.2, -0.05]), None, {"A", "N"}),
        (_entry(-0.01, [-0.03, 0.01], -0.12, [-0.2, -0.05]), None, set()),  # deliveries inferior
        (_entry(0.0, [-0.01, 0.01], -0.12, [-0.2, 0.01]), None, {"N"}),  # AoI CI crosses 0
    ],
)
def test_target_verdicts(entry, score, met):
    v = _load("learned_targets").verdicts(*entry, score)
    assert {k for k, ok in v.items() if ok} == met


def test_approach_of_a_run_is_its_config_name_without_the_task(tmp_path):
    report = _load("learned_report")
    run = tmp_path / "r"
    run.mkdir()
    (run / "command.txt").write_text(
        "carshare-train --config configs/train/campus_incidents.yaml\n"
    )
    assert report.approach_of(run, "campus_incidents") == "base"
    (run / "command.txt").write_text(
        "carshare-train --config configs/train/campus_incidents_route_aoi.yaml --seed 1\n"
    )
    assert report.approach_of(run, "campus_incidents") == "route_aoi"
