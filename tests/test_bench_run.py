"""benchmarks/run.py's instruments (no timing is asserted): P3's breakdown wraps functions
that exist where the code calls them, so that moving one fails here, not in CI's smoke run."""

from __future__ import annotations

import importlib.util

from conftest import ROOT

spec = importlib.util.spec_from_file_location("bench_run", ROOT / "benchmarks" / "run.py")
bench_run = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bench_run)


def test_p3_breakdown_times_routing_and_restores_what_it_wrapped():
    from carshare_env.core import routing_kernels

    before = routing_kernels.decision_costs, routing_kernels.autopilot_in_loop
    out = bench_run.p3_breakdown(sim_s=3.0)
    assert (routing_kernels.decision_costs, routing_kernels.autopilot_in_loop) == before
    assert out["percent"]["routing"] > 0.0
    assert abs(sum(out["percent"].values()) - 100.0) < 1e-6
