"""The learned-policy targets, read from an evaluator ``metrics.json`` on test seeds.

    python evaluate.py --scenario campus_incidents --seed-offset 0 --seeds 50 \
        --policies aoi_shortest_path,perfect_info_aoi_shortest_path,runs/a/best_model.zip,... \
        --baseline aoi_shortest_path --out runs/test_campus
    python scripts/learned_targets.py runs/test_campus/metrics.json [--labels labels.json]

Prints one Markdown row per policy against the tuned rule (``paired`` block of the
evaluator, 95 % percentile bootstrap over the seeds): the relative change of total deliveries
and of the peak mean AoI in the disrupted window, each with its interval, the normalised
delivery score (tuned rule = 0, perfect-information rule = 1) with its interval, and which
target each meets:

- **D** (deliveries): relative change ≥ +3 % with the interval's lower bound > 0;
- **A** (freshness): peak mean AoI in the disrupted window ≤ −10 % with the interval's upper
  bound < 0, and deliveries non-inferior (lower bound of their relative interval ≥ −2 %);
- **S**: normalised delivery score ≥ 0.3 (point estimate);
- **N** (non-inferior, for the held-out map): deliveries' relative lower bound ≥ −2 %.

A claim made here is confirmed on a second, disjoint range of test seeds (run the same
command with another ``--seed-offset``) before it is reported as a win.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from carshare_agents.validation import guard_verdict, paired_entry

DELIVERIES = "total_tasks"
AOI = "disrupted.peak_mean_aoi_s"
MARGIN = 0.02  # the non-inferiority margin of the deliveries (the training guard's default)


def _pct(p: dict) -> str:
    ci = p.get("relative_ci95")
    if p.get("relative_change") is None or not ci:
        return "n/a"
    return f"{100 * p['relative_change']:+.1f} [{100 * ci[0]:+.1f}, {100 * ci[1]:+.1f}]"


def verdicts(d: dict, a: dict, score: dict | None) -> dict[str, bool]:
    """The targets met by one policy, from the paired entries of its deliveries ``d`` and its
    disrupted-window peak AoI ``a``; non-inferiority is the training guard's test."""
    d_ci, a_ci = d.get("relative_ci95"), a.get("relative_ci95")
    d_rel, a_rel = d.get("relative_change"), a.get("relative_change")
    non_inferior = guard_verdict(d, DELIVERIES, MARGIN)["passed"]
    return {
        "D": bool(d_ci) and d_rel is not None and d_rel >= 0.03 and d_ci[0] > 0,
        "A": bool(a_ci) and a_rel is not None and a_rel <= -0.10 and a_ci[1] < 0 and non_inferior,
        "S": bool(score) and score.get("score") is not None and score["score"] >= 0.3,
        "N": non_inferior,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("metrics", type=Path)
    ap.add_argument("--labels", type=Path, help="JSON {policy label: row name}")
    ap.add_argument("--json", type=Path, help="also write the rows here")
    args = ap.parse_args(argv)
    if not args.metrics.is_file():
        sys.exit(f"learned_targets: no such file: {args.metrics} (an evaluator metrics.json)")
    m = json.loads(args.metrics.read_text())
    paired = m.get("paired") or {}
    if not paired:
        sys.exit(f"learned_targets: {args.metrics} has no paired block (run with --baseline)")
    labels = json.loads(args.labels.read_text()) if args.labels else {}
    scores = (m.get("normalised_score") or {}).get("policies", {})
    seeds = m["seeds"]
    print(
        f"Seeds {seeds[0]}–{seeds[-1]} ({len(seeds)}), paired against"
        f" `{paired['baseline']}`; 95 % percentile bootstrap over the seeds.\n"
    )
    print(
        "| policy | deliveries | vs rule [%] | peak AoI, disrupted [s] | vs rule [%] |"
        " normalised score | targets met |"
    )
    print("|---|---|---|---|---|---|---|")
    rows = []
    for name in paired["policies"]:
        d = paired_entry(paired, name, DELIVERIES) or {}
        a = paired_entry(paired, name, AOI) or {}
        sc = scores.get(name)
        v = verdicts(d, a, sc)
        s_txt = "n/a"
        if sc and sc.get("score") is not None:
            ci = sc.get("ci95") or [float("nan")] * 2
            s_txt = f"{sc['score']:.2f} [{ci[0]:.2f}, {ci[1]:.2f}]"
        met = ", ".join(k for k in ("D", "A", "S") if v[k]) or "none"
        met += " (N)" if v["N"] else ""
        print(
            f"| {labels.get(name, name)} | {d.get('policy_mean', float('nan')):.2f} | {_pct(d)} |"
            f" {a.get('policy_mean', float('nan')):.1f} | {_pct(a)} | {s_txt} | {met} |"
        )
        rows.append(
            {"policy": name, "label": labels.get(name, name), "deliveries": d, "aoi": a}
            | {"score": sc, "targets": v}
        )
    if args.json:
        args.json.write_text(json.dumps({"seeds": seeds, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
