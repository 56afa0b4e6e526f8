"""benchmarks/ab.py's bookkeeping (no timing is asserted): ratios point the stated way, the
verdicts follow the interval, and a worker imports the project from the checkout it is given."""

from __future__ import annotations

import importlib.util

import pytest
from conftest import ROOT

spec = importlib.util.spec_from_file_location("ab", ROOT / "benchmarks" / "ab.py")
ab = importlib.util.module_from_spec(spec)
spec.loader.exec_module(ab)


def test_ratios_are_b_time_over_a_time_for_times_and_rates():
    slower_times = ab.summarize([1.0] * 6, [1.2] * 6, higher_better=False, tolerance=0.05)
    slower_rates = ab.summarize([10.0] * 6, [10 / 1.2] * 6, higher_better=True, tolerance=0.05)
    for s in (slower_times, slower_rates):
        assert s["ratio_median"] == pytest.approx(1.2)
        assert s["verdict"] == "slower"


def test_verdicts_follow_the_interval_and_need_enough_rounds():
    a = [1.0] * 8
    assert ab.summarize(a, [0.9] * 8, False, 0.05)["verdict"] == "faster"
    assert ab.summarize(a, [1.03] * 8, False, 0.05)["verdict"] == "not slower"
    assert ab.summarize(a, [0.9, 1.2] * 4, False, 0.05)["verdict"] == "undecided"
    few = ab.summarize(a[:3], [2.0] * 3, False, 0.05)
    assert few["verdict"].startswith("none") and few["ratio_median"] == 2.0


def test_a_worker_imports_the_project_from_its_checkout():
    side = ab.Side("A", ROOT, cpu=None)
    try:
        info = side.ask(cmd="info")
    finally:
        side.close()
    assert info["inside"], info
    assert set(info["files"]) == {"carshare_env", "carshare_baselines", "carshare_agents"}
    assert all(f.startswith(str(ROOT)) for f in info["files"].values())
