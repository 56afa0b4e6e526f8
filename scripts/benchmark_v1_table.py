"""The ``carshare-v1`` table: the reference's gain and the headroom, from the evaluator's outputs.

Reads ``docs/results/benchmark_v1/<scenario>/gain/metrics.json`` (``aoi_shortest_path`` and
``informed_aoi_shortest_path`` on validation seeds) and ``.../headroom/metrics.json``
(``aoi_shortest_path`` and ``perfect_info_aoi_shortest_path`` on test seeds), compares each
pair seed by seed (:func:`carshare_env.benchmark.paired_gap`), and writes the table into
``docs/results/benchmark_v1/README.md`` and between the ``benchmark-v1`` markers of
``docs/benchmark.md``. A task without one of the two runs gets "not run" there.

    python scripts/benchmark_v1_table.py [--check]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from carshare_env.benchmark import CEILING, HEADROOM_MIN, SUITES, TUNED_RULE, paired_gap
from carshare_env.config import load_config

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results" / "benchmark_v1"
PAGE = ROOT / "docs" / "benchmark.md"
REFERENCE = "informed_aoi_shortest_path"
START, END = "<!-- benchmark-v1:start -->", "<!-- benchmark-v1:end -->"


def _per_seed(metrics: dict, name: str) -> dict[int, float]:
    return {r["seed"]: r["total_tasks"] for r in metrics["policies"][name]["per_seed"]}


def _seeds(seeds: list[int]) -> str:
    return f"{seeds[0]}–{seeds[-1]}" if seeds == list(range(seeds[0], seeds[-1] + 1)) else "?"


def _pair(path: Path, other: str) -> tuple[str, dict] | None:
    """(seed range, paired gap of ``other`` against the tuned rule) of one run, or None."""
    if not path.is_file():
        return None
    metrics = json.loads(path.read_text())
    base, alt = _per_seed(metrics, TUNED_RULE), _per_seed(metrics, other)
    seeds = sorted(base)
    return _seeds(seeds), paired_gap([base[s] for s in seeds], [alt[s] for s in seeds])


def _ci(gap: dict, rel: bool) -> str:
    if rel:
        lo, hi = gap["rel_ci95"]
        return f"{100 * gap['rel']:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}]"
    lo, hi = gap["diff_ci95"]
    return f"{gap['diff']:+.2f} [{lo:+.2f}, {hi:+.2f}]"


def table() -> str:
    lines = [
        "| task | validation seeds | tuned rule | informed | informed − tuned rule [%] | test"
        " seeds | tuned rule | perfect info | perfect info − tuned rule [deliveries] | perfect"
        " info − tuned rule [%] | ≥ 8%, CI > 0 |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name in SUITES["carshare-v1"]:
        task = load_config(name).task.id
        gain = _pair(RESULTS / name / "gain" / "metrics.json", REFERENCE)
        head = _pair(RESULTS / name / "headroom" / "metrics.json", CEILING)
        row = [f"`{task}`"]
        if gain is None:
            row += ["not run"] * 4
        else:
            seeds, g = gain
            row += [seeds, f"{g['base_mean']:.2f}", f"{g['other_mean']:.2f}", _ci(g, True)]
        if head is None:
            row += ["not run"] * 6
        else:
            seeds, h = head
            passes = h["rel"] >= HEADROOM_MIN and h["diff_ci95"][0] > 0
            row += [
                seeds,
                f"{h['base_mean']:.2f}",
                f"{h['other_mean']:.2f}",
                _ci(h, False),
                _ci(h, True),
                "pass" if passes else "fail",
            ]
        lines.append("| " + " | ".join(row) + " |")
    lines.append("")
    lines.append(
        "Mean total deliveries per episode, paired by seed against `aoi_shortest_path` on the"
        " v1 task (relative change of the means, 95 % percentile bootstrap CI over seeds, 10k"
        " resamples, generator seed 0: `carshare_env.evaluation.stats`); one evaluator run"
        " (`--workers 1`) per task and seed range, its `metrics.json` in"
        " `docs/results/benchmark_v1/<scenario>/{gain,headroom}/`."
    )
    return "\n".join(lines)


def _with_block(text: str, block: str) -> str:
    if text.count(START) != 1 or text.count(END) != 1:
        raise SystemExit(f"{PAGE}: expected one {START} / {END} pair")
    head, rest = text.split(START, 1)
    return head + START + "\n" + block + "\n" + END + rest.split(END, 1)[1]


def main(argv: list[str] | None = None, page: Path = PAGE, readme: Path | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if a written table is stale")
    args = ap.parse_args(argv)
    readme = readme or RESULTS / "README.md"
    block = table()
    doc = (
        "# carshare-v1: the reference's gain and the headroom\n\n"
        'Written by `scripts/benchmark_v1_table.py`; see docs/benchmark.md, "Tasks v1".\n\n'
        + block
        + "\n"
    )
    new_page = _with_block(page.read_text(), block)
    if args.check:
        stale = [p for p, t in ((page, new_page), (readme, doc)) if p.read_text() != t]
        for p in stale:
            print(f"stale: {p} (run scripts/benchmark_v1_table.py)", file=sys.stderr)
        return 1 if stale else 0
    page.write_text(new_page)
    readme.write_text(doc)
    print(block)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
