"""The paper's comparison on the core alone: AoI-aware routing (β > 0) against the
conventional shortest path (β = 0), both under the core's autopilot, over seeds.

    python -m carshare_env.paper --scenario paper_campus --seeds 5

Prints the paper's two tables: delivery rate [tasks/min] and peak spatial mean AoI [s] per
traffic phase, as mean ± std over seeds, and the change in total tasks.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from carshare_env.config import load_config, parse_set
from carshare_env.core.simulator import Simulator


def run_seeds(scenario: str, beta: float, seeds: list[int], overrides: dict | None = None) -> list[dict]:
    cfg = load_config(scenario, {**(overrides or {}), "routing": {**(overrides or {}).get("routing", {}), "beta": beta}})
    sim = Simulator(cfg)
    out = []
    for seed in seeds:
        sim.reset(seed)
        sim.run()
        out.append(sim.summary())
    return out


def compare(scenario: str = "paper_campus", seeds: int = 5, seed_offset: int = 0, beta: float | None = None,
            overrides: dict | None = None) -> dict:
    cfg = load_config(scenario, overrides)
    beta = cfg.routing.beta if beta is None else beta
    seed_list = list(range(seed_offset, seed_offset + seeds))
    result = {"scenario": scenario, "seeds": seed_list, "methods": {}}
    for label, b in (("proposal", beta), ("conventional", 0.0)):
        runs = run_seeds(scenario, b, seed_list, overrides)
        phases = list(runs[0]["phases"])
        rows = {}
        for ph in phases:
            rate = np.array([r["phases"][ph]["tasks_per_min"] for r in runs])
            peak = np.array([r["phases"][ph]["peak_mean_aoi_s"] for r in runs])
            rows[ph] = {"tasks_per_min": [float(rate.mean()), float(rate.std())],
                        "peak_mean_aoi_s": [float(peak.mean()), float(peak.std())]}
        total = np.array([r["total_tasks"] for r in runs])
        result["methods"][label] = {"beta": b, "phases": rows, "total_tasks": [float(total.mean()), float(total.std())]}
    p, c = result["methods"]["proposal"], result["methods"]["conventional"]
    result["total_tasks_change_pct"] = 100.0 * (p["total_tasks"][0] / max(c["total_tasks"][0], 1e-9) - 1.0)
    return result


def format_tables(result: dict) -> str:
    lines = []
    methods = result["methods"]
    phases = list(next(iter(methods.values()))["phases"])
    for key, title, fmt in (("tasks_per_min", "Delivery rate [tasks/min]", "{:.2f} ± {:.2f}"),
                            ("peak_mean_aoi_s", "Peak spatial mean AoI [s]", "{:.1f} ± {:.1f}")):
        lines.append(f"\n{title}  ({result['scenario']}, seeds {result['seeds'][0]}..{result['seeds'][-1]})")
        lines.append(f"{'method':<22}" + "".join(f"{ph:>20}" for ph in phases))
        for label, m in methods.items():
            cells = "".join(f"{fmt.format(*m['phases'][ph][key]):>20}" for ph in phases)
            lines.append(f"{label + ' (β=' + format(m['beta'], 'g') + ')':<22}{cells}")
    lines.append(f"\nTotal tasks: proposal {methods['proposal']['total_tasks'][0]:.1f}, conventional"
                 f" {methods['conventional']['total_tasks'][0]:.1f} ({result['total_tasks_change_pct']:+.1f} %)")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="paper_campus", help="shipped scenario name or YAML path")
    ap.add_argument("--seeds", type=int, default=5, help="number of seeds")
    ap.add_argument("--seed-offset", type=int, default=0, help="first seed")
    ap.add_argument("--beta", type=float, default=None, help="β of the proposal (default: the scenario's)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config field")
    ap.add_argument("--json", default=None, help="also write the result to this JSON file")
    args = ap.parse_args(argv)
    result = compare(args.scenario, args.seeds, args.seed_offset, args.beta, parse_set(args.set))
    print(format_tables(result))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(result, fh, indent=2)


if __name__ == "__main__":
    main()
