"""The learning curve of a training run: the validation metric against training steps.

``python -m carshare_agents.curves RUN_DIR [--out FILE]`` (or :func:`learning_curve`) reads
the run's ``evaluations.jsonl`` and writes ``learning_curve.png`` into the run folder: the
evaluated metric (``evaluation.metric``, the primary metric) at every evaluation, the best
checkpoint marked, and the rule it was paired with (``evaluation.baseline``) on the same
seeds as a horizontal line; below it, when the rows hold one, the paired difference
policy − rule per evaluation with its 95 % bootstrap interval over the seeds. The trainer
writes it at the end of every run (when matplotlib is installed). Independent per-CAV runs
are read the same way.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

CURVE_FILE = "learning_curve.png"


class CurveError(ValueError):
    """A run folder without evaluations to plot."""


def read_evaluations(run_dir: str | Path) -> list[dict[str, Any]]:
    """The rows of ``evaluations.jsonl`` (one per evaluation, in the order they were written)."""
    path = Path(run_dir) / "evaluations.jsonl"
    if not path.is_file():
        raise CurveError(
            f"'{run_dir}' has no evaluations.jsonl (a run folder with evaluation.seeds evaluated)"
        )
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    if not rows:
        raise CurveError(f"'{path}' holds no evaluation")
    return rows


def learning_curve(run_dir: str | Path, out: str | Path | None = None) -> Path:
    """Plot the run's validation metric against steps into ``out`` (default
    ``RUN_DIR/learning_curve.png``)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    rows = read_evaluations(run_dir)
    metric = rows[-1]["metric"]
    rows = [
        r for r in rows if r.get("metric") == metric
    ]  # a resume may not change it; plot one metric only
    steps = [int(r["step"]) for r in rows]
    values = [float("nan") if r.get("value") is None else float(r["value"]) for r in rows]
    seeds = rows[-1].get("seeds") or []
    paired = [r.get("paired") or {} for r in rows]
    has_paired = any(p.get("mean_diff") is not None for p in paired)
    if has_paired:
        fig, (ax, ax2) = plt.subplots(
            2, 1, figsize=(6.4, 5.6), dpi=100, sharex=True, gridspec_kw={"height_ratios": [2, 1]}
        )
    else:
        fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=100)
    ax.plot(steps, values, marker="o", ms=3, lw=1.2, label="policy")
    best = [(s, v) for s, v, r in zip(steps, values, rows) if r.get("improved")]
    if best:
        ax.plot(
            *best[-1],
            marker="*",
            ms=12,
            ls="none",
            color="tab:red",
            label=f"best checkpoint ({best[-1][0]:,})",
        )
    rule = [r.get("baseline_value") for r in rows if r.get("baseline_value") is not None]
    if rule:
        ax.axhline(
            float(rule[-1]),
            color="0.3",
            ls="--",
            lw=1.0,
            label=f"{rows[-1].get('baseline')} (same seeds)",
        )
    span = f"seeds, {min(seeds)}–{max(seeds)}" if seeds else "seeds"
    ax.set_ylabel(f"{metric}\n(mean over {len(seeds)} {span})", fontsize=9)
    if has_paired:
        nan = float("nan")
        diff = [nan if p.get("mean_diff") is None else float(p["mean_diff"]) for p in paired]
        lo = [nan if not p.get("ci95") else float(p["ci95"][0]) for p in paired]
        hi = [nan if not p.get("ci95") else float(p["ci95"][1]) for p in paired]
        ax2.axhline(0.0, color="0.3", ls="--", lw=1.0)
        ax2.fill_between(
            steps, lo, hi, color="tab:blue", alpha=0.2, lw=0, label="95 % bootstrap interval"
        )
        ax2.plot(steps, diff, marker="o", ms=3, lw=1.2)
        ax2.set_ylabel(f"policy − {rows[-1].get('baseline')}\n(paired, same seeds)", fontsize=9)
        ax2.grid(alpha=0.3)
        ax2.legend(fontsize=8)
        ax2.set_xlabel("training steps (agent-steps)")
    else:
        ax.set_xlabel("training steps (agent-steps)")
    ax.set_title(f"{run_dir.resolve().name}: validation {metric}", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    out = Path(out) if out is not None else run_dir / CURVE_FILE
    tmp = out.with_name(f".{out.name}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(out)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m carshare_agents.curves", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("run_dir", help="a training run folder (with evaluations.jsonl)")
    ap.add_argument("--out", help=f"PNG file (default RUN_DIR/{CURVE_FILE})")
    args = ap.parse_args(argv)
    try:
        path = learning_curve(args.run_dir, args.out)
    except CurveError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
