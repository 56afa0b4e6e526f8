"""Helpers shared by the test files: small scenarios, an env builder, random masked actions and
the PettingZoo checkers' expected warnings.

The plain helpers are imported by name (``from conftest import CITY_SHRINK, make_env``; pytest
puts this folder on ``sys.path``); ``quiet_checker_warnings`` is a fixture.

A session that leaves files in the checkout fails (:func:`pytest_sessionfinish`): tests write
under ``tmp_path`` only.
"""

from __future__ import annotations

import contextlib
import subprocess
import sys
import warnings
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import carshare_env
from carshare_env.config import deep_merge

ROOT = Path(__file__).resolve().parent.parent  # the repository

# city_large is a 100x100 grid with 200 CAVs and 10k vehicles (~7 s to build): shrink it.
# Its incidents, RSUs and hub nodes name nodes that do not exist on a 12x12 grid.
CITY_SHRINK = {
    "network": {"grid": {"rows": 12, "cols": 12}},
    "fleet": {"n_cavs": 6},
    "traffic": {"n_vehicles": 200, "incidents": []},
    "sensing": {"rsus": []},
    "demand": {"pickup_nodes": None, "dropoff_nodes": None},
}

# a short episode without traffic warm-up
SHORT = {"horizon_s": 200, "traffic": {"warmup_s": 0}}


def shrunk(name: str, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Config overrides for scenario ``name``: ``CITY_SHRINK`` under ``overrides`` for
    city_large, ``overrides`` alone for the others."""
    return deep_merge(CITY_SHRINK if name == "city_large" else {}, overrides or {})


def make_env(name: str, max_cycles: int | None = None, **overrides):
    """``carshare_env.parallel_env(name, ...)`` with city_large shrunk (see :func:`shrunk`)."""
    return carshare_env.parallel_env(name, max_cycles=max_cycles, **shrunk(name, overrides))


def random_masked_actions(obs: Mapping[str, Any], rng: np.random.Generator) -> dict[str, int]:
    """A uniformly random legal action per agent of ``obs`` (masks in the observations)."""
    return {a: int(rng.choice(np.flatnonzero(o["action_mask"]))) for a, o in obs.items()}


@contextlib.contextmanager
def checker_warnings_ignored() -> Iterator[None]:
    """Ignore what PettingZoo's ``parallel_api_test`` / ``api_test`` warn about by design:
    they call ``reset(options={"options": 1})`` (the env warns that it has no options), and they
    expect flat Box observations."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"reset\(options=\.\.\.\) has no options")
        warnings.filterwarnings("ignore", message="Observation is not a NumPy array")
        warnings.filterwarnings(
            "ignore", message="Observation space for each agent probably should be"
        )
        yield


@pytest.fixture
def quiet_checker_warnings():
    """:func:`checker_warnings_ignored` around a test."""
    with checker_warnings_ignored():
        yield


def python_without(packages: Sequence[str], code: str) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter, in the repository, where importing any of the
    top-level ``packages`` raises ImportError (as if they were not installed)."""
    block = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        f"        if name.split('.')[0] in {tuple(packages)!r}:\n"
        "            raise ImportError(f'blocked: {name}')\n"
        "sys.meta_path.insert(0, Block())\n"
    )
    return subprocess.run(
        [sys.executable, "-c", block + code], cwd=ROOT, capture_output=True, text=True, timeout=60
    )


# ---------------------------------------------------------------- the checkout stays clean

#: what a test session may add to the checkout: the caches of Python and of its tools
SESSION_CACHES = (
    "__pycache__",
    ".pytest_cache",
    ".hypothesis",
    ".ruff_cache",
    ".mypy_cache",
    ".benchmarks",
)
_CHECKOUT_BEFORE = pytest.StashKey[frozenset]()
_CHECKOUT_LEFT = pytest.StashKey[list]()


def _is_cache(path: str) -> bool:
    parts = Path(path).parts
    return (
        any(p in SESSION_CACHES or p.endswith(".egg-info") for p in parts)
        or path.endswith((".pyc", ".pyo"))
        or Path(path).name.startswith(".coverage")
    )


def checkout_entries(root: Path = ROOT) -> frozenset[str] | None:
    """``git status --porcelain --untracked-files=all --ignored`` of the checkout at ``root``:
    one ``"XY path"`` entry per changed, untracked or ignored file (ignored ones too: ``runs/``
    is ignored), the caches of :data:`SESSION_CACHES` left out. None when ``root`` is not the
    top of a git checkout (the tests of an installed copy, or no git at all)."""
    git = ["git", "-C", str(root)]
    try:
        top = subprocess.run(
            [*git, "rev-parse", "--show-toplevel"], capture_output=True, text=True, timeout=60
        )
        if top.returncode != 0 or Path(top.stdout.strip()).resolve() != Path(root).resolve():
            return None
        status = subprocess.run(
            [*git, "status", "--porcelain", "-z", "--untracked-files=all", "--ignored"],
            capture_output=True,
            text=True,
            timeout=300,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    if status.returncode != 0:
        return None
    entries, items = set(), iter(status.stdout.split("\0"))
    for item in items:
        if not item:
            continue
        if "R" in item[:2] or "C" in item[:2]:  # a rename or copy: next, the path it came from
            next(items, None)
        if not _is_cache(item[3:]):
            entries.add(item)
    return frozenset(entries)


def pytest_sessionstart(session: pytest.Session) -> None:
    """Note what the checkout holds before the first test (in the controller, not in a
    pytest-xdist worker: the controller ends last)."""
    if hasattr(session.config, "workerinput"):
        return
    before = checkout_entries()
    if before is not None:
        session.config.stash[_CHECKOUT_BEFORE] = before


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    """Fail the session when it left files in the checkout that were not there before it
    (what was there already is left out; caches are allowed); the files are listed in the
    terminal summary."""
    before = session.config.stash.get(_CHECKOUT_BEFORE, None)
    after = checkout_entries() if before is not None else None
    if after is None:
        return
    left = sorted(after - before)
    if not left:
        return
    session.config.stash[_CHECKOUT_LEFT] = left
    if session.config.pluginmanager.get_plugin("terminalreporter") is None:
        print(*_left_lines(left), sep="\n", file=sys.stderr)
    if session.exitstatus in (pytest.ExitCode.OK, pytest.ExitCode.NO_TESTS_COLLECTED):
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def _left_lines(left: list[str]) -> list[str]:
    head = (
        f"tests left {len(left)} file(s) in the checkout {ROOT} (git status; a test writes under"
        " tmp_path only):"
    )
    more = [f"  ... and {len(left) - 20} more"] if len(left) > 20 else []
    return [head, *(f"  {entry}" for entry in left[:20]), *more]


def pytest_terminal_summary(terminalreporter, exitstatus: int, config: pytest.Config) -> None:
    left = config.stash.get(_CHECKOUT_LEFT, None)
    if left:
        terminalreporter.write_sep("=", "files left in the checkout", red=True)
        for line in _left_lines(left):
            terminalreporter.write_line(line)
