"""The README and the docs site document what the code does: every config field, the commands
CI runs, the headline numbers, the generated tables, and the campus's routes. The README is a
landing page; the reference material lives in docs/ (built by mkdocs.yml)."""

import importlib.util
import json
import re
import shutil
from pathlib import Path

import networkx as nx
import numpy as np
import pytest

from carshare_env.config import config_table_markdown
from carshare_env.core.network import (
    CAMPUS_DROPOFF_NODES,
    CAMPUS_MAIN_MIDDLE,
    CAMPUS_PICKUP_NODES,
    campus_graph,
)

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
MAIN_COMMAND = (
    'pip install ".[eval]" && python evaluate.py --scenario paper_campus --policies'
    " aoi_shortest_path,shortest_path --seeds 5 --seed-offset 0 --out runs/eval_paper"
)


def _block(text: str, name: str) -> str:
    """The text between ``<!-- name:start -->`` and ``<!-- name:end -->`` (exactly one pair)."""
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    assert text.count(start) == 1 and text.count(end) == 1, f"one {start} / {end} pair"
    return text.split(start, 1)[1].split(end, 1)[0]


def test_config_table_is_current():
    text = (DOCS / "configuration.md").read_text()
    assert config_table_markdown() in text, (
        "regenerate the table in docs/configuration.md: carshare_env.config.config_table_markdown()"
    )


def test_readme_gives_the_test_command_ci_runs():
    text = README.read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    script = (ROOT / "scripts" / "test.sh").read_text()
    assert "```bash\nbash scripts/test.sh\n```" in text and "bash scripts/test.sh" in ci
    assert '-m pytest "$@"' in script and "tests/rllib" in script and '"$rc" -eq 5' in script
    # the install-order test runs in CI as a suite of its own (no skip can hide it)
    assert (
        "bash scripts/test_install.sh" in script
        and '[ "$WHICH" = all ] || [ "$WHICH" = install ]' in script
    )
    assert (ROOT / "scripts" / "test_install.sh").is_file()
    # so does the docs site, with warnings as errors, after installing the docs extra
    assert '[ "$WHICH" = all ] || [ "$WHICH" = docs ]' in script
    assert '-e ".[docs]"' in script and "mkdocs build --strict" in script
    assert "--quiet --site-dir" not in script  # mkdocs --quiet hides warnings from --strict
    assert re.search(r"^strict: true$", (ROOT / "mkdocs.yml").read_text(), re.M)


def test_readme_gives_the_main_command():
    assert f"```bash\n{MAIN_COMMAND}\n```" in README.read_text()


def test_readme_is_a_landing_page():
    n = len(README.read_text().splitlines())
    assert n <= 250, f"README.md has {n} lines; move reference material into docs/"


def test_readme_snapshot_example_runs(tmp_path, monkeypatch):
    code = _block(README.read_text(), "snapshot").strip()
    assert code.startswith("```python\n") and code.endswith("\n```")
    monkeypatch.chdir(tmp_path)  # the example writes campus_warm.pkl
    exec(compile(code[len("```python\n") : -len("```")], "README.md snapshot", "exec"), {})
    assert (tmp_path / "campus_warm.pkl").exists()


def test_readme_example_runs(capsys):
    code = _block(README.read_text(), "example").strip()
    assert code.startswith("```python\n") and code.endswith("\n```")
    exec(compile(code[len("```python\n") : -len("```")], "README.md example", "exec"), {})
    tasks, mean_aoi = capsys.readouterr().out.split()
    assert int(tasks) >= 0 and float(mean_aoi) >= 0


def _markdown_files() -> list[Path]:
    return [README, *sorted(DOCS.rglob("*.md"))]


def _relative_links(text: str) -> list[str]:
    text = re.sub(r"^```.*?^```", "", text, flags=re.M | re.S)  # fenced code
    text = re.sub(r"`[^`\n]*`", "", text)  # inline code
    targets = re.findall(r"\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)", text)
    return [t for t in targets if not re.match(r"^([a-z]+:|#)", t)]


def test_relative_links_resolve():
    broken = []
    for md in _markdown_files():
        for target in _relative_links(md.read_text()):
            path = (md.parent / target.split("#", 1)[0]).resolve()
            if not path.exists():
                broken.append(f"{md.relative_to(ROOT)}: {target}")
    assert not broken, broken
    assert "docs/evaluation.md" in _relative_links(README.read_text())


def _minus(x: float, digits: int) -> str:
    return f"{x:+.{digits}f}".replace("-", "−")


def test_headline_comparisons_match_the_committed_results():
    """README's results at a glance (and the results page's paired table) are the paired
    statistics of docs/results/paper_campus/metrics.json."""
    paired = json.loads((DOCS / "results" / "paper_campus" / "metrics.json").read_text())["paired"]
    assert paired["baseline"] == "aoi_shortest_path"
    sp = paired["policies"]["shortest_path"]
    readme, results = README.read_text(), (DOCS / "results.md").read_text()
    for label, d in [
        ("deliveries per episode (total tasks)", sp["total_tasks"]),
        ("peak spatial mean AoI in congestion [s]", sp["phases"]["congestion"]["peak_mean_aoi_s"]),
    ]:
        diff = f"{_minus(d['mean_diff'], 1)} [{_minus(d['ci95'][0], 1)}, {_minus(d['ci95'][1], 1)}]"
        lo, hi = (100 * v for v in d["relative_ci95"])
        rel = f"{_minus(100 * d['relative_change'], 1)} % [{_minus(lo, 1)}, {_minus(hi, 1)}]"
        wtl = f"{d['losses']}/{d['ties']}/{d['wins']}"  # the rule's wins are the policy's losses
        row = (
            f"| {label} | {d['baseline_mean']:.1f} | {d['policy_mean']:.1f} | {diff} | {rel} |"
            f" {wtl} |"
        )
        assert row in readme, row
        assert f"| {diff} | {rel} | {wtl} |" in results


def test_marker_pairs_for_generated_text():
    _block(README.read_text(), "learned")
    _block((DOCS / "training.md").read_text(), "learned-results")
    _block((DOCS / "benchmarks.md").read_text(), "benchmarks")  # benchmarks/run.py writes it
    _block((DOCS / "benchmark.md").read_text(), "headroom")
    _block(README.read_text(), "headroom")


def _headroom_script():
    spec = importlib.util.spec_from_file_location(
        "headroom_table", ROOT / "scripts" / "headroom_table.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_headroom_tables_are_current_in_both_places(tmp_path):
    """scripts/headroom_table.py, run on copies of the committed task outputs, writes the full
    table into docs/benchmark.md and the per-task summary into README.md, as committed."""
    script = _headroom_script()
    src = DOCS / "results" / "benchmark"
    paths = []
    for metrics in sorted(src.glob("*/metrics.json"), reverse=True):  # order does not matter
        task = tmp_path / "benchmark" / metrics.parent.name
        task.mkdir(parents=True)
        for name in ("metrics.json", "config.yaml"):
            shutil.copy(metrics.parent / name, task / name)
        extra = metrics.parent / "reference" / "metrics.json"  # more references, merged in
        if extra.is_file():
            (task / "reference").mkdir()
            shutil.copy(extra, task / "reference" / "metrics.json")
        paths.append(str(task / "metrics.json"))
    empty = "<!-- headroom:start -->\n<!-- headroom:end -->"
    readme, page = tmp_path / "README.md", tmp_path / "benchmark.md"
    for copy, orig in ((readme, README), (page, DOCS / "benchmark.md")):
        text = orig.read_text()
        start = text.index("<!-- headroom:start -->")
        end = text.index("<!-- headroom:end -->") + len("<!-- headroom:end -->")
        copy.write_text(text[:start] + empty + text[end:])
        assert copy.read_text() != text
    assert script.main(paths, readme=readme, page=page) == 0
    assert readme.read_text() == README.read_text(), "rerun scripts/headroom_table.py"
    assert page.read_text() == (DOCS / "benchmark.md").read_text(), "rerun headroom_table.py"
    for name in ("headroom.md", "headroom.json"):
        assert (tmp_path / "benchmark" / name).read_text() == (src / name).read_text(), name
    assert script.main(["--check", *paths], readme=readme, page=page) == 0
    page.write_text(page.read_text().replace("| pass |", "| fail |", 1))
    assert script.main(["--check", *paths], readme=readme, page=page) == 1


@pytest.mark.parametrize("page", ["benchmark.md", "results.md", "training.md", "configuration.md"])
def test_docs_pages_are_in_the_site_nav(page):
    assert f": {page}" in (ROOT / "mkdocs.yml").read_text()


def test_campus_alternative_is_1_3_to_1_5_times_longer():
    g = campus_graph()
    h = g.copy()
    h.remove_edges_from([e for a, b in CAMPUS_MAIN_MIDDLE for e in ((a, b), (b, a))])
    ratios = [
        nx.shortest_path_length(h, p, d, weight="length")
        / nx.shortest_path_length(g, p, d, weight="length")
        for p in CAMPUS_PICKUP_NODES
        for d in CAMPUS_DROPOFF_NODES
    ]
    assert 1.3 <= np.mean(ratios) <= 1.5
