"""API conformance of the RL adapters: PettingZoo / Gymnasium / SB3 checkers, observation
ranges, seeding and determinism on every shipped scenario, registration, and a tiny
MaskablePPO run."""

from __future__ import annotations

import functools
import importlib
import types
import warnings

import gymnasium
import numpy as np
import pettingzoo
import pytest
from conftest import make_env, random_masked_actions, shrunk
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    seed_test,
)

import carshare_env
from carshare_env.config import scenario_names
from carshare_env.envs.single_agent import CarShareSingleAgentEnv

SCENARIOS = scenario_names()
CYCLES = 40


def test_shipped_scenarios():
    assert set(SCENARIOS) >= {"paper_campus", "grid_small", "city_large"}


def make_par(name: str, max_cycles: int | None = CYCLES, **extra):
    return make_env(name, max_cycles=max_cycles, **extra)


def make_aec(name: str, max_cycles: int | None = CYCLES, **extra):
    return carshare_env.env(name, max_cycles=max_cycles, **shrunk(name, extra))


def canon(x):
    """Nested infos/obs as plain comparable structures (arrays to lists)."""
    if isinstance(x, dict):
        return {k: canon(v) for k, v in sorted(x.items())}
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    return x


def rollout(env, seed: int, action_seed: int, options=None) -> list:
    """Every (obs, rewards, terms, truncs, infos) of a whole episode with random masked actions."""
    rng = np.random.default_rng(action_seed)
    obs, infos = env.reset(seed=seed, options=options)
    traj = [(canon(obs), canon(infos))]
    while env.agents:
        obs, rew, term, trunc, infos = env.step(random_masked_actions(obs, rng))
        traj.append((canon(obs), canon(rew), canon(term), canon(trunc), canon(infos)))
    return traj


# ---------------------------------------------------------------------------- PettingZoo checkers


@pytest.mark.usefixtures("quiet_checker_warnings")
@pytest.mark.parametrize("name", SCENARIOS)
def test_parallel_api(name):
    parallel_api_test(make_par(name), num_cycles=CYCLES)


@pytest.mark.usefixtures("quiet_checker_warnings")
@pytest.mark.parametrize("name", SCENARIOS)
def test_aec_api(name):
    api_test(make_aec(name), num_cycles=CYCLES)


@pytest.mark.usefixtures("quiet_checker_warnings")
@pytest.mark.parametrize("name", SCENARIOS)
def test_aec_seed(name):
    seed_test(lambda: make_aec(name), num_cycles=CYCLES)


@pytest.mark.usefixtures("quiet_checker_warnings")
@pytest.mark.parametrize("name", SCENARIOS)
def test_parallel_seed(name):
    # upstream stops after one step (it calls any() on a dict): our own determinism test below
    # covers whole episodes
    parallel_seed_test(lambda: make_par(name), num_cycles=CYCLES)


@pytest.mark.usefixtures("quiet_checker_warnings")
@pytest.mark.parametrize("name", SCENARIOS)
def test_max_cycles(name):
    kw = shrunk(name)
    mod = types.SimpleNamespace(
        parallel_env=functools.partial(carshare_env.parallel_env, name, **kw),
        env=functools.partial(carshare_env.env, name, **kw),
    )
    max_cycles_test(mod)


# --------------------------------------------------------------------- our own whole-episode checks


def short_episode(name: str, **extra):
    """A whole episode that ends on the horizon (not max_cycles), short enough to be quick."""
    return make_par(name, max_cycles=None, horizon_s=150, **extra)


@pytest.mark.parametrize("name", SCENARIOS)
def test_every_obs_and_state_in_space(name):
    env = short_episode(name)
    rng = np.random.default_rng(0)
    obs, infos = env.reset(seed=7)
    steps = decisions = 0
    while True:
        for a, o in obs.items():
            space = env.observation_space(a)
            assert o in space, (steps, a, o)
            assert o["observation"].dtype == np.float32 and o["action_mask"].dtype == np.int8
            assert np.isfinite(o["observation"]).all()
            decisions += int(o["action_mask"].sum() > 1)
        state = env.state()
        assert state in env.state_space, steps
        assert state.shape == env.state_space.shape and state.dtype == env.state_space.dtype
        if not env.agents:
            break
        obs, rew, term, trunc, infos = env.step(random_masked_actions(obs, rng))
        steps += 1
        if env.agents:
            assert set(obs) == set(env.agents)
    assert infos and all(i["sim_time_s"] == pytest.approx(150.0) for i in infos.values())
    assert decisions > 0  # random actions were actually exercised


@pytest.mark.parametrize("name", SCENARIOS)
def test_whole_episode_determinism(name):
    a = rollout(short_episode(name), seed=11, action_seed=5)
    b = rollout(short_episode(name), seed=11, action_seed=5)
    assert len(a) == len(b) > 3
    for k, (x, y) in enumerate(zip(a, b, strict=True)):
        np.testing.assert_equal(x, y, err_msg=f"step {k}")
    # a different env seed (same action seed) gives a different trajectory
    c = rollout(short_episode(name), seed=12, action_seed=5)
    assert [s[0] for s in a] != [s[0] for s in c]


@pytest.mark.parametrize("name", SCENARIOS)
def test_same_env_reseeding_repeats(name):
    env = short_episode(name)
    a = rollout(env, seed=3, action_seed=1)
    b = rollout(env, seed=3, action_seed=1)  # same instance, after a finished episode
    np.testing.assert_equal(a, b)


@pytest.mark.parametrize("name", SCENARIOS)
def test_unseeded_reset_after_seeded_repeats(name):
    e1, e2 = short_episode(name), short_episode(name)
    first = rollout(e1, seed=123, action_seed=0)
    rollout(e2, seed=123, action_seed=0)
    a = rollout(e1, seed=None, action_seed=0)
    b = rollout(e2, seed=None, action_seed=0)
    np.testing.assert_equal(a, b)
    # ... and the unseeded episode is a new one, not a replay of seed 123
    assert [s[0] for s in a] != [s[0] for s in first]


# ---------------------------------------------------------------- Gymnasium / SB3 single-agent view


def test_gymnasium_check_env():
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make("carshare_env/CarShare-v0", max_cycles=50)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # check_env also makes the env in each render mode; headless, 'human' warns by design
        warnings.filterwarnings("ignore", message="render_mode='human': no display")
        check_env(env.unwrapped)


def test_sb3_check_env():
    from stable_baselines3.common.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(CarShareSingleAgentEnv(max_cycles=50), warn=True)


def test_single_agent_obs_in_space_and_truncation():
    env = CarShareSingleAgentEnv("grid_small", max_cycles=30)
    obs, info = env.reset(seed=0)
    rng = np.random.default_rng(0)
    n = 0
    while True:
        assert obs in env.observation_space
        np.testing.assert_array_equal(env.action_masks(), obs["action_mask"].astype(bool))
        assert "action_mask" not in info  # env.action_mask: obs (v1's default)
        a = int(rng.choice(np.flatnonzero(obs["action_mask"])))
        obs, r, term, trunc, info = env.step(a)
        n += 1
        assert term is False
        assert info["invalid_actions"] == 0
        if trunc:
            break
    assert n == 30


@pytest.mark.parametrize("name", SCENARIOS)
def test_space_shapes_do_not_depend_on_the_map(name):
    env = make_par(name)
    n = len(env.possible_agents)
    assert env.possible_agents == [f"cav_{i}" for i in range(env.config.fleet.n_cavs)]
    # 58 base features; the v1 tasks (observation.features: route_risk) add 8 per slot + 2
    d = {"base": 58, "route_risk": 58 + 6 * 8 + 2}[env.config.observation.features]
    for a in env.possible_agents:
        space = env.observation_space(a)
        assert space["observation"].shape == (d,) and space["observation"].dtype == np.float32
        assert space["action_mask"].shape == (7,) and space["action_mask"].dtype == np.int8
        assert env.action_space(a) == gymnasium.spaces.Discrete(7)
    assert env.state_space.shape == (n * d,)


def test_single_agent_steps_until_cav0_decides():
    env = CarShareSingleAgentEnv("grid_small", max_cycles=None, horizon_s=300)
    obs, info = env.reset(seed=0)
    rng = np.random.default_rng(0)
    kinds = {"decision": 0, "max_step": 0}
    while True:
        obs, _, _, trunc, info = env.step(int(rng.choice(np.flatnonzero(obs["action_mask"]))))
        if trunc:
            break
        pending = env.par.sim.pending_decisions().tolist()
        if obs["action_mask"][1:].any():
            assert pending == [0]  # only cav_0 is controlled; the others never wait
            kinds["decision"] += 1
        else:
            assert pending == []
            assert info["dt_s"] == pytest.approx(env.par.config.env.max_step_s)
            kinds["max_step"] += 1
    assert kinds["decision"] > 0
    assert info["sim_time_s"] == pytest.approx(300.0)


# ---------------------------------------------------------------------------- registration


def test_gymnasium_make_with_module_prefix():
    env = gymnasium.make("carshare_env:carshare_env/CarShare-v0", max_cycles=5)
    obs, info = env.reset(seed=0)
    assert obs in env.observation_space
    assert isinstance(env.unwrapped, CarShareSingleAgentEnv)
    env.close()


@pytest.mark.parametrize("kind", ["parallel", "aec"])
def test_pettingzoo_make(kind):
    env = pettingzoo.make(kind, "carshare_env/CarShare-v0", scenario="grid_small", max_cycles=5)
    env.reset(seed=0)
    if kind == "parallel":
        assert isinstance(env, pettingzoo.ParallelEnv)
        assert env.config.name == "grid_small"
        assert env.max_cycles == 5
        assert env.possible_agents == [f"cav_{i}" for i in range(4)]
    else:
        assert isinstance(env, pettingzoo.AECEnv)
        assert env.unwrapped.config.name == "grid_small"
        assert env.possible_agents == [f"cav_{i}" for i in range(4)]


def test_reimport_does_not_warn_about_registration():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        importlib.reload(carshare_env)
        importlib.reload(carshare_env)
    overriding = [
        w
        for w in caught
        if "overrid" in str(w.message).lower() or "already" in str(w.message).lower()
    ]
    assert not overriding, [str(w.message) for w in overriding]
    assert carshare_env.ENV_ID in gymnasium.registry
    assert carshare_env.ENV_ID in pettingzoo.parallel_registry
    assert carshare_env.ENV_ID in pettingzoo.aec_registry


# -------------------------------------------------------------------------- sb3-contrib MaskablePPO


def test_maskable_ppo_learns_and_predicts_legal_actions():
    sb3_contrib = pytest.importorskip("sb3_contrib")
    env = CarShareSingleAgentEnv("grid_small", max_cycles=50)
    model = sb3_contrib.MaskablePPO(
        "MultiInputPolicy",
        env,
        n_steps=64,
        batch_size=32,
        n_epochs=1,
        seed=0,
        device="cpu",
        policy_kwargs={"net_arch": [16]},
        verbose=0,
    )
    model.learn(total_timesteps=256)
    assert model.num_timesteps >= 256
    obs, _ = env.reset(seed=1)
    non_trivial = 0
    for _ in range(40):
        mask = env.action_masks()
        non_trivial += int(mask.sum() > 1)
        for deterministic in (True, False):
            action, _ = model.predict(obs, action_masks=mask, deterministic=deterministic)
            assert mask[int(action)], (int(action), mask)
        obs, _, _, trunc, info = env.step(action)
        assert info["invalid_actions"] == 0
        if trunc:
            obs, _ = env.reset()
    assert non_trivial > 0
