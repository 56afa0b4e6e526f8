r"""Core throughput under the autopilot: simulated seconds per wall second, for every shipped
scenario (not a test; numbers vary with the machine's load), and the microscopic backend
(highway-env, extra 'micro') next to the default one on paper_campus.

    python benchmarks/core_throughput.py [--sim-s 300] \
        [--scenarios paper_campus,grid_small,city_large] [--no-micro]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from carshare_env.config import load_config, scenario_names
from carshare_env.core.simulator import Simulator


def measure(scenario: str, sim_s: float, seed: int = 0, overrides: dict | None = None) -> dict:
    cfg = load_config(scenario, overrides)
    t0 = time.perf_counter()
    sim = Simulator(cfg)
    build = time.perf_counter() - t0
    t0 = time.perf_counter()
    sim.reset(seed)
    reset = time.perf_counter() - t0
    end = min(sim_s, cfg.horizon_s)
    t0 = time.perf_counter()
    sim.run(until_s=end)
    wall = time.perf_counter() - t0
    return {
        "scenario": scenario,
        "edges": sim.net.num_edges,
        "cavs": sim.n_cavs,
        "vehicles": int(sim.traffic.veh.active.sum()),
        "build_s": build,
        "reset_s": reset,
        "sim_s": sim.t,
        "wall_s": wall,
        "sim_s_per_wall_s": sim.t / wall,
        "backend": cfg.traffic.backend,
    }


def micro_vs_meso(scenario: str = "paper_campus", sim_s: float = 300.0, seed: int = 0) -> dict:
    """Both traffic backends on the same scenario and seed, from t = 0 for ``sim_s`` simulated
    seconds: a row each (as :func:`measure`) and how many times slower the micro backend is.
    The micro row also has ``vehicle_updates_per_s``: highway-env vehicle steps per wall second."""
    meso = measure(scenario, sim_s, seed)
    micro = measure(scenario, sim_s, seed, {"traffic": {"backend": "micro"}})
    cfg = load_config(scenario, {"traffic": {"backend": "micro"}})
    n_sub = max(1, round(cfg.traffic.dt_s / cfg.traffic.micro.step_s))
    micro["vehicle_updates_per_s"] = (
        micro["vehicles"] * n_sub * (micro["sim_s"] / cfg.traffic.dt_s) / micro["wall_s"]
    )
    return {
        "scenario": scenario,
        "sim_s": sim_s,
        "seed": seed,
        "meso": meso,
        "micro": micro,
        "micro_slowdown": meso["sim_s_per_wall_s"] / micro["sim_s_per_wall_s"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sim-s", type=float, default=300.0, help="simulated seconds per scenario")
    ap.add_argument("--scenarios", default=",".join(scenario_names()))
    ap.add_argument("--out", default=str(Path(__file__).with_name("results_core.json")))
    ap.add_argument(
        "--no-micro", action="store_true", help="skip the micro backend row (needs highway-env)"
    )
    args = ap.parse_args()
    rows = [measure(s, args.sim_s) for s in args.scenarios.split(",")]
    micro = None
    if not args.no_micro:
        try:
            import highway_env  # noqa: F401
        except ImportError:
            print("micro row skipped: highway-env is not installed (pip install '.[micro]')")
        else:
            micro = micro_vs_meso("paper_campus", args.sim_s)
            rows.append({**micro["micro"], "scenario": "paper_campus (micro)"})
    print(f"{'scenario':<14}{'edges':>8}{'CAVs':>6}{'veh':>7}{'build s':>9}{'sim s/wall s':>14}")
    for r in rows:
        print(
            f"{r['scenario']:<14}{r['edges']:>8}{r['cavs']:>6}{r['vehicles']:>7}{r['build_s']:>9.2f}"
            f"{r['sim_s_per_wall_s']:>14.1f}"
        )
    if micro is not None:
        print(
            f"micro backend: {micro['micro_slowdown']:.0f}x slower than meso on paper_campus"
            f" ({micro['micro']['vehicle_updates_per_s']:,.0f} vehicle updates/s)"
        )
    doc = {"numpy": np.__version__, "rows": rows}
    if micro is not None:
        doc["micro_vs_meso"] = micro
    Path(args.out).write_text(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
