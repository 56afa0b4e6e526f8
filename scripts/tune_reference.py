"""Tune ``informed_aoi_shortest_path``'s ``routing.informed.*`` on a task's train seeds.

    python scripts/tune_reference.py --scenario campus_incidents --seeds 200 \\
        --tune routing.informed.prior_scale=0,0.5,1,2 \\
        --tune routing.informed.structure_scale=0,1,2 \\
        --out docs/results/benchmark/reference_tuning/campus_incidents.csv

One field at a time, in the order given (coordinate descent): each ``--tune`` runs the
evaluator's :func:`~carshare_env.evaluation.cli.tune` per value (the first ``--seeds`` seeds
of the task's **train** range; a config already run for an earlier field is not run again)
with the values chosen so far fixed, and keeps the choice ``tune`` makes (most mean total
deliveries, ties to the lower peak AoI). Each value is also paired by seed against
the tuned rule (``aoi_shortest_path``, run once on the same seeds): the mean difference of
total deliveries with its 95 % percentile bootstrap CI (:func:`carshare_env.benchmark.paired_gap`).
Writes one CSV row per value (``chosen`` marks the kept one) and prints the fields to store
in the task file (``routing.informed``). One worker process (``--workers``, default 1).
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

from carshare_env.benchmark import TUNED_RULE, paired_gap
from carshare_env.config import deep_merge, load_config
from carshare_env.evaluation.cli import DEFAULT_PLUGINS, _importable, parse_set, tune
from carshare_env.evaluation.runner import run_jobs
from carshare_env.evaluation.suite import config_sha256

POLICY = "informed_aoi_shortest_path"
COLUMNS = (
    "scenario",
    "key",
    "value",
    "fixed",
    "seeds",
    "n",
    "informed",
    "rule",
    "diff",
    "diff_lo",
    "diff_hi",
    "rel_pct",
    "rel_lo_pct",
    "rel_hi_pct",
    "chosen",
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--seeds", type=int, default=200, help="train seeds per value (>= 20)")
    ap.add_argument("--tune", action="append", default=[], metavar="KEY=V1,V2,...")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--out", required=True, help="CSV file (appended to if it exists)")
    args = ap.parse_args(argv)
    if args.seeds < 20:
        print(f"--seeds must be at least 20, got {args.seeds}", file=sys.stderr)
        return 2
    if not args.tune:
        print("--tune names no field", file=sys.stderr)
        return 2
    overrides = parse_set(args.set)
    plugins = _importable(DEFAULT_PLUGINS)
    base = load_config(args.scenario, overrides)
    seeds = list(base.task.seeds.train.seeds(args.seeds))
    rule = run_jobs(base, [TUNED_RULE], seeds, workers=args.workers, plugins=plugins)
    rule_tasks = [float(r.summary["total_tasks"]) for r in rule]
    print(
        f"{args.scenario}: rule {sum(rule_tasks) / len(rule_tasks):.3f} on train seeds"
        f" {seeds[0]}-{seeds[-1]}",
        flush=True,
    )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    new = not out.is_file()
    fixed: dict[str, str] = {}
    cache: dict[str, dict] = {}
    with out.open("a", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=COLUMNS)
        if new:
            writer.writeheader()
        for spec in args.tune:
            key, _, values = spec.partition("=")
            vals = [v for v in values.split(",") if v]
            here = deep_merge(overrides, parse_set([f"{k}={v}" for k, v in fixed.items()]))
            rows = []
            for v in vals:  # a config already run (an earlier key's choice) is not run again
                cfg = load_config(args.scenario, deep_merge(here, parse_set([f"{key}={v}"])))
                done = cache.get(config_sha256(cfg))
                if done is None:
                    (done,) = tune(
                        args.scenario,
                        key,
                        [v],
                        n_seeds=args.seeds,
                        policy=POLICY,
                        overrides=here,
                        workers=args.workers,
                        progress=None,
                    )["results"]
                    cache[config_sha256(cfg)] = done
                rows.append({**done, "value": v})
            # the evaluator's choice (cli.tune): most deliveries, then the lower peak AoI
            best = min(
                range(len(rows)),
                key=lambda i: (
                    -round(rows[i]["total_tasks"], 9),
                    round(rows[i]["peak_mean_aoi_s"], 9),
                    i,
                ),
            )
            res = {"results": rows, "chosen": rows[best]["value"]}
            for row in res["results"]:
                g = paired_gap(rule_tasks, row["per_seed_total_tasks"])
                rec = {
                    "scenario": args.scenario,
                    "key": key,
                    "value": row["value"],
                    "fixed": ";".join(f"{k}={v}" for k, v in fixed.items()),
                    "seeds": f"{seeds[0]}-{seeds[-1]}",
                    "n": g["n"],
                    "informed": f"{g['other_mean']:.3f}",
                    "rule": f"{g['base_mean']:.3f}",
                    "diff": f"{g['diff']:+.3f}",
                    "diff_lo": f"{g['diff_ci95'][0]:+.3f}",
                    "diff_hi": f"{g['diff_ci95'][1]:+.3f}",
                    "rel_pct": f"{100 * g['rel']:+.2f}",
                    "rel_lo_pct": f"{100 * g['rel_ci95'][0]:+.2f}",
                    "rel_hi_pct": f"{100 * g['rel_ci95'][1]:+.2f}",
                    "chosen": row["value"] == res["chosen"],
                }
                writer.writerow(rec)
                fh.flush()
                print(
                    f"  {key}={row['value']}: {rec['informed']} ({rec['diff']}"
                    f" [{rec['diff_lo']}, {rec['diff_hi']}], {rec['rel_pct']} %)",
                    flush=True,
                )
            fixed[key] = str(res["chosen"])
            print(f"  chose {key}={res['chosen']}", flush=True)
    print("store in the task file: " + ", ".join(f"{k}={v}" for k, v in fixed.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
