"""Snapshot size and save / load time of the parallel env (``state_dict`` / ``load_state_dict``).

For each scenario: reset, run the autopilot (no-op actions) for ``--warm-s`` simulated seconds,
then time ``env.state_dict()``, ``pickle.dumps`` of it, ``pickle.loads`` and
``env.load_state_dict()`` (the median of ``--repeat`` runs); the size is that of the pickle.

    python benchmarks/snapshot.py [--scenarios paper_campus,city_large] [--warm-s 300] [--repeat 5]
"""

from __future__ import annotations

import argparse
import json
import pickle
import statistics
import time
from pathlib import Path

import carshare_env


def measure(name: str, warm_s: float, repeat: int) -> dict:
    t0 = time.perf_counter()
    env = carshare_env.parallel_env(name)
    build_s = time.perf_counter() - t0
    env.reset(seed=0)
    while env.agents and env.sim.t < warm_s:
        env.step({})
    times: dict[str, list[float]] = {
        "state_dict_s": [],
        "pickle_dumps_s": [],
        "pickle_loads_s": [],
        "load_state_dict_s": [],
    }
    for _ in range(repeat):
        t = time.perf_counter()
        snap = env.state_dict()
        times["state_dict_s"].append(time.perf_counter() - t)
        t = time.perf_counter()
        blob = pickle.dumps(snap, protocol=pickle.HIGHEST_PROTOCOL)
        times["pickle_dumps_s"].append(time.perf_counter() - t)
        t = time.perf_counter()
        back = pickle.loads(blob)
        times["pickle_loads_s"].append(time.perf_counter() - t)
        t = time.perf_counter()
        env.load_state_dict(back)
        times["load_state_dict_s"].append(time.perf_counter() - t)
    sim = env.sim
    return {
        "scenario": name,
        "edges": int(sim.net.num_edges),
        "cavs": int(sim.n_cavs),
        "vehicles": int(sim.traffic.veh.active.sum()),
        "sim_time_s": float(sim.t),
        "build_s": round(build_s, 3),
        "snapshot_bytes": len(blob),
        **{k: statistics.median(v) for k, v in times.items()},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", default="paper_campus,city_large")
    ap.add_argument(
        "--warm-s", type=float, default=300.0, help="[s] simulated time before the snapshot"
    )
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("results_snapshot.json"))
    args = ap.parse_args()
    rows = [measure(name, args.warm_s, args.repeat) for name in args.scenarios.split(",")]
    print(
        f"{'scenario':16s} {'edges':>7s} {'CAVs':>5s} {'bytes':>11s} {'state_dict':>11s}"
        f" {'dumps':>8s} {'loads':>8s} {'load':>8s}"
    )
    for r in rows:
        print(
            f"{r['scenario']:16s} {r['edges']:7d} {r['cavs']:5d} {r['snapshot_bytes']:11,d}"
            f" {r['state_dict_s'] * 1e3:9.2f}ms {r['pickle_dumps_s'] * 1e3:6.2f}ms"
            f" {r['pickle_loads_s'] * 1e3:6.2f}ms {r['load_state_dict_s'] * 1e3:6.2f}ms"
        )
    args.out.write_text(
        json.dumps({"warm_s": args.warm_s, "repeat": args.repeat, "results": rows}, indent=2) + "\n"
    )


if __name__ == "__main__":
    main()
