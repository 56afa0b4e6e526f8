"""The README and the docs site document what the code does: every config field, the commands
CI runs, the headline numbers, the generated tables, and the campus's routes. The README is a
landing page; the reference material lives in docs/ (built by mkdocs.yml)."""

import importlib.util
import json
import os
import re
import shutil
import subprocess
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


STUB_PYTHON = """#!/bin/sh
# a stand-in for python in scripts/test.sh: pytest exits $STUB_PYTEST_RC, anything else 0
if [ "$1" = "-m" ] && [ "$2" = "pytest" ]; then exit "${STUB_PYTEST_RC:-0}"; fi
exit 0
"""


@pytest.mark.parametrize(
    "which, pytest_rc, rc, line",
    [
        ("main", 0, 0, "tests passed: main suite exit 0"),
        ("main", 1, 1, "tests failed: main suite exit 1"),
        ("main", 5, 1, "tests failed: main suite exit 1"),  # no test collected
        ("docs", 0, 0, "tests passed: docs suite exit 0"),
    ],
)
def test_the_test_command_names_the_suites_it_ran(tmp_path, which, pytest_rc, rc, line):
    """``bash scripts/test.sh SUITE`` closes with one line naming the suites that ran (here with
    a stand-in python that installs and tests nothing), on success too."""
    stub = tmp_path / "python"
    stub.write_text(STUB_PYTHON)
    stub.chmod(0o755)
    env = {**os.environ, "PYTHON": str(stub), "STUB_PYTEST_RC": str(pytest_rc)}
    proc = subprocess.run(
        ["bash", str(ROOT / "scripts" / "test.sh"), which],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == rc, proc.stdout + proc.stderr
    last = (proc.stdout if rc == 0 else proc.stderr).strip().splitlines()[-1]
    assert last == line


def test_the_documented_docs_build_is_quiet():
    """The Material theme prints an end-of-life banner on every ``mkdocs`` run unless
    NO_MKDOCS_2_WARNING is set (it has no mkdocs.yml setting): every documented ``mkdocs serve``
    / ``mkdocs build`` command sets it, as scripts/test.sh does."""
    texts = {p.name: p.read_text() for p in (README, ROOT / "mkdocs.yml", *DOCS.glob("*.md"))}
    commands = [
        (name, m.group(0))
        for name, text in texts.items()
        for m in re.finditer(r"`[^`\n]*mkdocs (?:serve|build)[^`\n]*`", text)
    ]
    assert {name for name, _ in commands} >= {"README.md", "index.md", "mkdocs.yml"}
    loud = [(name, c) for name, c in commands if not c.startswith("`NO_MKDOCS_2_WARNING=1 ")]
    assert not loud, f"documented mkdocs commands that print the theme's banner: {loud}"
    assert "NO_MKDOCS_2_WARNING=1" in (ROOT / "scripts" / "test.sh").read_text()
    spec = importlib.util.find_spec("material")
    if spec is not None and spec.origin:  # the theme reads that variable
        banner = Path(spec.origin).parent / "templates" / "__init__.py"
        if banner.is_file():
            assert "NO_MKDOCS_2_WARNING" in banner.read_text()


def test_readme_gives_the_main_command():
    assert f"```bash\n{MAIN_COMMAND}\n```" in README.read_text()


def test_readme_is_a_landing_page():
    n = len(README.read_text().splitlines())
    assert n <= 250, f"README.md has {n} lines; move reference material into docs/"


def test_readme_snapshot_example_runs(tmp_path, monkeypatch):
    code = _block(README.read_text(), "snapshot").strip()
    assert code.startswith("```python\n") and code.endswith("\n```")
    monkeypatch.chdir(tmp_path)  # the example writes campus_warm.pkl where it runs
    exec(compile(code[len("```python\n") : -len("```")], "README.md snapshot", "exec"), {})
    assert [p.name for p in tmp_path.iterdir()] == ["campus_warm.pkl"]  # no temporary file


def test_readme_example_runs_and_prints_the_same_numbers_every_run(capsys):
    code = _block(README.read_text(), "example").strip()
    assert code.startswith("```python\n") and code.endswith("\n```")
    printed = []
    for _ in range(2):
        exec(compile(code[len("```python\n") : -len("```")], "README.md example", "exec"), {})
        printed.append(capsys.readouterr().out)
    tasks, mean_aoi = printed[0].split()
    assert int(tasks) >= 0 and float(mean_aoi) >= 0
    assert printed[1] == printed[0]  # its random actions are seeded


def _markdown_files() -> list[Path]:
    return [README, *sorted(DOCS.rglob("*.md"))]


COMMAND = re.compile(r"(?:python\s+(?:evaluate|train)\.py|carshare-(?:evaluate|train))(?=\s+-)")


def _commands(text: str) -> list[str]:
    """Every evaluator and training command of a Markdown text: in fenced blocks (continued
    lines joined, comments dropped) and in inline code."""
    found = []
    for block in re.findall(r"^```[^\n]*\n(.*?)^```", text, flags=re.M | re.S):
        for line in re.sub(r"\\\n\s*", " ", block).splitlines():
            line = re.split(r"\s#", line, maxsplit=1)[0]
            found += [line[m.start() :].strip() for m in COMMAND.finditer(line)]
    prose = re.sub(r"^```.*?^```", "", text, flags=re.M | re.S)
    for span in re.findall(r"`([^`]+)`", prose.replace("\n", " ")):
        found += [span[m.start() :].strip() for m in COMMAND.finditer(span)]
    return found


def test_documented_commands_name_their_output_folder():
    """A newcomer's copy of a command writes where the command says, never into the default
    runs/eval that the next command (or the test suite) then finds full; only --resume RUN
    (the run folder itself), --list-policies and --help write nothing new."""
    missing, n = [], 0
    for path in _markdown_files():
        for cmd in _commands(path.read_text()):
            n += 1
            train = "train" in " ".join(cmd.split()[:2])
            flags = "out|resume|help" if train else "out|list-policies|help"
            if not re.search(rf"\s--({flags})\b", cmd):
                missing.append(f"{path.relative_to(ROOT)}: {cmd}")
    assert n >= 20, n  # the scan finds the commands
    assert not missing, "commands without --out:\n" + "\n".join(missing)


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


def test_readme_benchmark_rows_say_which_suite_runs_them():
    # the README's table lists the large city too, which no suite runs and no registry holds
    import gymnasium

    import carshare_env  # noqa: F401 - registers the task ids

    text = README.read_text()
    block = text[text.index("<!-- headroom:start -->") : text.index("<!-- headroom:end -->")]
    rows = [line.split(" | ") for line in block.splitlines() if line.startswith("| `carshare")]
    assert len(rows) >= 6
    for cells in rows:
        task, suite = cells[0].strip("| `"), cells[1]
        registered = task in gymnasium.registry
        assert (suite == "`carshare-v0`") == registered, (task, suite)
        assert registered or suite == "none: run by path", (task, suite)
