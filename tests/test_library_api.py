"""What the MARL libraries read: the space dicts, the infos modes, the mask placements, the ids."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pettingzoo
import pytest
from conftest import SHORT
from pettingzoo.test import parallel_api_test

import carshare_env
from carshare_env.config import load_config
from carshare_env.envs.masks import action_mask, with_mask
from carshare_env.envs.parallel import FLAT_INFO_KEYS, INFO_KEYS, LEAN_INFO_KEYS
from carshare_env.envs.rewards import COMPONENTS
from carshare_env.evaluation.runner import run_episode

PLACEMENTS = ("both", "obs", "info")


def make(infos="flat", mask="obs", scenario="grid_small", **overrides):
    env_section = {"infos": infos, "action_mask": mask, **overrides.pop("env", {})}
    return carshare_env.parallel_env(scenario, max_cycles=40, env=env_section, **overrides)


def rollout(env, seed=0, steps=40):
    """(obs, rewards, infos) of every step under a fixed rule: the first legal exit."""
    obs, infos = env.reset(seed=seed)
    out = [(obs, None, infos)]
    for _ in range(steps):
        if not env.agents:
            break
        acts = {a: int(np.flatnonzero(action_mask(obs[a], infos[a]))[-1]) for a in env.agents}
        obs, rew, _, _, infos = env.step(acts)
        out.append((obs, rew, infos))
    return out


def test_space_dicts_hold_the_cached_spaces():
    env = make()
    assert set(env.observation_spaces) == set(env.action_spaces) == set(env.possible_agents)
    for a in env.possible_agents:
        assert env.observation_spaces[a] is env.observation_space(a)
        assert env.action_spaces[a] is env.action_space(a)
    assert env.state_space.shape == (len(env.possible_agents) * env.obs_builder.size,)


def test_defaults_are_flat_infos_and_the_mask_in_obs():
    env = carshare_env.parallel_env("grid_small")
    assert (env.infos_mode, env.mask_placement) == ("flat", "obs")
    obs, infos = env.reset(seed=0)
    a = env.agents[0]
    assert set(obs[a]) == {"observation", "action_mask"} and "action_mask" not in infos[a]


@pytest.mark.parametrize("mask", PLACEMENTS)
def test_mask_placement(mask):
    env = make(mask=mask)
    obs, infos = env.reset(seed=0)
    a = env.agents[0]
    space = env.observation_space(a)
    if mask == "info":
        assert isinstance(space, gymnasium.spaces.Box) and isinstance(obs[a], np.ndarray)
    else:
        assert set(space.spaces) == {"observation", "action_mask"}
    assert ("action_mask" in infos[a]) == (mask in ("both", "info"))
    np.testing.assert_array_equal(action_mask(obs[a], infos[a]), env.action_masks()[a])
    for o, _, i in rollout(env):
        for agent in o:
            assert o[agent] in env.observation_space(agent)
            assert action_mask(o[agent], i[agent]).dtype == np.int8


def test_graph_mode_info_placement_drops_only_the_mask_key():
    full = make(mask="both", observation={"mode": "graph"})
    bare = make(mask="info", observation={"mode": "graph"})
    assert set(full.observation_space("cav_0").spaces) - set(
        bare.observation_space("cav_0").spaces
    ) == {"action_mask"}
    obs, infos = bare.reset(seed=0)
    assert "action_mask" not in obs["cav_0"] and obs["cav_0"] in bare.observation_space("cav_0")
    assert set(with_mask(obs["cav_0"], infos["cav_0"])) == set(full.policy_observation_space.spaces)


def test_observations_are_the_same_under_every_placement():
    runs = {m: rollout(make(mask=m)) for m in PLACEMENTS}
    for steps in zip(*runs.values()):
        ref_obs, _, ref_infos = steps[0]
        for obs, _, infos in steps[1:]:
            for a in ref_obs:
                x, y = with_mask(ref_obs[a], ref_infos[a]), with_mask(obs[a], infos[a])
                for k in x:
                    np.testing.assert_array_equal(x[k], y[k])


def test_flat_infos_are_numbers_and_match_the_full_ones():
    full, flat = rollout(make(infos="full")), rollout(make(infos="flat"))
    env = make()
    for (_, rew, fi), (_, _, ti) in zip(full, flat):
        for a in fi:
            assert set(ti[a]) == set(FLAT_INFO_KEYS) - {"action_mask"}
            assert all(isinstance(v, (int, float)) for v in ti[a].values()), ti[a]
            assert env.traffic_phase_names[ti[a]["traffic_phase"]] == fi[a]["phase"]
            assert env.cav_phase_names[ti[a]["cav_phase"]] == fi[a]["cav_phase"]
            assert {c: ti[a][f"reward_{c}"] for c in COMPONENTS} == fi[a]["reward_components"]
            if rew is not None:
                assert sum(ti[a][f"reward_{c}"] for c in COMPONENTS) == pytest.approx(rew[a])
            assert set(fi[a]) == set(INFO_KEYS) - {"action_mask"}


def test_flat_info_types_never_change_within_an_episode():
    types = None
    for _, _, infos in rollout(make(infos="flat", mask="info")):
        for i in infos.values():
            t = {k: type(v) for k, v in i.items()}
            types = types or t
            assert t == types


def test_lean_infos_keep_what_a_trainer_needs():
    for mask in PLACEMENTS:
        for _, _, infos in rollout(make(infos="lean", mask=mask), steps=5):
            for i in infos.values():
                expect = set(LEAN_INFO_KEYS) - (
                    set() if mask in ("both", "info") else {"action_mask"}
                )
                assert set(i) == expect


def test_reward_components_and_invalid_actions_on_the_env_whatever_the_infos():
    env = make(infos="lean")
    env.reset(seed=0)
    _, rew, _, _, infos = env.step(
        {a: 6 for a in env.agents}
    )  # slot 6 is never legal on grid_small
    for k, a in enumerate(env.possible_agents):
        assert sum(env.last_reward_components[c][k] for c in COMPONENTS) == pytest.approx(rew[a])
        assert env.invalid_actions[k] == infos[a]["invalid_actions"] == 1


@pytest.mark.parametrize("mask", PLACEMENTS)
def test_pettingzoo_parallel_api_test_under_every_placement(mask):
    parallel_api_test(make(mask=mask), num_cycles=30)


def test_ids_v0_keeps_the_old_layout_and_v1_the_defaults():
    assert (
        carshare_env.ENV_ID == "carshare_env/CarShare-v1"
        and carshare_env.ENV_ID in carshare_env.ENV_IDS
    )
    v0 = pettingzoo.make(
        "parallel", "carshare_env/CarShare-v0", scenario="grid_small", env={"max_step_s": 30}
    )
    assert (v0.infos_mode, v0.mask_placement, v0.config.env.max_step_s) == (
        "full",
        "both",
        30,
    )  # merged, not replaced
    v1 = pettingzoo.make("parallel", "carshare_env/CarShare-v1", scenario="grid_small")
    assert (v1.infos_mode, v1.mask_placement) == ("flat", "obs")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # gymnasium: "v0 is out of date"
        single = gymnasium.make("carshare_env/CarShare-v0", scenario="grid_small")
    assert single.unwrapped.par.infos_mode == "full"


def test_without_pettingzoos_registry_registration_warns_once(monkeypatch):
    monkeypatch.delattr(pettingzoo, "register")
    with pytest.warns(UserWarning, match="no registry") as record:
        carshare_env._register()
    assert len(record) == 1 and carshare_env.ENV_ID in gymnasium.registry


@pytest.mark.parametrize("policy", ["aoi_shortest_path", "random"])
def test_evaluator_gives_the_same_episode_under_every_layout(policy):
    import carshare_baselines  # noqa: F401  fills the registry

    summaries = []
    for infos in ("full", "lean"):
        for mask in PLACEMENTS:
            cfg = load_config("grid_small", {**SHORT, "env": {"infos": infos, "action_mask": mask}})
            summaries.append(run_episode(cfg, policy, seed=3).summary)
    assert all(s == summaries[0] for s in summaries[1:])
    assert summaries[0]["total_tasks"] > 0


@pytest.mark.parametrize("mask", PLACEMENTS)
def test_sb3_vec_env_trains_masked_under_every_placement(mask):
    pytest.importorskip("sb3_contrib")
    from carshare_agents.vec_env import CarShareVecEnv
    from sb3_contrib import MaskablePPO

    overrides = {**SHORT, "env": {"action_mask": mask, "infos": "lean", "invalid_action": "raise"}}
    venv = CarShareVecEnv("grid_small", n_envs=1, overrides=overrides, seed=0)
    ref = CarShareVecEnv(
        "grid_small", n_envs=1, overrides={**SHORT, "env": {"action_mask": "both"}}, seed=0
    )
    assert (
        venv.observation_space == ref.observation_space
    )  # the Dict with the mask, as checkpoints expect
    obs, ref_obs = venv.reset(), ref.reset()
    for k in obs:
        np.testing.assert_array_equal(obs[k], ref_obs[k])
    np.testing.assert_array_equal(venv.action_masks(), ref.action_masks())
    model = MaskablePPO(
        "MultiInputPolicy", venv, n_steps=32, batch_size=32, n_epochs=1, seed=0, device="cpu"
    )
    model.learn(64)  # a masked action would raise (env.invalid_action: raise)
    assert model.num_timesteps >= 64
