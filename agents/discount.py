"""Discounting per simulated second (``hyperparameters.gamma_per_s``) for SB3's PPO and MaskablePPO.

The env is event-driven: one step runs until the next route choice, so its simulated length
``dt_s`` varies (a few seconds to ``env.max_step_s``). SB3 discounts by ``gamma`` per step,
so a reward 10 steps away counts the same whether they took 30 s or 300 s. With
``gamma_per_s`` set, step ``t`` of a slot is discounted by ``g_t = gamma_per_s ** dt_s(t)``
(the semi-MDP form), in GAE and in the returns:

    delta_t = r_t + g_t * V(s_{t+1}) * (1 - done_{t+1}) - V(s_t)
    A_t     = delta_t + g_t * lambda * (1 - done_{t+1}) * A_{t+1}

``lambda`` (``gae_lambda``) stays per step. ``r_t`` is the env's reward of the step, summed
over its simulated seconds without discounting inside the step.

How it reaches SB3 (read from SB3 2.x / sb3-contrib's ``collect_rollouts``):

- :class:`StepDurations` wraps the training VecEnv and keeps the last step's ``dt_s`` per
  slot (from ``infos[i]["dt_s"]``, present in every ``env.infos`` mode) and the raw rewards;
- the rollout buffers below (:class:`PerSecondDictRolloutBuffer`, and
  :class:`PerSecondMaskableDictRolloutBuffer` for MaskablePPO) store ``g_t`` with each
  transition and compute GAE with it;
- at a truncation SB3 adds ``gamma * V(terminal observation)`` to the reward before handing
  it to the buffer (``rewards[idx] += self.gamma * terminal_value``, with the per-step
  ``gamma``); the buffer takes that term back out (the handed reward minus the raw one) and
  puts in ``g_t * V(terminal)`` instead, so the bootstrap is discounted per second too.

The buffer class and ``gamma_per_s`` go in through SB3's own ``rollout_buffer_class`` /
``rollout_buffer_kwargs``; the trainer links the buffer to the wrapper with :func:`attach`
after building or loading a model (the link is not saved with the model). The option is
off by default, which leaves SB3's per-step discounting (and the shipped checkpoint) as is.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sb3_contrib.common.maskable.buffers import MaskableDictRolloutBuffer
from stable_baselines3.common.buffers import DictRolloutBuffer
from stable_baselines3.common.vec_env import VecEnvWrapper


class StepDurations(VecEnvWrapper):
    """A VecEnv wrapper that records each step's simulated length per slot and its raw rewards."""

    def __init__(self, venv) -> None:
        super().__init__(venv)
        self.last_step_s = np.zeros(
            self.num_envs, np.float64
        )  # (num_envs,) [s] dt_s of the last step
        self.last_rewards = np.zeros(
            self.num_envs, np.float32
        )  # (num_envs,) rewards as the env returned them

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        self.last_step_s = np.array([float(info["dt_s"]) for info in infos], np.float64)
        self.last_rewards = np.array(
            rewards, np.float32, copy=True
        )  # SB3 adds its bootstrap to `rewards` in place
        return obs, rewards, dones, infos

    @property
    def env_step_time_s(self) -> float:
        return self.venv.env_step_time_s


class _PerSecond:
    """The per-second discount of a rollout buffer (mixed into SB3's Dict rollout buffers)."""

    def __init__(self, *args: Any, gamma_per_s: float, **kwargs: Any) -> None:
        if not 0.0 < gamma_per_s <= 1.0:
            raise ValueError(f"gamma_per_s must lie in (0, 1], got {gamma_per_s!r}")
        self.gamma_per_s = float(gamma_per_s)
        self.durations: StepDurations | None = None
        super().__init__(*args, **kwargs)

    def reset(self) -> None:
        self.step_gammas = np.zeros(
            (self.buffer_size, self.n_envs), np.float32
        )  # (n_steps, n_envs) g_t
        super().reset()

    def add(self, obs, action, reward, episode_start, value, log_prob, **kwargs) -> None:
        src = self.durations
        if src is None:
            raise RuntimeError(
                "per-second discounting: the rollout buffer is not attached to a StepDurations"
                " VecEnv wrapper (carshare_agents.discount.attach)"
            )
        g = self.gamma_per_s**src.last_step_s
        raw = src.last_rewards.astype(np.float64)
        bootstrap = (
            np.asarray(reward, np.float64).reshape(-1) - raw
        )  # gamma * V(terminal) at truncations, else 0
        reward = (raw + g / self.gamma * bootstrap).astype(np.float32)
        self.step_gammas[self.pos] = g
        super().add(obs, action, reward, episode_start, value, log_prob, **kwargs)

    def compute_returns_and_advantage(self, last_values, dones: np.ndarray) -> None:
        last_values = last_values.clone().cpu().numpy().flatten()
        advantage = np.zeros(self.n_envs, np.float32)
        for step in reversed(range(self.buffer_size)):
            if step == self.buffer_size - 1:
                not_done = 1.0 - dones.astype(np.float32)
                next_values = last_values
            else:
                not_done = 1.0 - self.episode_starts[step + 1]
                next_values = self.values[step + 1]
            g = self.step_gammas[step]
            delta = self.rewards[step] + g * next_values * not_done - self.values[step]
            advantage = delta + g * self.gae_lambda * not_done * advantage
            self.advantages[step] = advantage
        self.returns = self.advantages + self.values


class PerSecondDictRolloutBuffer(_PerSecond, DictRolloutBuffer):
    """SB3's ``DictRolloutBuffer`` (PPO, Dict observations) with discounting per simulated
    second."""


class PerSecondMaskableDictRolloutBuffer(_PerSecond, MaskableDictRolloutBuffer):
    """sb3-contrib's ``MaskableDictRolloutBuffer`` (MaskablePPO) with discounting per simulated
    second."""


def buffer_class(algorithm: str) -> type:
    return (
        PerSecondMaskableDictRolloutBuffer
        if algorithm == "maskable_ppo"
        else PerSecondDictRolloutBuffer
    )


def attach(model, venv: StepDurations) -> None:
    """Link ``model``'s per-second rollout buffer to the wrapper it reads ``dt_s`` from (no-op
    without one)."""
    buf = getattr(model, "rollout_buffer", None)
    if isinstance(buf, _PerSecond):
        if not isinstance(venv, StepDurations):
            raise TypeError(
                "per-second discounting needs the training VecEnv wrapped in StepDurations"
            )
        buf.durations = venv
