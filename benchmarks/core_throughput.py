"""Core throughput under the autopilot: simulated seconds per wall second and decisions per
second, for every shipped scenario (not a test; numbers vary with the machine's load).

    python benchmarks/core_throughput.py [--sim-s 300] [--scenarios paper_campus,grid_small,city_large]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from carshare_env.config import load_config, scenario_names
from carshare_env.core.simulator import Simulator


class _CountingSimulator(Simulator):
    """Counts autopilot decisions (CAV route choices at intersections)."""

    decisions = 0

    def autopilot(self, cavs):
        self.decisions += len(cavs)
        return super().autopilot(cavs)


def measure(scenario: str, sim_s: float, seed: int = 0) -> dict:
    cfg = load_config(scenario)
    t0 = time.perf_counter()
    sim = _CountingSimulator(cfg)
    build = time.perf_counter() - t0
    t0 = time.perf_counter()
    sim.reset(seed)
    reset = time.perf_counter() - t0
    sim.decisions = 0
    end = min(sim_s, cfg.horizon_s)
    t0 = time.perf_counter()
    sim.run(until_s=end)
    wall = time.perf_counter() - t0
    return {
        "scenario": scenario, "edges": sim.net.num_edges, "cavs": sim.n_cavs,
        "vehicles": int(sim.traffic.veh.active.sum()), "build_s": build, "reset_s": reset,
        "sim_s": sim.t, "wall_s": wall, "sim_s_per_wall_s": sim.t / wall, "decisions_per_s": sim.decisions / wall,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sim-s", type=float, default=300.0, help="simulated seconds per scenario")
    ap.add_argument("--scenarios", default=",".join(scenario_names()))
    ap.add_argument("--out", default=str(Path(__file__).with_name("results_core.json")))
    args = ap.parse_args()
    rows = [measure(s, args.sim_s) for s in args.scenarios.split(",")]
    print(f"{'scenario':<14}{'edges':>8}{'CAVs':>6}{'veh':>7}{'build s':>9}{'sim s/wall s':>14}{'decisions/s':>13}")
    for r in rows:
        print(f"{r['scenario']:<14}{r['edges']:>8}{r['cavs']:>6}{r['vehicles']:>7}{r['build_s']:>9.2f}"
              f"{r['sim_s_per_wall_s']:>14.1f}{r['decisions_per_s']:>13.0f}")
    Path(args.out).write_text(json.dumps({"numpy": np.__version__, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
