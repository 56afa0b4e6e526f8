"""Discounting per simulated second (hyperparameters.gamma_per_s): the buffer's GAE, and SB3
using it."""

from types import SimpleNamespace

import numpy as np
import pytest

th = pytest.importorskip("torch")
pytest.importorskip("sb3_contrib")

from carshare_agents.discount import (  # noqa: E402
    PerSecondMaskableDictRolloutBuffer,
    StepDurations,
)
from carshare_agents.training import load_train_config, train  # noqa: E402
from conftest import SHORT  # noqa: E402
from gymnasium import spaces  # noqa: E402
from sb3_contrib.common.maskable.buffers import MaskableDictRolloutBuffer  # noqa: E402

from carshare_env.config import load_config  # noqa: E402

OBS = spaces.Dict({"observation": spaces.Box(0.0, 1.0, (2,), np.float32)})
ACT = spaces.Discrete(3)
GAMMA, LAM = 0.9, 0.8


def _fill(buf, rewards, values, starts, durations=None, handed=None):
    """Add T steps of 1 env; ``handed`` = the reward SB3 passes (with its bootstrap), else the
    raw one."""
    for t in range(len(rewards)):
        if durations is not None:
            buf.durations = SimpleNamespace(
                last_step_s=np.array([durations[t]]),
                last_rewards=np.array([rewards[t]], np.float32),
            )
        r = rewards[t] if handed is None else handed[t]
        buf.add(
            {"observation": np.zeros((1, 2), np.float32)},
            np.zeros((1, 1)),
            np.array([r], np.float32),
            np.array([starts[t]], np.float32),
            th.tensor([values[t]]),
            th.zeros(1),
            action_masks=np.ones((1, 3), np.float32),
        )


def _buffers(n):
    ours = PerSecondMaskableDictRolloutBuffer(
        n, OBS, ACT, "cpu", gae_lambda=LAM, gamma=GAMMA, n_envs=1, gamma_per_s=0.95
    )
    sb3 = MaskableDictRolloutBuffer(n, OBS, ACT, "cpu", gae_lambda=LAM, gamma=GAMMA, n_envs=1)
    return ours, sb3


def test_gae_discounts_each_step_by_gamma_per_s_to_its_duration():
    rewards, values, starts = (
        [1.0, 0.0, 2.0, 0.5],
        [0.3, 0.2, 0.1, 0.4],
        [1, 0, 0, 1],
    )  # an episode ends after step 2
    dts = [2.0, 10.0, 5.0, 1.0]
    ours, _ = _buffers(4)
    _fill(ours, rewards, values, starts, dts)
    last_value, last_done = 0.7, 0.0
    ours.compute_returns_and_advantage(th.tensor([last_value]), np.array([last_done]))
    g = 0.95 ** np.array(dts)
    adv, expected = 0.0, np.zeros(4)
    for t in reversed(range(4)):  # the semi-MDP GAE, written out
        next_v, not_done = (
            (last_value, 1 - last_done) if t == 3 else (values[t + 1], 1 - starts[t + 1])
        )
        delta = rewards[t] + g[t] * next_v * not_done - values[t]
        adv = delta + g[t] * LAM * not_done * adv
        expected[t] = adv
    np.testing.assert_allclose(ours.advantages[:, 0], expected, rtol=1e-5)
    np.testing.assert_allclose(ours.returns[:, 0], expected + values, rtol=1e-5)
    np.testing.assert_allclose(ours.step_gammas[:, 0], g, rtol=1e-6)


def test_equal_durations_reduce_to_sb3s_per_step_gamma():
    rewards, values, starts = [1.0, -0.5, 2.0, 0.0, 0.3], [0.3, 0.2, 0.1, 0.4, 0.0], [1, 0, 1, 0, 0]
    d = np.log(GAMMA) / np.log(0.95)  # 0.95 ** d == GAMMA
    ours, sb3 = _buffers(5)
    _fill(ours, rewards, values, starts, [d] * 5)
    _fill(sb3, rewards, values, starts)
    for buf in (ours, sb3):
        buf.compute_returns_and_advantage(th.tensor([0.25]), np.array([0.0]))
    np.testing.assert_allclose(ours.advantages, sb3.advantages, rtol=1e-5)


def test_truncation_bootstrap_is_rediscounted_per_second():
    """SB3 hands r + gamma * V(terminal); the buffer stores r + g_t * V(terminal)."""
    ours, _ = _buffers(1)
    v_term, dt = 4.0, 7.0
    _fill(ours, [1.0], [0.0], [1], [dt], handed=[1.0 + GAMMA * v_term])
    assert ours.rewards[0, 0] == pytest.approx(1.0 + 0.95**dt * v_term, rel=1e-6)


def test_training_with_gamma_per_s_uses_the_per_second_buffer(tmp_path):
    cfg = load_train_config(
        {
            "scenario": "paper_campus",
            "env_overrides": SHORT,
            "max_cycles": 5,
            "n_envs": 1,
            "total_timesteps": 96,
            "hyperparameters": {
                "n_steps": 16,
                "batch_size": 48,
                "n_epochs": 1,
                "gamma_per_s": 0.999,
            },
            "evaluation": {"seeds": [], "metric": "total_tasks", "mode": "max"},
            "checkpoint_every_steps": 0,
            "progress_every_steps": 0,
        }
    )
    seen = []
    original = PerSecondMaskableDictRolloutBuffer.compute_returns_and_advantage

    def spy(self, last_values, dones):
        seen.append((self.step_gammas.copy(), self.durations.last_step_s.copy()))
        return original(self, last_values, dones)

    PerSecondMaskableDictRolloutBuffer.compute_returns_and_advantage = spy
    try:
        result = train(cfg, tmp_path / "run")
    finally:
        PerSecondMaskableDictRolloutBuffer.compute_returns_and_advantage = original
    assert len(seen) == 2  # two rollouts of 16 x 3 slots
    gammas = np.concatenate([s[0].ravel() for s in seen])
    assert (
        np.all((gammas > 0.9) & (gammas < 1.0)) and np.ptp(gammas) > 0
    )  # steps of varying simulated length
    # the last step's g_t is 0.999 ** the wrapper's dt_s
    np.testing.assert_allclose(seen[-1][0][-1], 0.999 ** seen[-1][1], rtol=1e-6)
    from carshare_agents.checkpoint import load_model

    from carshare_env.evaluation.runner import run_jobs

    model, _ = load_model(result.final_model)  # the evaluator loads it as any checkpoint
    assert model.rollout_buffer_kwargs == {"gamma_per_s": 0.999}
    cfg_env = load_config("paper_campus", {"horizon_s": 100, "traffic": {"warmup_s": 0}})
    assert (
        run_jobs(cfg_env, [str(result.final_model)], [500], workers=1)[0].summary["total_tasks"]
        >= 0
    )
    from carshare_agents.training import resume

    seen.clear()
    PerSecondMaskableDictRolloutBuffer.compute_returns_and_advantage = spy
    try:  # a resumed run loads the buffer class from the checkpoint and links it to the new wrapper
        assert resume(result.run_dir, total_timesteps=144).num_timesteps == 144
    finally:
        PerSecondMaskableDictRolloutBuffer.compute_returns_and_advantage = original
    assert len(seen) == 1


def test_step_durations_wrapper_keeps_masks_and_timing():
    from carshare_agents.vec_env import CarShareVecEnv
    from sb3_contrib.common.maskable.utils import get_action_masks, is_masking_supported

    venv = StepDurations(CarShareVecEnv("paper_campus", n_envs=1, overrides={"horizon_s": 120}))
    venv.reset()
    assert is_masking_supported(venv) and get_action_masks(venv).shape == (3, 7)
    _, rewards, _, infos = venv.step(np.zeros(3, np.int64))
    np.testing.assert_array_equal(venv.last_step_s, [i["dt_s"] for i in infos])
    np.testing.assert_array_equal(venv.last_rewards, rewards)
    assert venv.unwrapped.env_step_time_s > 0


def test_independent_models_train_with_gamma_per_s(tmp_path):
    from carshare_agents.discount import PerSecondMaskableDictRolloutBuffer as Buffer

    cfg = load_train_config(
        {
            "scenario": "paper_campus",
            "env_overrides": SHORT,
            "max_cycles": 5,
            "n_envs": 1,
            "total_timesteps": 96,
            "policy_sharing": "independent",
            "hyperparameters": {
                "n_steps": 16,
                "batch_size": 16,
                "n_epochs": 1,
                "gamma_per_s": 0.999,
            },
            "evaluation": {"seeds": [], "metric": "total_tasks", "mode": "max"},
            "checkpoint_every_steps": 0,
            "progress_every_steps": 0,
        }
    )
    calls = []
    original = Buffer.compute_returns_and_advantage

    def spy(self, last_values, dones):
        calls.append(self.durations is not None and np.all(self.step_gammas < 1.0))
        return original(self, last_values, dones)

    Buffer.compute_returns_and_advantage = spy
    try:
        train(cfg, tmp_path / "run")
    finally:
        Buffer.compute_returns_and_advantage = original
    assert calls and all(calls)  # one rollout per round, each CAV model on its own wrapped view
