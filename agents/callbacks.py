"""SB3 callbacks of the training loops (:mod:`carshare_agents.training`).

Imports SB3 at once: the trainer imports this module only when it trains, so
``import carshare_agents.training`` works without SB3.

- :class:`RunLoopTick`: after each env step, the :class:`~carshare_agents.run_loop.RunLoop`'s
  periodic work (checkpoints, evaluation, progress line); ends ``learn`` once a stop was
  requested.
- :class:`StopOnRequest`: only the latter (the round-robin loop ticks between rounds).
- :class:`EpisodeStats`: per-episode env statistics and reward components -> TensorBoard
  (``carshare/*``, ``reward/*``).
- :class:`TimeShares`: wall-time shares of env steps, training and evaluation -> TensorBoard
  (``time/*``) and the progress line.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from carshare_agents.episodes import LOGGED_KEYS, PHASE_KEYS
from stable_baselines3.common.callbacks import BaseCallback


class RunLoopTick(BaseCallback):
    """Calls ``loop.tick()`` after every env step; ends ``learn`` once ``loop.stopping``."""

    def __init__(self, loop: Any) -> None:
        super().__init__()
        self.loop = loop

    def _on_step(self) -> bool:
        self.loop.tick()
        return not self.loop.stopping


class StopOnRequest(BaseCallback):
    """Ends ``learn`` at the next env step once a stop was requested (``stop.signum`` set)."""

    def __init__(self, stop: Any) -> None:
        super().__init__()
        self.stop = stop

    def _on_step(self) -> bool:
        return self.stop.signum is None


def _mean(key: str, rows: list[dict]) -> float:
    vals = [r[key] for r in rows if key in r and r[key] is not None and math.isfinite(r[key])]
    return float(np.mean(vals)) if vals else float("nan")


class EpisodeStats(BaseCallback):
    """Per-episode env statistics and reward components -> TensorBoard (``carshare/*``,
    ``reward/*``) at the end of each rollout; :attr:`last` holds the latest means."""

    def __init__(self) -> None:
        super().__init__()
        self.episodes: list[dict] = []
        self.components: dict[str, list[float]] = {}
        self.last: dict[str, float] = {}

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", ()):
            ep = info.get("episode")
            if ep:
                for k, v in ep.items():
                    if k.startswith("reward_"):
                        self.components.setdefault(k[len("reward_") :], []).append(float(v))
            st = info.get("carshare_episode")
            if st:
                self.episodes.append(st)
        return True

    def _on_rollout_end(self) -> None:
        if not self.episodes:
            return
        rec = self.logger.record
        summary = {}
        for key in LOGGED_KEYS:
            summary[key] = _mean(key, self.episodes)
            rec(f"carshare/{key}", summary[key])
        phases = sorted({p for e in self.episodes for p in e["phases"]})
        for p in phases:
            rows = [e["phases"][p] for e in self.episodes if p in e["phases"]]
            for key in PHASE_KEYS:
                rec(f"carshare/{p}/{key}", _mean(key, rows))
        for comp, vals in self.components.items():
            rec(f"reward/{comp}", float(np.mean(vals)))
        rec("carshare/episodes", len(self.episodes))
        self.last = summary
        self.episodes, self.components = [], {}


class TimeShares(BaseCallback):
    """Wall-time shares since the start of training: env steps, training (the updates between
    rollouts) and evaluation (``loop.eval_s``); ``time/*`` in TensorBoard at each rollout's
    end."""

    def __init__(self, loop: Any) -> None:
        super().__init__()
        self.loop = loop
        self.train_s = 0.0
        self._rollout_end: float | None = None

    def _on_training_start(self) -> None:
        self.t0 = time.perf_counter()
        self.n0 = self.num_timesteps
        self.env0 = self.training_env.unwrapped.env_step_time_s

    def _on_rollout_start(self) -> None:
        if self._rollout_end is not None:
            self.train_s += time.perf_counter() - self._rollout_end
            self._rollout_end = None

    def _on_rollout_end(self) -> None:
        self._rollout_end = time.perf_counter()
        for k, v in self.shares().items():
            self.logger.record(f"time/{k}", v)

    def _on_training_end(self) -> None:
        self._on_rollout_start()

    def _on_step(self) -> bool:
        return True

    def shares(self) -> dict[str, float]:
        wall = max(time.perf_counter() - self.t0, 1e-9)
        env = self.training_env.unwrapped.env_step_time_s - self.env0
        return {
            "steps_per_s": (self.num_timesteps - self.n0) / wall,
            "env_step_fraction": env / wall,
            "train_fraction": self.train_s / wall,
            "eval_fraction": self.loop.eval_s / wall,
        }
