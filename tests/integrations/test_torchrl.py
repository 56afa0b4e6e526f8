"""torchrl: examples/torchrl_mappo.py trains a few hundred steps with masks and never takes an
invalid action."""

from __future__ import annotations

from smoke import STRICT, check_result, require_example


def test_torchrl_mappo_smoke():
    example = require_example("torchrl", "torchrl_mappo")
    result = example.train(steps=300, frames_per_batch=100, scenario="grid_small", **STRICT)
    check_result(result, "torchrl", min_agent_steps=1200)
