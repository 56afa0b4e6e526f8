"""skrl: examples/skrl_mappo.py trains a few hundred steps with masks and never takes an invalid
action."""

from __future__ import annotations

from smoke import STRICT, check_result, require_example


def test_skrl_mappo_smoke(tmp_path):
    example = require_example("skrl", "skrl_mappo")
    result = example.train(
        steps=300, rollouts=100, scenario="grid_small", out=str(tmp_path / "skrl"), **STRICT
    )
    check_result(result, "skrl", min_agent_steps=1200)
    assert any((tmp_path / "skrl").rglob("*.pt")), "skrl's checkpoints go under out"
