"""An SB3 ``VecEnv`` over copies of :class:`CarShareParallelEnv` with parameter sharing.

Every (env copy, CAV) pair is one slot of the VecEnv, so ``num_envs = n_copies × n_cavs``
and one shared network acts for every CAV. Slot ``i`` is CAV ``i % n_cavs`` of copy
``i // n_cavs``. One ``step`` is one ``env.step`` per copy (event-driven: until the next
route choice of some CAV of that copy, or ``env.max_step_s``).

CAVs that do not decide in a step still occupy their slot: their mask allows only the
no-op, so MaskablePPO's log-probability of the (forced) action is 0 and they contribute
nothing to the policy gradient; they do train the value function and carry their reward
(every CAV is rewarded every step). Plain PPO may sample a masked action for them, which
the env turns into the no-op and counts in ``infos[i]["invalid_actions"]``.

Episodes end by truncation for every CAV of a copy at once; the slots then get
``dones = True``, ``infos[i]["terminal_observation"]`` (that slot's last observation),
``infos[i]["TimeLimit.truncated"] = True`` and ``infos[i]["episode"]`` (SB3 Monitor style
``r``, ``l``, ``t`` plus the slot's reward components); the first slot of the copy also
gets ``infos[i]["carshare_episode"]`` with the copy's episode statistics (delivery rate,
mean / peak spatial AoI per phase, twin error, invalid actions). The copy is then reset
with a seed drawn by ``SeedSequence([base_seed, copy_index, episode_index])``, so the stream
of episodes is a function of the base seed alone (set by ``seed()``, which SB3 calls with the
model's seed). On a benchmark task (``task:`` in the config) every seed lies in the task's
train range, at full width; elsewhere it is the 32-bit value of earlier releases (see
:mod:`carshare_agents.seeds`).

With ``role_features=True`` the observation gains a key ``role``: the one-hot of the CAV
index (an agent-conditioned shared policy, see ``carshare_agents.training``).

:class:`SingleCavVecEnv` is a view of the adapter for one CAV (independent policies: one
model per CAV, trained in round-robin rounds while the other CAVs act with their models).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from carshare_agents.episodes import episode_stats
from carshare_agents.seeds import SeedRange, legacy_seed, range_seed, train_range
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

from carshare_env.config import CarShareConfig, load_config
from carshare_env.envs.masks import with_mask
from carshare_env.envs.parallel import CarShareParallelEnv
from carshare_env.envs.rewards import COMPONENTS

ROLE_KEY = "role"


def episode_seed(
    base_seed: int, copy_index: int, episode_index: int, seed_range: SeedRange | None = None
) -> int:
    """The reset seed of episode ``episode_index`` of env copy ``copy_index``: in ``seed_range``
    (``[start, stop)``, a task's train range) if given, else the 32-bit value of earlier
    releases."""
    entropy = (base_seed, copy_index, episode_index)
    return legacy_seed(entropy) if seed_range is None else range_seed(entropy, *seed_range)


class CarShareVecEnv(VecEnv):
    """``n_envs`` copies of the parallel env, one VecEnv slot per (copy, CAV).

    ``scenario`` (shipped name or YAML path) or ``config`` (a :class:`CarShareConfig`),
    ``overrides`` (nested dict deep-merged into the scenario), ``max_cycles`` (env steps per
    episode, None = the horizon), ``seed`` (base seed of the episode seeds; ``seed()``
    replaces it), ``role_features`` (append the CAV one-hot under ``obs["role"]``),
    ``seed_range`` (``[start, stop)`` of the episode seeds; default: the config's
    ``task.seeds.train``, none without a task).
    """

    def __init__(
        self,
        scenario: str = "paper_campus",
        n_envs: int = 1,
        overrides: Mapping[str, Any] | None = None,
        max_cycles: int | None = None,
        seed: int | None = 0,
        role_features: bool = False,
        config: CarShareConfig | None = None,
        seed_range: SeedRange | None = None,
    ) -> None:
        if isinstance(n_envs, bool) or not isinstance(n_envs, (int, np.integer)) or n_envs < 1:
            raise ValueError(f"n_envs must be a positive int, got {n_envs!r}")
        self.config = load_config(config if config is not None else scenario, overrides or None)
        self.envs = [
            CarShareParallelEnv(config=self.config, max_cycles=max_cycles)
            for _ in range(int(n_envs))
        ]
        self.n_copies = len(self.envs)
        self.seed_range = (
            tuple(int(x) for x in seed_range)
            if seed_range is not None
            else train_range(self.config)
        )
        self.agents = list(self.envs[0].possible_agents)
        self.n_agents = len(self.agents)
        self.role_features = bool(role_features)
        base = self.envs[0].policy_observation_space  # with the mask, whatever env.action_mask says
        keys = dict(base.spaces)
        if self.role_features:
            keys[ROLE_KEY] = spaces.Box(0.0, 1.0, (self.n_agents,), np.float32)
        obs_space = spaces.Dict(keys)
        act_space = self.envs[0].action_space(self.agents[0])
        n = self.n_copies * self.n_agents
        self._keys = tuple(base.spaces)  # the env's own keys (vector or graph observations)
        self._buf = {
            k: np.zeros((n, *obs_space[k].shape), obs_space[k].dtype) for k in obs_space.spaces
        }
        if self.role_features:
            self._buf[ROLE_KEY][np.arange(n), np.arange(n) % self.n_agents] = 1.0
        self._actions = np.zeros(n, np.int64)
        self._base_seed = (
            int(seed) if seed is not None else int(np.random.SeedSequence().generate_state(1)[0])
        )
        self._episode_index = np.zeros(self.n_copies, np.int64)
        self._current_seed = np.zeros(self.n_copies, np.uint64)  # task seeds may reach 2**63 - 1
        self._ep_return = np.zeros(n, np.float64)
        self._ep_components = np.zeros((n, len(COMPONENTS)), np.float64)
        self._ep_len = np.zeros(self.n_copies, np.int64)
        self._ep_start = np.zeros(self.n_copies, np.float64)
        self.env_step_time_s = 0.0  # wall time spent inside env.step / env.reset (profiling)
        self.episodes_done = 0
        super().__init__(n, obs_space, act_space)

    # ------------------------------------------------------------------ helpers
    def _rows(self, c: int) -> slice:
        return slice(c * self.n_agents, (c + 1) * self.n_agents)

    def _write_obs(
        self, c: int, obs: Mapping[str, Any], infos: Mapping[str, Mapping[str, Any]]
    ) -> None:
        base = c * self.n_agents
        for k, agent in enumerate(self.agents):
            o = with_mask(obs[agent], infos[agent])
            for key in self._keys:
                self._buf[key][base + k] = o[key]

    def _reset_copy(self, c: int) -> list[dict]:
        seed = episode_seed(self._base_seed, c, self._episode_index[c], self.seed_range)
        self._episode_index[c] += 1
        self._current_seed[c] = seed
        t0 = time.perf_counter()
        obs, infos = self.envs[c].reset(seed=seed)
        self.env_step_time_s += time.perf_counter() - t0
        self._write_obs(c, obs, infos)
        rows = self._rows(c)
        self._ep_return[rows] = 0.0
        self._ep_components[rows] = 0.0
        self._ep_len[c] = 0
        self._ep_start[c] = time.time()
        return [dict(infos[a], episode_seed=seed) for a in self.agents]

    def _obs_copy(self) -> dict[str, np.ndarray]:
        return {k: v.copy() for k, v in self._buf.items()}

    # ------------------------------------------------------------------ VecEnv API
    def reset(self) -> dict[str, np.ndarray]:
        infos: list[dict] = []
        for c in range(self.n_copies):
            infos.extend(self._reset_copy(c))
        self.reset_infos = infos
        self._reset_seeds()
        self._reset_options()
        return self._obs_copy()

    def step_async(self, actions: np.ndarray) -> None:
        acts = np.asarray(actions)
        if acts.size != self.num_envs:
            raise ValueError(
                f"expected {self.num_envs} actions (copies x CAVs), got shape {acts.shape}"
            )
        self._actions = acts.reshape(self.num_envs).astype(np.int64)

    def step_wait(self):
        n = self.num_envs
        rewards = np.zeros(n, np.float32)
        dones = np.zeros(n, bool)
        infos: list[dict] = [{} for _ in range(n)]
        for c, env in enumerate(self.envs):
            base = c * self.n_agents
            action_dict = {a: int(self._actions[base + k]) for k, a in enumerate(self.agents)}
            t0 = time.perf_counter()
            obs, rew, term, trunc, inf = env.step(action_dict)
            self.env_step_time_s += time.perf_counter() - t0
            self._write_obs(c, obs, inf)
            self._ep_len[c] += 1
            comps = env.last_reward_components  # whatever env.infos says
            for k, agent in enumerate(self.agents):
                i = base + k
                r = float(rew[agent])
                rewards[i] = r
                self._ep_return[i] += r
                self._ep_components[i] += [comps[name][k] for name in COMPONENTS]
                infos[i] = inf[agent]
            done = not env.agents or any(trunc.values()) or any(term.values())
            if not done:
                continue
            truncated = not any(term.values())
            stats = episode_stats(env)
            stats["invalid_actions"] = int(env.invalid_actions.sum())
            stats["episode_seed"] = int(self._current_seed[c])
            elapsed = time.time() - self._ep_start[c]
            for k in range(self.n_agents):
                i = base + k
                infos[i]["terminal_observation"] = {
                    key: self._buf[key][i].copy() for key in self._buf
                }
                infos[i]["TimeLimit.truncated"] = truncated
                infos[i]["episode"] = {
                    "r": float(self._ep_return[i]),
                    "l": int(self._ep_len[c]),
                    "t": round(float(elapsed), 6),
                    **{
                        f"reward_{name}": float(v)
                        for name, v in zip(COMPONENTS, self._ep_components[i])
                    },
                }
            infos[base]["carshare_episode"] = stats
            dones[base : base + self.n_agents] = True
            self.episodes_done += 1
            self._reset_copy(c)
        return self._obs_copy(), rewards, dones, infos

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Set the base seed of the episode seeds; the next resets start from episode 0."""
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0])
        self._base_seed = int(seed)
        self._episode_index[:] = 0
        return [self._base_seed] * self.num_envs

    @property
    def base_seed(self) -> int:
        return self._base_seed

    def action_masks(self) -> np.ndarray:
        """(num_envs, n_actions) bool masks of the current observations."""
        return self._buf["action_mask"].astype(bool)

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def render(self, mode: str | None = None):
        return None

    def get_images(self):
        return [None] * self.num_envs

    def _copies(self, indices) -> list[int]:
        return [int(i) // self.n_agents for i in self._get_indices(indices)]

    def has_attr(self, attr_name: str) -> bool:
        return attr_name == "action_masks" or hasattr(self.envs[0], attr_name)

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self.envs[c], attr_name) for c in self._copies(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        for c in sorted(set(self._copies(indices))):
            setattr(self.envs[c], attr_name, value)

    def env_method(
        self, method_name: str, *method_args, indices=None, **method_kwargs
    ) -> list[Any]:
        """``action_masks`` gives each slot's mask; any other method is called on each slot's env
        copy."""
        idx = list(self._get_indices(indices))
        if method_name == "action_masks":
            masks = self.action_masks()
            return [masks[i] for i in idx]
        return [
            getattr(self.envs[int(i) // self.n_agents], method_name)(*method_args, **method_kwargs)
            for i in idx
        ]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]


class SingleCavVecEnv(VecEnv):
    """A view of a :class:`CarShareVecEnv` for one CAV (independent, non-shared policies).

    Slot ``c`` is CAV ``focus`` of env copy ``c`` (``num_envs = n_copies``). ``step`` builds
    the full action vector from the given actions (the focus CAV's slots) and the other
    CAVs' actions (``others[j](obs, masks) -> actions``: their current models' stochastic
    ``predict`` with their action masks; their weights are not touched here), steps the
    shared adapter, and returns only the focus CAV's observations, rewards, dones and infos
    (``carshare_episode`` is copied onto the focus slot). ``reset`` resets the adapter only
    the first time: later views (the next round of another CAV) continue its running
    episodes. ``seed`` is a no-op (the adapter's episode seeds are set by the trainer).
    """

    def __init__(self, base: CarShareVecEnv, focus: int, others: Mapping[int, Any]) -> None:
        if base.role_features:
            raise ValueError("independent policies take no role features")
        self.base, self.focus, self.others = base, int(focus), dict(others)
        self._rows = np.arange(base.n_copies) * base.n_agents + self.focus
        super().__init__(base.n_copies, base.observation_space, base.action_space)

    @property
    def env_step_time_s(self) -> float:
        return self.base.env_step_time_s

    def _view(self, obs: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {k: v[self._rows].copy() for k, v in obs.items()}

    def reset(self) -> dict[str, np.ndarray]:
        if not getattr(self.base, "_started", False):
            self.base.reset()
            self.base._started = True
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self._view(self.base._buf)

    def step_async(self, actions: np.ndarray) -> None:
        acts = np.asarray(actions).reshape(self.num_envs).astype(np.int64)
        full = np.zeros(self.base.num_envs, np.int64)
        full[self._rows] = acts
        n = self.base.n_agents
        masks = self.base.action_masks()
        for j, act in self.others.items():
            rows = np.arange(self.base.n_copies) * n + j
            obs = {k: v[rows] for k, v in self.base._buf.items()}
            full[rows] = np.asarray(act(obs, masks[rows])).reshape(-1)
        self.base.step_async(full)

    def step_wait(self):
        obs, rewards, dones, infos = self.base.step_wait()
        out = []
        for c, i in enumerate(self._rows):
            info = infos[i]
            first = infos[c * self.base.n_agents]
            if "carshare_episode" in first and "carshare_episode" not in info:
                info = {**info, "carshare_episode": first["carshare_episode"]}
            out.append(info)
        return self._view(obs), rewards[self._rows].copy(), dones[self._rows].copy(), out

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        return [self.base.base_seed] * self.num_envs

    def action_masks(self) -> np.ndarray:
        return self.base.action_masks()[self._rows]

    def close(self) -> None:
        pass  # the trainer closes the shared adapter

    def render(self, mode: str | None = None):
        return None

    def get_images(self):
        return [None] * self.num_envs

    def has_attr(self, attr_name: str) -> bool:
        return attr_name == "action_masks" or self.base.has_attr(attr_name)

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self.base.envs[int(c)], attr_name) for c in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        for c in self._get_indices(indices):
            setattr(self.base.envs[int(c)], attr_name, value)

    def env_method(
        self, method_name: str, *method_args, indices=None, **method_kwargs
    ) -> list[Any]:
        idx = list(self._get_indices(indices))
        if method_name == "action_masks":
            masks = self.action_masks()
            return [masks[i] for i in idx]
        return [
            getattr(self.base.envs[int(c)], method_name)(*method_args, **method_kwargs) for c in idx
        ]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]
