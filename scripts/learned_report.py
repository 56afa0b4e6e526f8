r"""Validation tables and curves of learned-policy runs on one benchmark task, per approach.

    python scripts/learned_report.py --task campus_incidents \
        --out docs/results/learned/campus_incidents runs/exp/campus_incidents_*_s*

Each run folder is one (approach, training seed): the approach is the training config's name
with the task's prefix removed (``campus_incidents_route_aoi.yaml`` → ``route_aoi``; the task's
own config → ``base``). Everything here is on **validation** seeds (the rows of each run's
``evaluations.jsonl``); test seeds are evaluated separately, once per shipped policy.

Writes into ``--out``:

- ``validation.json`` / ``validation.md``: per run the steps, wall time and agent-steps/s, the
  selected checkpoint (``best_model``) and its validation deliveries and peak mean AoI in the
  disrupted window, relative to the rule (``evaluation.baseline``) on the same seeds;
- ``curves.png``: per approach and seed, the validation deliveries and disrupted-window peak
  mean AoI relative to the rule against training steps (the rule is the line at 0).

The rule's validation means come from running it here on the runs' validation seeds.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

AOI = "disrupted.peak_mean_aoi_s"


def approach_of(run: Path, task: str) -> str:
    """The approach name from the run's ``command.txt`` (its ``--config``)."""
    text = (run / "command.txt").read_text()
    m = re.search(r"--config\s+(\S+)", text)
    stem = Path(m.group(1)).stem if m else "base"
    return "base" if stem == task else stem.removeprefix(task + "_")


def rule_means(
    task: str, seeds: list[int], baseline: str, beta: float | None = None
) -> dict[str, float]:
    """The rule's validation means (at ``beta`` instead of the task's tuned β if given)."""
    from carshare_env.config import load_config
    from carshare_env.evaluation.runner import aggregate, run_jobs

    over = None if beta is None else {"routing": {"beta": beta}, "task": {"tuned_beta": beta}}
    cfg = load_config(task, over)
    results = run_jobs(cfg, [baseline], seeds, workers=1)
    entry = aggregate(cfg, cfg.name, seeds, results)["policies"][baseline]
    return {
        "total_tasks": entry["total_tasks"]["mean"],
        AOI: entry["phases"]["disrupted"]["peak_mean_aoi_s"]["mean"],
    }


def read_run(run: Path, task: str) -> dict:
    rows = [json.loads(x) for x in (run / "evaluations.jsonl").read_text().splitlines() if x]
    summary = json.loads((run / "summary.json").read_text())
    seed = int(re.search(r"--seed\s+(\d+)", (run / "command.txt").read_text()).group(1))
    best = [r for r in rows if r["improved"]]
    return {
        "run": run.name,
        "approach": approach_of(run, task),
        "seed": seed,
        "metric": rows[-1]["metric"],
        "steps": summary["num_timesteps"],
        "wall_s": summary["last_session"]["wall_s"],
        "steps_per_s": summary["last_session"]["steps_per_s"],
        "seeds": rows[-1]["seeds"],
        "baseline": rows[-1].get("baseline"),
        "curve": [
            {
                "step": r["step"],
                "total_tasks": r["total_tasks"],
                AOI: r["phases"]["disrupted"]["peak_mean_aoi_s"],
                "guard_passed": (r.get("guard") or {}).get("passed"),
            }
            for r in rows
        ],
        "best_step": best[-1]["step"] if best else None,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--task", required=True, help="the task's scenario name")
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument(
        "--betas",
        default="",
        help="comma-separated β values: the rule's own trade-off curve, drawn beside the runs",
    )
    args = ap.parse_args(argv)
    runs = [read_run(r, args.task) for r in sorted(args.runs) if (r / "summary.json").is_file()]
    if not runs:
        sys.exit("learned_report: no finished run folder (summary.json) among the arguments")
    seeds = runs[0]["seeds"]
    if any(r["seeds"] != seeds for r in runs):
        sys.exit("learned_report: the runs were validated on different seeds")
    baseline = runs[0]["baseline"] or "aoi_shortest_path"
    rule = rule_means(args.task, seeds, baseline)
    frontier = []
    for b in [float(x) for x in args.betas.split(",") if x]:
        m = rule_means(args.task, seeds, baseline, beta=b)
        frontier.append(
            {
                "beta": b,
                **m,
                "rel_tasks": m["total_tasks"] / rule["total_tasks"] - 1.0,
                "rel_aoi": m[AOI] / rule[AOI] - 1.0,
            }
        )
    for r in runs:
        for c in r["curve"]:
            c["rel_tasks"] = c["total_tasks"] / rule["total_tasks"] - 1.0
            c["rel_aoi"] = c[AOI] / rule[AOI] - 1.0
        sel = [c for c in r["curve"] if c["step"] == r["best_step"]]
        r["selected"] = sel[0] if sel else None
    args.out.mkdir(parents=True, exist_ok=True)
    doc = {
        "task": args.task,
        "validation_seeds": seeds,
        "rule": rule,
        "rule_beta_sweep": frontier,
        "runs": runs,
    }
    (args.out / "validation.json").write_text(json.dumps(doc, indent=2))
    lines = [
        f"Validation seeds {seeds[0]}–{seeds[-1]} ({len(seeds)}); the rule"
        f" ({runs[0]['baseline']}): {rule['total_tasks']:.2f} deliveries, disrupted-window peak"
        f" mean AoI {rule[AOI]:.1f} s.",
        "",
        "| approach | seed | primary metric | agent-steps | wall [min] | agent-steps/s |"
        " selected step | deliveries (vs rule) | peak AoI, disrupted [s] (vs rule) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in sorted(runs, key=lambda r: (r["approach"], r["seed"])):
        s = r["selected"]
        sel = (
            f"{s['step']:,} | {s['total_tasks']:.2f} ({100 * s['rel_tasks']:+.1f} %) |"
            f" {s[AOI]:.1f} ({100 * s['rel_aoi']:+.1f} %)"
            if s
            else "none | n/a | n/a"
        )
        lines.append(
            f"| {r['approach']} | {r['seed']} | `{r['metric']}` | {r['steps']:,} |"
            f" {r['wall_s'] / 60:.1f} | {r['steps_per_s']:,.0f} | {sel} |"
        )
    if frontier:
        lines += [
            "",
            "The rule at other β on the same seeds (its own trade-off between deliveries and AoI):",
            "",
            "| β [1/s] | deliveries (vs tuned rule) | peak AoI, disrupted [s] (vs tuned rule) |",
            "|---|---|---|",
        ]
        lines += [
            f"| {f['beta']:g} | {f['total_tasks']:.2f} ({100 * f['rel_tasks']:+.1f} %) |"
            f" {f[AOI]:.1f} ({100 * f['rel_aoi']:+.1f} %) |"
            for f in frontier
        ]
    (args.out / "validation.md").write_text("\n".join(lines) + "\n")
    plot(runs, args.out / "curves.png", args.task, frontier)
    print("\n".join(lines))
    return 0


def plot(runs: list[dict], path: Path, task: str, frontier: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    approaches = sorted({r["approach"] for r in runs})
    colors = dict(zip(approaches, plt.cm.tab10.colors, strict=False))
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.5))
    for key, ax, title in (
        ("rel_tasks", axes[0], "deliveries vs rule [%]"),
        ("rel_aoi", axes[1], "peak mean AoI (disrupted) vs rule [%]"),
    ):
        for r in runs:
            xs = [c["step"] for c in r["curve"]]
            ys = [100 * c[key] for c in r["curve"]]
            label = (
                r["approach"]
                if r["seed"] == min(q["seed"] for q in runs if q["approach"] == r["approach"])
                else None
            )
            ax.plot(xs, ys, color=colors[r["approach"]], marker=".", lw=1, label=label)
        ax.axhline(0.0, color="k", lw=1, ls="--")
        ax.set_title(title)
        ax.set_xlabel("agent-steps")
        ax.grid(alpha=0.3)
    ax = axes[2]
    for r in runs:
        ax.scatter(
            [100 * c["rel_aoi"] for c in r["curve"]],
            [100 * c["rel_tasks"] for c in r["curve"]],
            color=colors[r["approach"]],
            s=12,
        )
    if frontier:
        pts = sorted(frontier, key=lambda f: f["beta"])
        ax.plot(
            [100 * f["rel_aoi"] for f in pts],
            [100 * f["rel_tasks"] for f in pts],
            "k-s",
            ms=4,
            label="rule at other β",
        )
        ax.legend(fontsize=8)
    ax.scatter([0], [0], color="k", marker="*", s=80, zorder=5)
    ax.axhline(-2.0, color="grey", lw=1, ls=":")
    ax.axvline(-10.0, color="grey", lw=1, ls=":")
    ax.set_xlabel("peak mean AoI (disrupted) vs rule [%]")
    ax.set_ylabel("deliveries vs rule [%]")
    ax.set_title("every checkpoint; ★ = tuned rule; dotted: targets")
    ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{task}: validation seeds, one line per training seed; rule = 0")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
