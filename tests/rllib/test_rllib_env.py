"""carshare-env under RLlib: RLlib's own env checks, the observation-key wrapper, the masked
module."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("ray.rllib")
pytest.importorskip("torch")

import gymnasium  # noqa: E402
import torch  # noqa: E402
from carshare_agents.rllib.env import RLlibObservationKeys, env_config_mapping, make_env, register  # noqa: E402
from carshare_agents.rllib.module import MaskedPPOTorchRLModule  # noqa: E402
from conftest import shrunk  # noqa: E402
from ray.rllib.core.rl_module.rl_module import RLModuleSpec  # noqa: E402
from ray.rllib.env.multi_agent_env import MultiAgentEnv  # noqa: E402
from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv  # noqa: E402
from ray.rllib.utils.pre_checks.env import check_multiagent_environments  # noqa: E402

import carshare_env  # noqa: E402
from carshare_env.config import load_config, scenario_names  # noqa: E402


def _config(name: str, **extra):
    return load_config(name, shrunk(name, extra) or None)  # city_large shrunk


@pytest.mark.parametrize("name", scenario_names())
def test_rllib_env_checker_passes_on_every_shipped_scenario(name):
    env = make_env(env_config_mapping(_config(name), 20))
    assert isinstance(env, ParallelPettingZooEnv) and isinstance(env, MultiAgentEnv)
    check_multiagent_environments(
        env
    )  # RLlib's own checks (reset, step with sampled actions, dict keys, rewards)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=3)
    steps = 0
    while (
        True
    ):  # our own: every observation lies in the RLlib-facing space (RLlib's checker does not look)
        for agent, o in obs.items():
            assert env.observation_space[agent].contains(o), (name, agent)
            assert o["action_mask"].dtype == np.float32 and o["action_mask"][0] == 1.0
        actions = {a: int(rng.choice(np.flatnonzero(o["action_mask"]))) for a, o in obs.items()}
        obs, rewards, terms, truncs, infos = env.step(actions)
        steps += 1
        assert set(rewards) <= set(env.possible_agents)
        if truncs["__all__"] or terms["__all__"]:
            break
    assert steps == 20
    stats = [i["carshare_episode"] for i in infos.values() if "carshare_episode" in i]
    assert len(stats) == 1 and stats[0]["invalid_actions"] == 0
    assert set(stats[0]["reward_components"]) == {
        "delivery",
        "pickup",
        "time_cost",
        "info_gain",
        "team_aoi",
        "team_delivery",
    }


def test_wrapper_renames_keys_without_touching_the_env():
    base = carshare_env.parallel_env("grid_small", max_cycles=5)
    wrapped = RLlibObservationKeys(base)
    assert set(base.observation_space("cav_0").spaces) == {"observation", "action_mask"}
    assert set(wrapped.observation_space("cav_0").spaces) == {"observations", "action_mask"}
    assert wrapped.observation_space("cav_0") is wrapped.observation_space("cav_0")
    obs, _ = wrapped.reset(seed=1)
    raw, _ = carshare_env.parallel_env("grid_small", max_cycles=5).reset(seed=1)
    for a in obs:
        np.testing.assert_array_equal(obs[a]["observations"], raw[a]["observation"])
        np.testing.assert_array_equal(
            obs[a]["action_mask"], raw[a]["action_mask"].astype(np.float32)
        )
    assert wrapped.sim is base.sim and wrapped.unwrapped is base
    with pytest.raises(KeyError, match="unknown agent"):
        wrapped.observation_space("car_9")


def test_parallel_pettingzoo_env_render_passes_its_argument():
    # ParallelPettingZooEnv.render() calls par_env.render(self.render_mode)
    pytest.importorskip("matplotlib")
    env = make_env({**env_config_mapping(load_config("grid_small"), 3), "render_mode": "rgb_array"})
    assert env.render_mode == "rgb_array"
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8


def test_registered_env_name_builds_the_env():
    from ray.tune.registry import ENV_CREATOR, _global_registry

    name = register()
    creator = _global_registry.get(ENV_CREATOR, name)
    env = creator(env_config_mapping(load_config("paper_campus"), 2))
    assert sorted(env.possible_agents) == ["cav_0", "cav_1", "cav_2"]


def test_masked_module_never_samples_a_masked_action():
    env = make_env(env_config_mapping(load_config("paper_campus"), 2))
    module = RLModuleSpec(
        module_class=MaskedPPOTorchRLModule,
        observation_space=env.observation_space["cav_0"],
        action_space=env.action_space["cav_0"],
        model_config={"fcnet_hiddens": [16]},
    ).build()
    rng = np.random.default_rng(0)
    masks = (rng.random((500, 7)) < 0.3).astype(np.float32)
    masks[:, 0] = 1.0
    batch = {
        "obs": {
            "observations": torch.as_tensor(rng.random((500, 58), np.float32)),
            "action_mask": torch.as_tensor(masks),
        }
    }
    for forward in (module.forward_exploration, module.forward_inference, module.forward_train):
        logits = forward({"obs": dict(batch["obs"])})["action_dist_inputs"]
        dist = torch.distributions.Categorical(logits=logits)
        for _ in range(5):
            acts = dist.sample().numpy()
            assert masks[np.arange(500), acts].all()
    values = module.compute_values({"obs": dict(batch["obs"])})
    assert values.shape == (500,)
    assert set(batch["obs"]) == {
        "observations",
        "action_mask",
    }  # the batch is not modified in place
    with pytest.raises(ValueError, match="'observations' and 'action_mask'"):
        RLModuleSpec(
            module_class=MaskedPPOTorchRLModule,
            observation_space=gymnasium.spaces.Box(0, 1, (3,)),
            action_space=env.action_space["cav_0"],
        ).build()
