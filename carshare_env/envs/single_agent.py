"""The Gymnasium single-agent view: ``cav_0`` learns, the other CAVs follow the autopilot."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from carshare_env.config import CarShareConfig, check_seed
from carshare_env.core import snapshot
from carshare_env.envs.parallel import CarShareParallelEnv

SINGLE_SNAPSHOT_FORMAT = snapshot.SINGLE_FORMAT
# the keys of a single-agent view snapshot after its format and version
SINGLE_SNAPSHOT_KEYS = ("par", "np_random", "np_random_seed")


class CarShareSingleAgentEnv(gym.Env):
    """``cav_0`` of :class:`CarShareParallelEnv` as a ``gymnasium.Env``.

    Spaces, reward and infos are those of ``cav_0`` in the parallel env (see its docstring);
    the other CAVs follow the core's autopilot (the paper's analytic routing). A step lasts
    until ``cav_0`` faces its next route choice (or ``env.max_step_s``). The episode is
    truncated at the horizon (or ``max_cycles`` steps), never terminated. The action mask is
    where ``env.action_mask`` puts it (``obs["action_mask"]`` by default, ``info["action_mask"]``
    under ``info``); :meth:`action_masks` returns it for sb3-contrib's MaskablePPO either way.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 10, "name": "CarShare-v1"}

    def __init__(
        self,
        scenario: str = "paper_campus",
        config: CarShareConfig | dict | None = None,
        render_mode: str | None = None,
        max_cycles: int | None = None,
        **overrides: Any,
    ) -> None:
        super().__init__()
        probe = CarShareParallelEnv(scenario, config, render_mode, max_cycles, **overrides)
        mask = np.zeros(probe.config.fleet.n_cavs, bool)
        mask[0] = True
        self.par = CarShareParallelEnv(
            scenario, probe.config, render_mode, max_cycles, _controlled_cavs=mask
        )
        self.agent = self.par.possible_agents[0]
        self.observation_space = self.par.observation_space(self.agent)
        self.action_space = self.par.action_space(self.agent)
        self.render_mode = render_mode

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        seed = check_seed(seed)
        super().reset(seed=seed)
        episode_seed = seed if seed is not None else int(self.np_random.integers(0, 2**63 - 1))
        obs, infos = self.par.reset(seed=episode_seed, options=options)
        return obs[self.agent], infos[self.agent]

    def step(self, action):
        obs, rew, term, trunc, infos = self.par.step({self.agent: action})
        return (
            obs[self.agent],
            rew[self.agent],
            term[self.agent],
            trunc[self.agent],
            infos[self.agent],
        )

    def state_dict(self) -> dict[str, Any]:
        """A snapshot of the episode (the parallel env's, plus this view's generator of unseeded
        resets); see :meth:`CarShareParallelEnv.state_dict`."""
        rng = self._np_random
        return {
            "format": SINGLE_SNAPSHOT_FORMAT,
            "version": snapshot.VERSION,
            "par": self.par.state_dict(),
            "np_random": None if rng is None else snapshot.rng_state(rng),
            "np_random_seed": self._np_random_seed,
        }

    def load_state_dict(self, state: dict[str, Any]):
        """Restore a :meth:`state_dict`; returns ``cav_0``'s observation and info (None, {} after
        the episode's end). ``ValueError`` if the snapshot does not fit."""
        snapshot.check_kind(SINGLE_SNAPSHOT_FORMAT, state)
        snapshot.check_version("single-agent", state.get("version"))
        snapshot.check_keys("single-agent", state, SINGLE_SNAPSHOT_KEYS)
        seed = state["np_random_seed"]
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))):
            raise ValueError(
                f"snapshot: single-agent np_random_seed must be an int or None, got {seed!r}"[:200]
            )
        rng = (
            None
            if state["np_random"] is None
            else snapshot.rng_from_state(state["np_random"], "the single-agent view's np_random")
        )  # before any write
        obs, infos = self.par.load_state_dict(state["par"])
        self._np_random = rng
        self._np_random_seed = state["np_random_seed"]
        return obs.get(self.agent), infos.get(self.agent, {})

    def disruptions(self) -> list[dict]:
        """The disruptions drawn for this episode (see :meth:`CarShareParallelEnv.disruptions`)."""
        return self.par.disruptions()

    def action_masks(self) -> np.ndarray:
        return self.par.cav_mask(0).astype(bool)

    def render(self, *args, **kwargs):
        """The parallel env's frame (``rgb_array``), a window (``human``) or None; see
        :meth:`CarShareParallelEnv.render`."""
        return self.par.render()

    def close(self) -> None:
        self.par.close()
        super().close()
