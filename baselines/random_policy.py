"""``random``: a uniformly random legal next hop at every decision (seeded per episode)."""

from __future__ import annotations

import numpy as np

from carshare_env.envs.masks import action_mask


class RandomPolicy:
    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)

    def predict(self, observation, state=None, episode_start=None, deterministic=True, **kwargs):
        masks = action_mask(observation)
        actions = np.zeros(len(masks), dtype=np.int64)
        for i, mask in enumerate(masks):
            exits = np.flatnonzero(mask[1:]) + 1
            if len(exits):
                actions[i] = int(self.rng.choice(exits))
        return actions, state
