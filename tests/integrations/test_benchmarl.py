"""benchmarl: examples/benchmarl_mappo.py (CarShareTask + an experiment) trains a few hundred
steps with masks, MAPPO and IPPO, and never takes an invalid action."""

from __future__ import annotations

import pytest
from smoke import STRICT, check_result, require_example


@pytest.mark.parametrize("algorithm", ["mappo", "ippo"])
def test_benchmarl_experiment_smoke(algorithm):
    example = require_example("benchmarl", "benchmarl_mappo")
    result = example.train(
        steps=200,
        frames_per_batch=100,
        max_cycles=50,
        algorithm=algorithm,
        scenario="grid_small",
        **STRICT,
    )
    check_result(result, "benchmarl", min_agent_steps=800)
    assert result["updates"] == 2


def test_the_tasks_are_shipped_scenarios():
    example = require_example("benchmarl", "benchmarl_mappo")
    from carshare_env.config import scenario_names

    assert {t.name.lower() for t in example.CarShareTask} <= set(scenario_names())
    task = example.CarShareTask.GRID_SMALL.get_task({"max_cycles": 5})
    env = task.get_env_fun(num_envs=1, continuous_actions=False, seed=0, device="cpu")()
    assert task.action_mask_spec(env) is not None and task.state_spec(env) is not None
