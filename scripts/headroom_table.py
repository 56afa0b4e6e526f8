r"""The benchmark's headroom table from the evaluator's outputs of each task (test seeds).

    python scripts/headroom_table.py docs/results/benchmark/*/metrics.json \
        > docs/results/benchmark/headroom.md

Writes headroom.json beside the first input's folder and prints the Markdown table: every
reference's mean total deliveries, the paired difference of each against the tuned rule
(``aoi_shortest_path``) in % with its 95 % percentile bootstrap CI (the evaluator's statistics), and
pass/fail of the criterion.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from carshare_env.benchmark import CEILING, HEADROOM_MIN, REFERENCES, TUNED_RULE, headroom_row
from carshare_env.config import load_config


def main(paths: list[str]) -> int:
    rows = []
    for p in paths:
        metrics = json.loads(Path(p).read_text())
        row = headroom_row(metrics)
        cfg = load_config(str(Path(p).parent / "config.yaml"))
        row["task"] = cfg.task.id if cfg.task else metrics["scenario"]
        row["beta"] = cfg.routing.beta
        rows.append(row)
    out = Path(paths[0]).parent.parent / "headroom.json"
    out.write_text(json.dumps(rows, indent=2))
    short = {
        "random": "random",
        "shortest_path": "shortest_path",
        "aoi_shortest_path": "tuned rule",
        "perfect_info_aoi_shortest_path": "perfect info",
        "oracle_shortest_path": "oracle",
        "aoi_patrol": "aoi_patrol",
    }
    head = " | ".join(short[r] for r in REFERENCES)
    print(
        f"| task | β [1/s] | test seeds | {head} | perfect info − tuned rule [deliveries] | perfect"
        f" info − tuned rule [%] | aoi_patrol − tuned rule [%] | ≥ {HEADROOM_MIN:.0%}, CI > 0 |"
    )
    print("|---" * (7 + len(REFERENCES)) + "|")
    for r in rows:

        def pct(name, r=r):
            g = r["vs_tuned_rule"].get(name)
            if g is None:
                return "n/a"
            return (
                f"{100 * g['rel']:+.1f} [{100 * g['rel_ci95'][0]:+.1f},"
                f" {100 * g['rel_ci95'][1]:+.1f}]"
            )

        vals = " | ".join(
            f"{r['total_tasks'][n]:.2f}" if n in r["total_tasks"] else "n/a" for n in REFERENCES
        )
        seeds = f"{r['seeds'][0]}–{r['seeds'][-1]}"
        g = r["vs_tuned_rule"][CEILING]
        diff = f"{g['diff']:+.2f} [{g['diff_ci95'][0]:+.2f}, {g['diff_ci95'][1]:+.2f}]"
        print(
            f"| `{r['task']}` | {r['beta']:g} | {seeds} | {vals} | {diff} | {pct(CEILING)} |"
            f" {pct('aoi_patrol')} | {'pass' if r['passes'] else '**fail**'} |"
        )
    print()
    print(
        "Mean total deliveries per episode on the test seeds; the gaps are paired by seed against"
        f" `{TUNED_RULE}` (relative change of the means, 95 % percentile bootstrap CI over seeds,"
        " 10k resamples, generator seed 0: `carshare_env.evaluation.stats`)."
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
