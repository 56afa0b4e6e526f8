"""The benchmark's headroom table from the evaluator's outputs of each task (test seeds).

    python scripts/headroom_table.py docs/results/benchmark/*/metrics.json
    python scripts/headroom_table.py --check docs/results/benchmark/*/metrics.json

Writes, from the same rows:

- ``headroom.json`` and ``headroom.md`` beside the inputs' task folders
  (``docs/results/benchmark/``);
- the full table (every reference's mean total deliveries, the paired difference of each
  against the tuned rule (``aoi_shortest_path``) in % with its 95 % percentile bootstrap CI,
  the evaluator's statistics, the partial-information reference's share of the
  perfect-information gap, and pass/fail of the criterion) into ``docs/benchmark.md``;
- a compact summary row per task into ``README.md``;

each time between the ``<!-- headroom:start -->`` / ``<!-- headroom:end -->`` markers.
Tasks come in the suite's order, then the others by id, whatever the order of the inputs.
A task folder may hold a ``reference/metrics.json`` beside its ``metrics.json``: a later run of
more references on the same seeds (``informed_aoi_shortest_path``), merged in; a policy in
both files must have the same per-seed results (the runs are deterministic), else it stops.
``--check`` writes nothing and exits 1 if a file's table is not the one the inputs give.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from carshare_env.benchmark import (
    CEILING,
    HEADROOM_MIN,
    PARTIAL_INFO,
    REFERENCES,
    SUITES,
    TUNED_RULE,
    headroom_row,
)
from carshare_env.config import load_config

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGE = ROOT / "docs" / "benchmark.md"
START, END = "<!-- headroom:start -->", "<!-- headroom:end -->"
TITLE = "# Headroom of the benchmark tasks (test seeds)"
SHORT = {
    "random": "random",
    "shortest_path": "shortest_path",
    "aoi_shortest_path": "tuned rule",
    "perfect_info_aoi_shortest_path": "perfect info",
    "oracle_shortest_path": "oracle",
    "aoi_patrol": "aoi_patrol",
    "informed_aoi_shortest_path": "informed",
}
SHARE = (
    f" `{PARTIAL_INFO}` (informed, tuned on train seeds): its share of the gap is"
    " (informed − tuned rule) / (perfect info − tuned rule), the normalised score, with its CI"
    " from joint resamples of the seeds; n/a where it was not run."
)
CAPTION = (
    "Mean total deliveries per episode on the test seeds; the gaps are paired by seed against"
    f" `{TUNED_RULE}` (relative change of the means, 95 % percentile bootstrap CI over seeds,"
    " 10k resamples, generator seed 0: `carshare_env.evaluation.stats`)."
)


def merged_metrics(path: Path) -> dict:
    """A task's ``metrics.json`` with the policies of ``reference/metrics.json`` beside it."""
    metrics = json.loads(path.read_text())
    extra = path.parent / "reference" / "metrics.json"
    if not extra.is_file():
        return metrics
    more = json.loads(extra.read_text())
    if more["seeds"] != metrics["seeds"] or more["scenario"] != metrics["scenario"]:
        raise SystemExit(f"{extra}: another scenario or other seeds than {path}")

    def totals(entry: dict) -> list:
        return [(r["seed"], r["total_tasks"]) for r in entry["per_seed"]]

    for name, entry in more["policies"].items():
        if name in metrics["policies"]:
            if totals(entry) != totals(metrics["policies"][name]):
                raise SystemExit(f"{extra}: {name} differs from {path} on the same seeds")
        else:
            metrics["policies"][name] = entry
    return metrics


def task_rows(paths: list[str]) -> list[dict]:
    """One headroom row per task folder's ``metrics.json`` (with its ``config.yaml``)."""
    rows = []
    for p in paths:
        metrics = merged_metrics(Path(p))
        row = headroom_row(metrics)
        cfg = load_config(str(Path(p).parent / "config.yaml"))
        row["task"] = cfg.task.id if cfg.task else metrics["scenario"]
        row["beta"] = cfg.routing.beta
        rows.append(row)
    suite = [s for names in SUITES.values() for s in names]

    def order(row: dict) -> tuple[int, str]:
        s = row["scenario"]
        return (suite.index(s) if s in suite else len(suite), row["task"])

    return sorted(rows, key=order)


def _pct(row: dict, name: str) -> str:
    g = row["vs_tuned_rule"].get(name)
    if g is None:
        return "n/a"
    lo, hi = g["rel_ci95"]
    return f"{100 * g['rel']:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}]"


def _diff(row: dict, name: str) -> str:
    g = row["vs_tuned_rule"].get(name)
    if g is None:
        return "n/a"
    return f"{g['diff']:+.2f} [{g['diff_ci95'][0]:+.2f}, {g['diff_ci95'][1]:+.2f}]"


def _share(row: dict, name: str) -> str:
    s = row.get("share_of_gap", {}).get(name)
    if s is None or s["score"] is None:
        return "n/a"
    if s["ci95"] is None:
        return f"{100 * s['score']:.0f} %"
    lo, hi = s["ci95"]
    return f"{100 * s['score']:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}]"


def _verdict(row: dict) -> str:
    return "pass" if row["passes"] else "**fail**"


def full_table(rows: list[dict]) -> str:
    """Every reference of every task, and the caption (docs/benchmark.md, headroom.md)."""
    head = " | ".join(SHORT[r] for r in REFERENCES)
    P = SHORT[PARTIAL_INFO]  # noqa: N806 - the column label
    lines = [
        f"| task | β [1/s] | test seeds | {head} | perfect info − tuned rule [deliveries] |"
        f" perfect info − tuned rule [%] | aoi_patrol − tuned rule [%] |"
        f" {P} − tuned rule [deliveries] | {P} − tuned rule [%] | {P}: share of the gap |"
        f" ≥ {HEADROOM_MIN:.0%}, CI > 0 |",
        "|---" * (10 + len(REFERENCES)) + "|",
    ]
    for r in rows:
        vals = " | ".join(
            f"{r['total_tasks'][n]:.2f}" if n in r["total_tasks"] else "n/a" for n in REFERENCES
        )
        seeds = f"{r['seeds'][0]}–{r['seeds'][-1]}"
        lines.append(
            f"| `{r['task']}` | {r['beta']:g} | {seeds} | {vals} | {_diff(r, CEILING)} |"
            f" {_pct(r, CEILING)} | {_pct(r, 'aoi_patrol')} | {_diff(r, PARTIAL_INFO)} |"
            f" {_pct(r, PARTIAL_INFO)} | {_share(r, PARTIAL_INFO)} | {_verdict(r)} |"
        )
    return "\n".join([*lines, "", CAPTION + SHARE])


def suite_of(scenario: str) -> str:
    """The suite that runs a task's scenario, or how the task runs when no suite does."""
    names = [f"`{name}`" for name, members in SUITES.items() if scenario in members]
    return ", ".join(names) or "none: run by path"


def summary_table(rows: list[dict]) -> str:
    """One compact row per task (README.md): its suite, the tuned rule, the ceiling, their
    gap, and the partial-information reference's gain and share of it."""
    P = SHORT[PARTIAL_INFO]  # noqa: N806 - the column label
    lines = [
        f"| task | suite | test seeds | {SHORT[TUNED_RULE]} | {SHORT[CEILING]} |"
        f" {SHORT[CEILING]} − {SHORT[TUNED_RULE]} [%] | {P} − {SHORT[TUNED_RULE]} [%] |"
        f" {P}: share of the gap | ≥ {HEADROOM_MIN:.0%}, CI > 0 |",
        "|---" * 9 + "|",
    ]
    for r in rows:
        t = r["total_tasks"]
        lines.append(
            f"| `{r['task']}` | {suite_of(r['scenario'])} | {r['seeds'][0]}–{r['seeds'][-1]} |"
            f" {t[TUNED_RULE]:.2f} | {t[CEILING]:.2f} | {_pct(r, CEILING)} |"
            f" {_pct(r, PARTIAL_INFO)} | {_share(r, PARTIAL_INFO)} | {_verdict(r)} |"
        )
    caption = (
        "Mean total deliveries per episode; the gaps are paired by seed (95 % percentile"
        f" bootstrap CI); informed: the partial-information reference `{PARTIAL_INFO}`, its"
        " share of the perfect-information gap. `evaluate.py --suite carshare-v0` runs the"
        " rows of that suite; a task of no suite is not registered and runs by its config's"
        " path. Every reference: [the full table](docs/benchmark.md)."
    )
    return "\n".join([*lines, "", caption])


def replace_block(text: str, body: str, where: str) -> str:
    """``text`` with everything between the headroom markers replaced by ``body``."""
    if text.count(START) != 1 or text.count(END) != 1:
        raise SystemExit(f"{where}: needs exactly one {START} and one {END}")
    head, rest = text.split(START, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{START}\n{body}\n{END}{tail}"


def main(argv: list[str] | None = None, readme: Path = README, page: Path = PAGE) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("metrics", nargs="+", help="each task folder's metrics.json")
    ap.add_argument(
        "--check", action="store_true", help="write nothing; exit 1 if a table is out of date"
    )
    args = ap.parse_args(argv)
    rows = task_rows(args.metrics)
    out = Path(args.metrics[0]).resolve().parent.parent
    full = full_table(rows)
    files = {
        out / "headroom.json": json.dumps(rows, indent=2),
        out / "headroom.md": f"{TITLE}\n\n\n{full}\n",
        page: replace_block(page.read_text(), full, str(page)),
        readme: replace_block(readme.read_text(), summary_table(rows), str(readme)),
    }
    stale = [p for p, text in files.items() if not p.is_file() or p.read_text() != text]
    if args.check:
        for p in stale:
            print(f"out of date: {p} (run: python scripts/headroom_table.py ...metrics.json)")
        return 1 if stale else 0
    for p in stale:
        p.write_text(files[p])
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
