"""agilerl: examples/agilerl_ippo.py trains a few hundred steps with masks and never takes an
invalid action."""

from __future__ import annotations

from smoke import STRICT, check_result, require_example


def test_agilerl_ippo_smoke():
    example = require_example("agilerl", "agilerl_ippo")
    result = example.train(steps=300, learn_step=100, scenario="grid_small", **STRICT)
    check_result(result, "agilerl", min_agent_steps=1200)
