"""The examples/ scripts as smoke tests, one file per library.

A test is skipped where its library is not installed, except under
``CARSHARE_REQUIRE_INTEGRATIONS=1`` (what scripts/test.sh sets for the integration suites),
where a missing library fails the test: a green CI means that every library ran.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
# every smoke run: a masked (or out-of-range) action raises instead of becoming a counted no-op
STRICT = {"horizon_s": 300, "env": {"invalid_action": "raise"}}


def require_example(library: str, module: str):
    """The example module ``module`` once ``library`` imports; skip (or fail, see above)
    otherwise."""
    if importlib.util.find_spec(library) is None:
        message = f"{library} is not installed (pip install 'carshare-env[{library}]')"
        if os.environ.get("CARSHARE_REQUIRE_INTEGRATIONS") == "1":
            pytest.fail(message + " but CARSHARE_REQUIRE_INTEGRATIONS=1", pytrace=False)
        pytest.skip(message)
    if str(EXAMPLES) not in sys.path:
        sys.path.insert(0, str(EXAMPLES))
    return importlib.import_module(module)


def check_result(result: dict, library: str, min_agent_steps: int) -> None:
    assert result["library"] == library
    assert result["updates"] >= 1, result  # training ran
    assert result["agent_steps"] >= min_agent_steps, result
    assert result["invalid_actions"] == 0, result
