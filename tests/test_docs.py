"""The README documents what the code does: every config field, and the campus's routes."""

from pathlib import Path

import networkx as nx
import numpy as np

from carshare_env.config import config_table_markdown
from carshare_env.core.network import (
    CAMPUS_DROPOFF_NODES,
    CAMPUS_MAIN_MIDDLE,
    CAMPUS_PICKUP_NODES,
    campus_graph,
)

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_config_table_is_current():
    text = README.read_text()
    assert config_table_markdown() in text, (
        "regenerate the README table: carshare_env.config.config_table_markdown()"
    )


def test_readme_gives_the_test_command_ci_runs():
    text = README.read_text()
    ci = (README.parent / ".ci" / "run").read_text()
    script = (README.parent / "scripts" / "test.sh").read_text()
    assert "bash scripts/test.sh" in text and "bash scripts/test.sh" in ci
    assert '-m pytest "$@"' in script and "tests/rllib" in script and '"$rc" -eq 5' in script
    # the install-order test runs in CI as a suite of its own (no skip can hide it)
    assert (
        "bash scripts/test_install.sh" in script
        and '[ "$WHICH" = all ] || [ "$WHICH" = install ]' in script
    )
    assert (README.parent / "scripts" / "test_install.sh").is_file()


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
