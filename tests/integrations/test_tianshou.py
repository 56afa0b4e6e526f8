"""tianshou: examples/tianshou_dqn.py trains a few hundred steps with masks and never takes an
invalid action."""

from __future__ import annotations

from smoke import STRICT, check_result, require_example


def test_tianshou_dqn_smoke():
    example = require_example("tianshou", "tianshou_dqn")
    result = example.train(steps=300, collect_per_update=50, scenario="grid_small", **STRICT)
    check_result(result, "tianshou", min_agent_steps=300)
