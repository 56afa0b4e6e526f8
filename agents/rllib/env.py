"""carshare-env for RLlib: the observation-key wrapper and the registered env creator.

RLlib's action-masking modules read a Dict observation with the keys ``observations`` and
``action_mask``; the env's own keys are ``observation`` and ``action_mask`` (and stay so).
:class:`RLlibObservationKeys` is a PettingZoo parallel wrapper that renames the key on the
way out and casts the ``np.int8`` mask to ``float32`` (the masking module compares it with
0 on the logits' device), nothing else: rewards, infos, truncation, ``render``, ``state``
and the simulator pass through. At the end of an episode it adds the episode statistics of
the SB3 adapter (:func:`carshare_agents.episodes.episode_stats`) plus the fleet's invalid
actions and the per-CAV episode sums of the reward components (averaged over the CAVs) to
the first agent's info under ``carshare_episode``, which the training callback logs.
On a benchmark task (``task:`` in the config) it keeps training in the train range: RLlib
seeds an env once and resets it without a seed afterwards, so reset ``k`` after a seed
``s`` resets the env with :func:`carshare_agents.seeds.range_seed` ``([s, k], *task.seeds.train)``.

:func:`make_env` is the env creator registered with ``ray.tune.registry.register_env``
under :data:`ENV_NAME`: it builds ``ParallelPettingZooEnv(RLlibObservationKeys(env))`` from
an ``env_config`` mapping with ``config`` (a resolved env config as a plain mapping) and
``max_cycles``. Only this function imports ray.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from carshare_agents.episodes import episode_stats
from carshare_agents.seeds import range_seed, train_range
from gymnasium import spaces

from carshare_env.config import CarShareConfig
from carshare_env.envs.masks import with_mask
from carshare_env.envs.parallel import CarShareParallelEnv

ENV_NAME = "carshare_env_rllib"
OBS_KEY = "observations"
MASK_KEY = "action_mask"


def rllib_observation_space(space: spaces.Dict) -> spaces.Dict:
    """The env's ``Dict(observation, action_mask)`` as RLlib's masking module reads it."""
    mask = space["action_mask"]
    return spaces.Dict(
        {
            OBS_KEY: space["observation"],
            MASK_KEY: spaces.Box(0.0, 1.0, mask.shape, np.float32),
        }
    )


def to_rllib_obs(obs: Any, info: Mapping[str, Any] | None = None) -> dict[str, np.ndarray]:
    """One agent's observation with RLlib's keys (the mask as float32 0/1), wherever
    ``env.action_mask`` puts the mask (the info is needed under ``info``)."""
    o = with_mask(obs, info)
    return {OBS_KEY: o["observation"], MASK_KEY: np.asarray(o["action_mask"], np.float32)}


class RLlibObservationKeys:
    """A PettingZoo parallel wrapper that gives RLlib ``{"observations", "action_mask"}``
    observations."""

    def __init__(self, env: CarShareParallelEnv) -> None:
        self.env = env
        self.metadata = env.metadata
        self.possible_agents = list(env.possible_agents)
        self.render_mode = env.render_mode
        space = rllib_observation_space(
            env.policy_observation_space
        )  # the same object on every call
        self._spaces = {a: space for a in self.possible_agents}
        self._components: dict[str, float] = {}
        self._train_range = train_range(env.config)  # a task's train seeds, or None
        self._seed_base, self._resets = None, 0

    def _episode_seed(self, seed: int | None) -> int | None:
        """The env's reset seed: on a task, reset ``k`` after the last given seed, inside the train
        range."""
        if self._train_range is None:
            return seed
        if seed is not None or self._seed_base is None:
            self._seed_base = (
                int(seed)
                if seed is not None
                else int(np.random.SeedSequence().generate_state(1)[0])
            )
            self._resets = 0
        self._resets += 1
        return range_seed([self._seed_base, self._resets - 1], *self._train_range)

    # the attributes RLlib and PettingZoo read
    @property
    def agents(self) -> list[str]:
        return self.env.agents

    @property
    def unwrapped(self) -> CarShareParallelEnv:
        return self.env

    @property
    def state_space(self) -> spaces.Space:
        return self.env.state_space

    def observation_space(self, agent: str) -> spaces.Space:
        return self._spaces[self.env._check_agent(agent)]  # the same object on every call

    def action_space(self, agent: str) -> spaces.Space:
        return self.env.action_space(agent)

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, infos = self.env.reset(seed=self._episode_seed(seed), options=options)
        self._components: dict[str, float] = {}
        return {a: to_rllib_obs(o, infos.get(a)) for a, o in obs.items()}, infos

    def step(self, actions: Mapping[str, Any]):
        obs, rewards, terms, truncs, infos = self.env.step(
            {a: _plain_action(x) for a, x in actions.items()}
        )
        for comp, values in self.env.last_reward_components.items():  # whatever env.infos says
            self._components[comp] = self._components.get(comp, 0.0) + float(np.sum(values))
        if not self.env.agents and infos:  # the episode ended: statistics for the training logs
            stats = episode_stats(self.env)
            stats["invalid_actions"] = int(self.env.invalid_actions.sum())
            n = max(
                len(self.env.possible_agents), 1
            )  # per-CAV episode sums of the reward components, averaged over the CAVs
            stats["reward_components"] = {
                comp: total / n for comp, total in self._components.items()
            }
            first = next(iter(infos))
            infos[first] = dict(infos[first], carshare_episode=stats)
        return (
            {a: to_rllib_obs(o, infos.get(a)) for a, o in obs.items()},
            rewards,
            terms,
            truncs,
            infos,
        )

    def render(self, *args, **kwargs):
        return self.env.render(*args, **kwargs)

    def state(self) -> np.ndarray:
        return self.env.state()

    def close(self) -> None:
        self.env.close()

    def __getattr__(self, name: str) -> Any:  # sim, config, book, ... of the env
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self.env, name)


def _plain_action(x: Any) -> Any:
    arr = np.asarray(x)
    return int(arr.reshape(())) if arr.size == 1 and np.issubdtype(arr.dtype, np.integer) else x


def env_config_mapping(config: CarShareConfig, max_cycles: int | None) -> dict[str, Any]:
    """The ``env_config`` of the RLlib env: plain data, so Ray can ship it to remote env runners."""
    return {"config": config.model_dump(mode="json"), "max_cycles": max_cycles}


def make_env(env_config: Mapping[str, Any]):
    """RLlib's env creator:
    ``ParallelPettingZooEnv(RLlibObservationKeys(CarShareParallelEnv(...)))``."""
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    cfg = env_config.get("config")
    if cfg is None:
        raise ValueError(
            "the RLlib env_config needs 'config' (the resolved env config as a mapping)"
        )
    env = CarShareParallelEnv(
        config=dict(cfg),
        max_cycles=env_config.get("max_cycles"),
        render_mode=env_config.get("render_mode"),
    )
    wrapped = ParallelPettingZooEnv(RLlibObservationKeys(env))
    wrapped.render_mode = env.render_mode  # its render() passes this on to ours
    return wrapped


def register() -> str:
    """Register :func:`make_env` with Ray Tune's registry under :data:`ENV_NAME` (idempotent)."""
    from ray.tune.registry import register_env

    register_env(ENV_NAME, make_env)
    return ENV_NAME
