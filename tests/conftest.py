"""Helpers shared by the test files: small scenarios, an env builder, random masked actions and
the PettingZoo checkers' expected warnings.

The plain helpers are imported by name (``from conftest import CITY_SHRINK, make_env``; pytest
puts this folder on ``sys.path``); ``quiet_checker_warnings`` is a fixture.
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
