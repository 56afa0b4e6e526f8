"""The PettingZoo parallel env: a thin adapter over the
:class:`~carshare_env.core.simulator.Simulator`."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from carshare_env.config import CarShareConfig, check_seed, load_config
from carshare_env.core import snapshot
from carshare_env.core.fleet import IDLE, PHASE_NAMES, TO_DROPOFF, TO_PICKUP
from carshare_env.core.simulator import Simulator
from carshare_env.core.snapshot_schema import ArraySpec, check_value
from carshare_env.envs.diagnostic_truth import DiagnosticTruth, WithDiagnosticTruth
from carshare_env.envs.masks import MASK_KEY, without_mask
from carshare_env.envs.observations import (
    GraphObservation,
    SlotObservation,
)
from carshare_env.envs.rewards import COMPONENTS, reward_components
from carshare_env.envs.route_risk import check_memory_state
from carshare_env.envs.twin_view import MapView, TwinView

ENV_SNAPSHOT_FORMAT = snapshot.ENV_FORMAT
# the keys of an env snapshot after its format and version
ENV_SNAPSHOT_KEYS = (
    "sim",
    "agents",
    "steps",
    "invalid_actions",
    "np_random",
    "np_random_seed",
    "deciding",
    "masks",
    "exits",
    "obs_matrix",
    "observation_memory",
    "max_cycles",
)
# the info keys of each env.infos mode (action_mask only where env.action_mask puts it in infos)
INFO_KEYS = (  # full (v0): nested reward components, phase names
    "action_mask",
    "reward_components",
    "dt_s",
    "sim_time_s",
    "phase",
    "tasks_completed",
    "mean_aoi_s",
    "twin_error",
    "invalid_actions",
    "cav_phase",
    "cav_tasks_completed",
    "requests_served",
    "requests_dropped",
    "requests_waiting",
)
# flat: numbers only; phases as indices into traffic_phase_names / cav_phase_names
FLAT_INFO_KEYS = (
    "action_mask",
    *(f"reward_{c}" for c in COMPONENTS),
    "dt_s",
    "sim_time_s",
    "traffic_phase",
    "tasks_completed",
    "mean_aoi_s",
    "twin_error",
    "invalid_actions",
    "cav_phase",
    "cav_tasks_completed",
    "requests_served",
    "requests_dropped",
    "requests_waiting",
)
LEAN_INFO_KEYS = ("action_mask", "dt_s", "invalid_actions")  # lean: what a trainer needs


class CarShareParallelEnv(ParallelEnv):
    """Cooperative autonomous car-sharing with a digital twin (PettingZoo parallel API).

    **Agents.** ``cav_0 … cav_{n-1}``, one per connected autonomous vehicle
    (``fleet.n_cavs``). The set is fixed for the episode; nobody terminates early.

    **Decisions (event-driven).** ``step`` advances the simulator tick by tick (``dt_s``)
    until some controlled CAV stands at an intersection with a route choice (two or more
    legal exits), or for at most ``env.max_step_s``. Every CAV that reaches a decision in
    that tick decides in the same step. By default the policy controls the empty phase
    (to the pickup, where the paper explores); ``env.transport_control: policy`` hands it
    the loaded phase too, otherwise loaded CAVs take the fastest route (β = 0).

    **Action.** ``Discrete(1 + max_slots)``. ``0`` is the no-op: at a decision it means "the
    autopilot's next hop" (the paper's AoI-weighted shortest path); elsewhere it does
    nothing. ``1 + j`` takes exit slot ``j`` of the current intersection; slots are the
    node's exits ordered by compass bearing (0° = north, clockwise). The mask (``np.int8``)
    allows the no-op always, and the legal exits at a decision: no U-turn, except at a dead
    end. A CAV without a decision gets the no-op-only mask. ``env.action_mask`` says where it
    goes: ``obs`` (default) in ``obs[agent]["action_mask"]``; ``info`` in
    ``infos[agent]["action_mask"]`` with a bare observation (the ``Box`` below, or in graph
    mode the ``Dict`` without ``action_mask``); ``both`` (v0) in both. :meth:`action_masks`
    returns it whatever the placement, and :func:`carshare_env.envs.masks.action_mask` reads
    it from an observation and info. A masked or out-of-range action is a no-op,
    counted in ``infos[agent]["invalid_actions"]`` (``env.invalid_action: raise`` raises
    ``ValueError`` instead).

    **Observation.** ``Dict(observation=Box(0, 1, (D,), float32), action_mask=Box(0, 1,
    (1 + max_slots,), int8))`` with ``D = 6 + 8·max_slots + 4`` (58 for 6 slots), or the bare
    ``Box`` under ``env.action_mask: info``; no shape depends on the map.
    ``observation_spaces`` / ``action_spaces`` map every agent to the cached space objects
    that :meth:`observation_space` / :meth:`action_space` return; ``policy_observation_space``
    is the Dict with the mask whatever the placement (what the policies' ``predict`` reads).
    Times, AoIs and costs are squashed ``x / (x + s)``, ``s = env.time_scale_s`` (inf → 1).

    ============================  =======  ==================================================
    feature                       size     meaning
    ============================  =======  ==================================================
    phase one-hot                 4        idle, to_pickup, dwell, to_dropoff
    time_in_phase                 1        squashed seconds since the phase began
    at_decision                   1        1 if this CAV decides now
    per slot ``j`` (× max_slots)  8        valid exit; T_free; twin T_dynamic; AoI; RSU flag;
                                           other CAVs on/heading to it n/(n+1); cost to the
                                           target via it under β = 0 and under routing.beta
    mean_aoi                      1        squashed spatial mean AoI
    stale_fraction                1        share of edges with AoI > env.stale_threshold_s
    traffic_phase                 1        phase index / (number of phases − 1)
    episode_progress              1        sim time / horizon
    ============================  =======  ==================================================

    Slot features are filled only for CAVs at a decision (zeros otherwise).

    **Route risk** (``observation.features: route_risk``, the ``carshare-v1`` tasks): 8 more
    features per slot and 2 global after these (``D = 58 + 8·max_slots + 2``, 108 for 6
    slots; :mod:`carshare_env.envs.route_risk`), all in [0, 1], from the twin, the map, the
    fleet's targets, the clock and the config only. A slot's route leaves by its exit and
    follows the twin's fastest path (β = 0) to the target; its neighbours are the edges
    leaving each route edge's head and entering its tail (its reverse among them).

    ============================  =======  ==================================================
    feature                       size     meaning (range, unit)
    ============================  =======  ==================================================
    per slot ``j`` (× max_slots)  8        on the route: prior risk ``1 - Π(1 - p[e])`` that
                                           an unseen queue stands on it (probability; ``p``
                                           from the incident generator's config given the
                                           time since ``e`` was last seen, 0 under RSUs);
                                           mean AoI (squashed s); max ``k_hat / k_max``; time
                                           since its youngest open jam was first seen
                                           (squashed s, 1: none); then on the neighbours:
                                           max ``p``, mean AoI, max density, youngest jam
    open_jam_fraction             1        share of edges whose newest estimate is a jam
                                           (``k_hat >= 0.5 k_max``)
    mean_prior_risk               1        mean ``p`` over the edges
    ============================  =======  ==================================================

    The jam memory behind the jam ages is in :meth:`state_dict` (``observation_memory``).

    **Graph observation** (``observation.mode: graph``). The whole road graph per CAV, as a
    ``Dict`` of ``Box`` es (SB3's ``MultiInputPolicy`` / MaskablePPO and RLlib take it), with
    ``N`` nodes, ``E`` edges and ``S = max_slots``; the shapes follow the map:

    ==================  ==========  =======  ==============================================
    key                 shape       dtype    meaning
    ==================  ==========  =======  ==============================================
    ``node_features``   (N, 3)      float32  current node (the head of the CAV's edge, 1);
                                             target node (pickup when empty, drop-off when
                                             loaded, 1; none when idle or dwelling); share
                                             of the node's in- and out-edges under an RSU
    ``edge_features``   (E, 6)      float32  squashed T_free, twin T_dynamic and AoI;
                                             k_hat / k_max (clipped to 1); CAVs on the
                                             edge n/(n+1); RSU-covered
    ``edge_index``      (2, E)      int64    source and destination node of each edge (fixed)
    ``slot_edges``      (S,)        int64    edge behind exit slot j at a decision, -1 where
                                             the slot is not legal (-1 everywhere without a
                                             decision): ``slot_edges[j] >= 0`` iff
                                             ``action_mask[1 + j] == 1``
    ``context``         (10,)       float32  the vector's own and global features (phase
                                             one-hot, time in phase, at decision, mean AoI,
                                             stale fraction, traffic phase, progress)
    ``action_mask``     (1 + S,)    int8     as in vector mode
    ==================  ==========  =======  ==============================================

    All features lie in [0, 1]. ``edge_features`` and ``edge_index`` are identical for every
    CAV: one read-only array each, shared by all agents' observations of a step (copy
    before writing). ``state()`` is then a ``Dict`` too: ``node_features`` (N, 3) with the CAVs
    at / driving to each node and the targets there as n/(n+1) and the RSU share,
    ``edge_features``, ``edge_index`` and every CAV's ``context`` (C, 10).

    **Reward.** The sum of weighted components (``env.rewards``), each in
    ``infos[agent]["reward_components"]``: delivery (per drop-off), pickup, time cost
    (per simulated second), information gain (AoI this CAV's sensing reset, split equally
    between sensors that refreshed the same edge), a team AoI penalty (spatial mean AoI
    integrated over the step) and a team delivery reward (per drop-off of any CAV).

    **Episode end.** Truncation for every agent at ``horizon_s`` of simulated time, or after
    ``max_cycles`` steps, whichever is first; ``agents`` is then empty.

    **Infos.** ``action_mask, reward_components, dt_s, sim_time_s, phase (traffic phase
    name), tasks_completed (fleet total), mean_aoi_s, twin_error, invalid_actions`` (this
    agent's count), plus ``cav_phase``, ``cav_tasks_completed`` and the on-demand service's
    ``requests_served``, ``requests_dropped``, ``requests_waiting`` (0 in other demand modes).

    These are the ``env.infos: full`` infos (v0); ``action_mask`` is there only where
    ``env.action_mask`` puts it. ``flat`` (default) keeps only numbers, so tensor libraries
    stack them: ``reward_components`` becomes ``reward_<name>`` per component, ``phase``
    becomes ``traffic_phase`` (an index into ``traffic_phase_names``) and ``cav_phase`` an
    index into ``cav_phase_names``. ``lean`` keeps ``dt_s``, ``invalid_actions`` (and the mask
    if placed there). Whatever the mode, ``last_reward_components`` (component -> (n_cavs,))
    and ``invalid_actions`` are on the env.

    **On demand** (``demand.mode: on_demand``): idle CAVs are agents too. An idle CAV
    decides at every node it drives through, and while it waits, every
    ``demand.idle_decision_interval_s`` or when it is dispatched; its no-op follows
    ``demand.idle_policy`` (``stay`` or ``aoi_patrol``). :meth:`book` books a ride into the
    running episode; :meth:`requests_table` reads every request's fate.

    **Disruptions** (config ``disruptions``): incidents, volume surges and RSU outages drawn
    afresh at every reset from the seed alone, so every policy meets the same ones on a
    seed; :meth:`disruptions` lists them, the rendered frame marks the active ones, and
    snapshots carry them. Infos stay as they are.

    **State.** ``state()`` is every agent's observation concatenated (for centralised critics;
    in graph mode the fleet-wide graph, see above).

    **Snapshots.** :meth:`state_dict` returns a plain dict of copies (it pickles) of the whole
    episode: the simulator (traffic and its vehicles, the twin with delayed data in flight,
    the fleet, the task source, the on-demand service with its request book, every RNG
    state, the clock, metrics and task log; see :mod:`carshare_env.core.snapshot` for what
    is static and left out) and the env's own counters, masks and current observation.
    :meth:`load_state_dict` writes it into this env or any env built from the same config
    (``ValueError`` otherwise, naming the differing fields) and returns the observations and
    infos of the restored state; the same actions then give bit-identical observations,
    rewards and infos. Use it to branch rollouts (planning, MCTS) or to save a warm-up.

    **Arguments.** ``scenario`` (shipped name or YAML path), ``config`` (a
    :class:`CarShareConfig` or mapping; replaces the scenario), ``render_mode`` (None,
    ``"rgb_array"`` or ``"human"``), ``max_cycles`` (steps per episode, None = horizon only),
    ``**overrides`` (nested dicts deep-merged into the config, e.g. ``routing={"beta": 0.05}``).

    **Rendering.** ``render_mode="rgb_array"``: :meth:`render` returns an (H, W, 3) uint8
    frame (the network coloured by the twin's AoI, or ``env.render_color``: density / speed;
    RSUs; CAVs by phase with their planned routes; pickups, drop-offs, background vehicles;
    clock, traffic phase, mean AoI, tasks done). ``"human"``: a window where a display
    exists; without one it warns once and draws nothing. Needs matplotlib
    (``pip install carshare-env[render]``); see :mod:`carshare_env.envs.render`.

    **Version history.** v1 (``carshare_env/CarShare-v1``): the defaults work in TorchRL,
    BenchMARL, skrl and Tianshou as shipped: ``env.infos: flat`` and ``env.action_mask: obs``
    (the mask no longer in infos); ``observation_spaces`` / ``action_spaces``. v0
    (``carshare_env/CarShare-v0``, or ``env: {infos: full, action_mask: both}``): initial
    release; graph observations (``observation.mode``); state snapshots.
    """

    metadata = {
        "name": "carshare_env_v1",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: str = "paper_campus",
        config: CarShareConfig | dict | None = None,
        render_mode: str | None = None,
        max_cycles: int | None = None,
        _controlled_cavs=None,
        **overrides: Any,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode {render_mode!r} is not supported (supported: None, "
                + ", ".join(repr(m) for m in self.metadata["render_modes"])
                + ")"
            )
        if max_cycles is not None and (
            isinstance(max_cycles, bool)
            or not isinstance(max_cycles, (int, np.integer))
            or max_cycles < 1
        ):
            raise ValueError(f"max_cycles must be a positive int or None, got {max_cycles!r}")
        self.config = load_config(config if config is not None else scenario, overrides or None)
        self.render_mode = render_mode
        self.max_cycles = max_cycles
        cfg = self.config
        phases = (
            (TO_PICKUP,) if cfg.env.transport_control == "autopilot" else (TO_PICKUP, TO_DROPOFF)
        )
        if cfg.demand.mode == "on_demand":
            phases += (
                IDLE,
            )  # idle CAVs reposition: at every node, or every idle_decision_interval_s
        self.sim = Simulator(cfg, controlled_phases=phases, controlled_cavs=_controlled_cavs)
        n = cfg.fleet.n_cavs
        self.possible_agents = [f"cav_{i}" for i in range(n)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self.max_slots = cfg.env.max_slots
        self.observation_mode = cfg.observation.mode
        if self.observation_mode == "graph":
            self.obs_builder = GraphObservation(
                self.sim, self.max_slots, cfg.env.time_scale_s, cfg.env.stale_threshold_s
            )
            obs_space = self.obs_builder.space()
            self.state_space = self.obs_builder.state_space(n)
        else:
            self.obs_builder = SlotObservation(
                self.sim, self.max_slots, cfg.env.time_scale_s, cfg.env.stale_threshold_s
            )
            if cfg.observation.diagnostic_truth:  # DIAGNOSTIC ONLY: the true traffic
                self.obs_builder = WithDiagnosticTruth(
                    self.obs_builder, DiagnosticTruth(self.sim, self.max_slots)
                )
            obs_space = spaces.Dict(
                {
                    "observation": spaces.Box(0.0, 1.0, (self.obs_builder.size,), np.float32),
                    "action_mask": spaces.Box(0, 1, (1 + self.max_slots,), np.int8),
                }
            )
            self.state_space = spaces.Box(0.0, 1.0, (n * self.obs_builder.size,), np.float32)
        self.infos_mode = cfg.env.infos
        self.mask_placement = cfg.env.action_mask
        self._mask_in_obs = self.mask_placement in ("both", "obs")
        self._mask_in_info = self.mask_placement in ("both", "info")
        # the Dict form with the mask, whatever the placement: what the policies' predict() reads
        self.policy_observation_space = obs_space
        if not self._mask_in_obs:
            obs_space = without_mask(obs_space)
        # PettingZoo's space dicts: the same cached objects as observation_space(a) /
        # action_space(a)
        self.observation_spaces = {a: obs_space for a in self.possible_agents}
        self.action_spaces = {a: spaces.Discrete(1 + self.max_slots) for a in self.possible_agents}
        self.traffic_phase_names = tuple(
            self.sim.phase_names
        )  # infos' traffic_phase indexes these (flat)
        self.cav_phase_names = tuple(PHASE_NAMES)  # infos' cav_phase indexes these (flat)
        self.last_reward_components = {
            c: np.zeros(n) for c in COMPONENTS
        }  # per CAV, of the last step
        self._np_random: np.random.Generator | None = None
        self._np_random_seed: int | None = None
        self._obs_matrix = np.zeros(
            (n, 0 if self.observation_mode == "graph" else self.obs_builder.size), np.float32
        )
        self._graph: dict[str, np.ndarray] = {}
        self._masks = np.zeros((n, 1 + self.max_slots), np.int8)
        self._exits = np.full((n, self.max_slots), -1, np.int64)
        self._deciding = np.zeros(0, np.int64)
        self._cav_edge = np.zeros(n, np.int64)  # the CAVs' edges at the last observation
        self._map_view: MapView | None = None  # twin_view()'s static part, built on first use
        self._invalid = np.zeros(n, np.int64)
        self._steps = 0
        # rendering (built on the first render() call): a title for frames, and the β [1/s] of
        # the empty CAVs' drawn routes (None: routing.beta; a number or one per CAV)
        self.render_title: str | None = None
        self.render_route_beta: float | np.ndarray | None = None
        self._renderer = None
        self._window = None
        self._window_tried = False
        self._render_warned = False

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> spaces.Space:
        return self.observation_spaces[self._check_agent(agent)]

    def action_space(self, agent: str) -> spaces.Space:
        return self.action_spaces[self._check_agent(agent)]

    def _check_agent(self, agent: str) -> str:
        if agent not in self._index:
            raise KeyError(
                f"unknown agent {agent!r}; agents are {self.possible_agents[0]} …"
                f" {self.possible_agents[-1]}"
            )
        return agent

    @property
    def np_random(self) -> np.random.Generator:
        if self._np_random is None:
            self._np_random, self._np_random_seed = seeding.np_random()
        return self._np_random

    # ------------------------------------------------------------------ reset / step
    def reset(self, seed: int | None = None, options: dict | None = None):
        if options is not None:
            if not isinstance(options, dict):
                warnings.warn(
                    f"reset(options=...) expects a dict, got {type(options).__name__}; ignored",
                    stacklevel=2,
                )
            elif options:
                warnings.warn(
                    f"reset(options=...) has no options; ignoring {sorted(map(str, options))}",
                    stacklevel=2,
                )
        seed = check_seed(seed)  # ints and numpy integers >= 0; never a bool (True is not seed 1)
        if seed is not None:
            self._np_random, self._np_random_seed = seeding.np_random(seed)
            episode_seed = int(seed)
        else:
            episode_seed = int(self.np_random.integers(0, 2**63 - 1))
        self.sim.reset(episode_seed)
        if self.observation_mode == "vector":
            self.obs_builder.reset()
        self.agents = list(self.possible_agents)
        self._invalid[:] = 0
        self._steps = 0
        self._observe()
        self.last_reward_components = {c: np.zeros(len(self.possible_agents)) for c in COMPONENTS}
        return self._obs_dict(), self._infos(None, 0.0)

    @property
    def invalid_actions(self) -> np.ndarray:
        """(n_cavs,) masked or out-of-range actions of each CAV this episode (the infos' counts)."""
        return self._invalid.copy()

    def cav_mask(self, i: int) -> np.ndarray:
        """The current ``np.int8`` mask of CAV ``i`` (a copy), whether its agent is live or not."""
        return self._masks[i].copy()

    def action_masks(self) -> dict[str, np.ndarray]:
        """The current ``np.int8`` mask of every live agent, whatever ``env.action_mask`` says."""
        return {a: self._masks[self._index[a]].copy() for a in self.agents}

    def step(self, actions: dict):
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        if not isinstance(actions, dict):
            raise TypeError(f"actions must be a dict agent -> int, got {type(actions).__name__}")
        sim, cfg = self.sim, self.config
        for agent in actions:
            if agent not in self._index:
                raise ValueError(
                    f"unknown agent {agent!r} in actions; agents are {', '.join(self.agents)}"
                )
        self._apply_actions(actions)
        n0 = sim.metrics.n
        dt = sim.run_until_decision(cfg.env.max_step_s)
        self._steps += 1
        # the events since the last step (those of reset() are rewarded in the first step)
        ev = sim.take_step_events(first_record=n0)
        comps = reward_components(
            cfg.env.rewards, ev.dropoffs, ev.pickups, dt, ev.info_gain_s, ev.aoi_integral_s2
        )
        reward = sum(comps.values())
        self.last_reward_components = comps
        truncated = sim.done or (self.max_cycles is not None and self._steps >= self.max_cycles)
        self._observe()
        obs = self._obs_dict()
        rewards = {a: float(reward[i]) for i, a in enumerate(self.agents)}
        terms = {a: False for a in self.agents}
        truncs = {a: bool(truncated) for a in self.agents}
        infos = self._infos(comps, dt)
        if truncated:
            self.agents = []
        return obs, rewards, terms, truncs, infos

    def _apply_actions(self, actions: dict) -> None:
        sim = self.sim
        raise_bad = self.config.env.invalid_action == "raise"
        row_of = {int(c): r for r, c in enumerate(self._deciding)}
        cavs, edges, auto = [], [], []
        for agent, act in actions.items():
            i = self._index[agent]
            a = _as_action(act)
            valid = a is not None and 0 <= a <= self.max_slots and self._masks[i, a]
            if not valid:
                if raise_bad:
                    raise ValueError(
                        f"invalid action {act!r} for agent '{agent}': allowed are"
                        f" {np.flatnonzero(self._masks[i]).tolist()} (see"
                        f" obs['{agent}']['action_mask'])"
                    )
                self._invalid[i] += 1
                a = 0
            if i in row_of:
                if a == 0:
                    auto.append(i)
                else:
                    cavs.append(i)
                    edges.append(self._exits[i, a - 1])
        if cavs:  # exits of the mask just shown: legal by construction
            sim.set_next_edges(np.array(cavs), np.array(edges), check=False)
        # deciding CAVs without an action, or with the no-op, follow the autopilot (in tick())

    def _observe(self) -> None:
        sim = self.sim
        self._cav_edge = sim.cav_edge.copy()
        deciding = sim.pending_decisions()
        self._deciding = deciding
        self._masks.fill(0)
        self._masks[:, 0] = 1
        self._exits.fill(-1)
        if len(deciding):
            legal = sim.legal_exits(deciding)
            self._exits[deciding, : legal.shape[1]] = legal
            self._masks[deciding, 1:] = self._exits[deciding] >= 0
        if self.observation_mode == "graph":
            self._graph = self.obs_builder.build(deciding)
        else:
            self._obs_matrix = self.obs_builder.build(deciding, self._masks, self._exits[deciding])

    def _obs_dict(self) -> dict:
        if self.observation_mode == "graph":
            b = self.obs_builder
            out = {
                a: b.agent_obs(self._graph, i, self._exits[i], self._masks[i])
                for i, a in enumerate(self.agents)
            }
            if not self._mask_in_obs:
                for o in out.values():
                    del o[MASK_KEY]
            return out
        if not self._mask_in_obs:
            return {a: self._obs_matrix[i].copy() for i, a in enumerate(self.agents)}
        return {
            a: {"observation": self._obs_matrix[i].copy(), "action_mask": self._masks[i].copy()}
            for i, a in enumerate(self.agents)
        }

    def _infos(self, components: dict[str, np.ndarray] | None, dt: float) -> dict[str, dict]:
        """Per-agent infos of ``env.infos`` (full / flat / lean); fleet-wide entries computed
        once per step."""
        if self.infos_mode == "lean":
            invalid = self._invalid.tolist()
            out = {
                a: {"dt_s": float(dt), "invalid_actions": invalid[self._index[a]]}
                for a in self.agents
            }
        elif self.infos_mode == "flat":
            out = self._full_infos(components, dt, flat=True)
        else:
            out = self._full_infos(components, dt, flat=False)
        if self._mask_in_info:
            for a, info in out.items():
                info[MASK_KEY] = self._masks[self._index[a]].copy()
        return out

    def _full_infos(
        self, components: dict[str, np.ndarray] | None, dt: float, flat: bool
    ) -> dict[str, dict]:
        sim = self.sim
        t, f, n = sim.t, sim.fleet, sim.metrics.n
        traffic_phase = sim.traffic.schedule.phase_index(t)
        shared = {
            "dt_s": float(dt),
            "sim_time_s": float(t),
            **(
                {"traffic_phase": int(traffic_phase)}
                if flat
                else {"phase": sim.phase_names[traffic_phase]}
            ),
            "tasks_completed": len(sim.task_log),
            "mean_aoi_s": float(sim.metrics.mean_aoi_s[n - 1]),
            "twin_error": float(sim.metrics.twin_error[n - 1]),
        }
        svc = sim.service
        counts = svc.book.counts() if svc is not None and len(svc.book) else {}
        service = {
            "requests_served": counts.get("delivered", 0),
            "requests_dropped": counts.get("dropped", 0),
            "requests_waiting": counts.get("waiting", 0) + counts.get("assigned", 0),
        }
        shared.update(service)
        # plain Python numbers, converted once for all agents: one row of components per CAV
        if components:
            names = [f"reward_{k}" for k in components] if flat else list(components)
            rows = list(zip(*(np.asarray(v, np.float64).tolist() for v in components.values())))
        else:
            names = [f"reward_{k}" for k in COMPONENTS] if flat else list(COMPONENTS)
            rows = [[0.0] * len(COMPONENTS)] * len(self._invalid)
        invalid, phases, tasks = self._invalid.tolist(), f.phase.tolist(), sim.cav_tasks.tolist()
        out = {}
        for a in self.agents:
            i = self._index[a]
            rc = dict(zip(names, rows[i]))
            info = rc if flat else {"reward_components": rc}
            info.update(shared)
            info["invalid_actions"] = invalid[i]
            info["cav_phase"] = phases[i] if flat else PHASE_NAMES[phases[i]]
            info["cav_tasks_completed"] = tasks[i]
            out[a] = info
        return out

    # ------------------------------------------------------------------ on-demand service
    def book(
        self, pickup, dropoff, earliest_s: float | None = None, max_wait_s: float | None = None
    ) -> int:
        """Book a ride into the running episode, as the paper's reservation app does.

        ``pickup`` / ``dropoff`` are node labels, ``earliest_s`` the earliest pickup time
        (default: now), ``max_wait_s`` (default ``demand.max_wait_s``). Returns the request
        id; its fate is in :meth:`requests_table`. Needs ``demand.mode: on_demand``.
        """
        if self.sim.service is None:
            raise ValueError(
                f"book() needs demand.mode: on_demand (this env has '{self.config.demand.mode}');"
                " try the 'campus_on_demand' scenario"
            )
        if not self.agents:
            from carshare_env.core.requests import BookingError

            raise BookingError(
                "book() needs a running episode: call reset() first (a booking made before reset()"
                " or after the episode's end would never be served)"
            )
        return self.sim.service.book_ride(pickup, dropoff, earliest_s, max_wait_s)

    def requests_table(self) -> dict[str, np.ndarray]:
        """Every request so far, one row each: ids, node labels (``pickup_node`` / ``dropoff_node``;
        their indices in ``pickup_index`` / ``dropoff_index``), times and status (on demand)."""
        if self.sim.service is None:
            raise ValueError("requests_table() needs demand.mode: on_demand")
        return self.sim.service.table()

    # ------------------------------------------------------------------ twin view
    def twin_view(self) -> TwinView:
        """What a partial-information policy may read now (:mod:`carshare_env.envs.twin_view`):
        the twin's estimates, their times and AoI, RSU coverage, the map, the fleet's own
        edges, phases and targets, the clock and the config; read-only arrays, no handle to the
        true traffic or the disruptions."""
        sim = self.sim
        if self._map_view is None:
            v_min = self.config.traffic.v_min_mps
            self._map_view = MapView(self.config, sim.net, sim.router, v_min)
        return TwinView(self._map_view, sim.twin, sim.fleet, sim.t, self._cav_edge)

    # ------------------------------------------------------------------ disruptions
    def disruptions(self) -> list[dict]:
        """The disruptions drawn for this episode (config ``disruptions``), one record each:
        ``kind`` (incident, surge, rsu_outage), ``index``, ``start_s``, ``end_s`` and the kind's
        own fields (edges as node-label pairs, severities, surge centre and vehicles, RSU name).
        The same on every policy for a seed; empty when nothing is drawn."""
        return self.sim.disruptions_table()

    # ------------------------------------------------------------------ snapshots
    def state_dict(self) -> dict[str, Any]:
        """A snapshot of the running episode: the simulator's (traffic, twin, fleet, demand and
        the on-demand request book, every RNG state, clock, metrics) and the env's own (live
        agents, step counter, invalid-action counts, the generator of unseeded resets). A plain
        dict of copies that pickles; the env runs on unchanged. See :meth:`load_state_dict`."""
        memory = self._observation_memory()
        return {
            "format": ENV_SNAPSHOT_FORMAT,
            "version": snapshot.VERSION,
            "sim": self.sim.state_dict(),
            "agents": list(self.agents),
            "steps": int(self._steps),
            "invalid_actions": self._invalid.copy(),
            "np_random": None if self._np_random is None else snapshot.rng_state(self._np_random),
            "np_random_seed": self._np_random_seed,
            # the current observation (vector mode; graph arrays are rebuilt on load, cheaply):
            # restoring it spares the routing that computing it again would take
            "deciding": self._deciding.copy(),
            "masks": self._masks.copy(),
            "exits": self._exits.copy(),
            "obs_matrix": self._obs_matrix.copy(),
            # what the observation remembers across steps (route_risk's jam memory), or None
            "observation_memory": None if memory is None else memory.state_dict(),
            # the episode's length in steps: part of the experiment, not of the config
            "max_cycles": None if self.max_cycles is None else int(self.max_cycles),
        }

    def load_state_dict(self, state: dict[str, Any]) -> tuple[dict, dict]:
        """Restore a :meth:`state_dict` (of this env or of another one built from the same
        config and ``max_cycles``); given the same actions, the episode then replays exactly.
        Returns the observations and infos of the restored state, as :meth:`reset` does
        (reward components 0). ``ValueError`` if the snapshot is not one, or was taken with
        another config or ``max_cycles``."""
        snapshot.check_kind(ENV_SNAPSHOT_FORMAT, state)
        snapshot.check_version("env", state.get("version"))
        rng, deciding = self._check_env_snapshot(
            state
        )  # everything checked before anything is written
        self.sim.load_state_dict(state["sim"])  # atomic itself: checked, then written
        self.agents = list(state["agents"])
        self._steps = int(state["steps"])
        self._invalid[:] = state["invalid_actions"]
        self._np_random = rng
        self._np_random_seed = state["np_random_seed"]
        self._deciding = deciding
        self._masks[:] = state["masks"]
        self._exits[:] = state["exits"]
        self._cav_edge = self.sim.cav_edge.copy()
        if self.observation_mode == "graph":
            self._graph = self.obs_builder.build(self._deciding)
        else:
            self._obs_matrix = np.array(state["obs_matrix"], np.float32)
        memory = self._observation_memory()
        if memory is not None:
            memory.load_state_dict(state["observation_memory"])  # checked before the sim's
        return self._obs_dict(), self._infos(None, 0.0)

    def _observation_memory(self):
        """The observation's memory across steps (``observation.features: route_risk``'s jam
        memory, :mod:`carshare_env.envs.route_risk`), or None."""
        return self.obs_builder.route_risk if self.observation_mode == "vector" else None

    def _check_env_snapshot(
        self, state: dict[str, Any]
    ) -> tuple[np.random.Generator | None, np.ndarray]:
        """``ValueError`` naming the first key or value of an env snapshot that does not fit this
        env; returns its generator of unseeded resets and its deciding CAVs."""
        snapshot.check_keys("env", state, ENV_SNAPSHOT_KEYS)
        snapshot.check(self.sim, state["sim"])  # of this config and network, first
        mine = None if self.max_cycles is None else int(self.max_cycles)
        theirs = state["max_cycles"]
        if not (theirs is None or type(theirs) is int) or theirs != mine:
            raise ValueError(
                f"env snapshot was taken with max_cycles={theirs!r}, this env has"
                f" max_cycles={mine!r}: build the env with the snapshot's max_cycles"[:200]
            )
        agents = state["agents"]
        if not isinstance(agents, list) or not all(isinstance(a, str) for a in agents):
            raise ValueError(
                f"env snapshot: agents must be a list of agent names, got {agents!r}"[:200]
            )
        unknown = [a for a in agents if a not in self._index]
        if unknown:
            raise ValueError(
                f"snapshot names unknown agents {unknown}; agents are {self.possible_agents}"
            )
        sizes = {"E": self.sim.net.num_edges, "C": len(self.possible_agents)}
        for name, now, spec in (
            ("steps", self._steps, ArraySpec(0)),
            ("invalid_actions", self._invalid, ArraySpec(0)),
            ("masks", self._masks, ArraySpec(0, 2)),
            ("exits", self._exits, ArraySpec(-1, "E")),
            ("obs_matrix", self._obs_matrix, ArraySpec(0.0, 1.0)),
        ):
            check_value(f"env.{name}", state[name], now, spec, sizes)
        deciding = state["deciding"]
        if (
            not isinstance(deciding, np.ndarray)
            or deciding.ndim != 1
            or deciding.dtype.kind not in "iu"
        ):
            raise ValueError(
                f"snapshot: env.deciding must be a 1-d int array, got {deciding!r}"[:200]
            )
        check_value(
            "env.deciding",
            deciding.astype(np.int64),
            deciding.astype(np.int64),
            ArraySpec(0, "C"),
            sizes,
        )
        memory, saved = self._observation_memory(), state["observation_memory"]
        if (memory is None) != (saved is None):
            raise ValueError(
                "env snapshot: observation_memory is "
                + ("absent" if saved is None else "present")
                + f" but this env's observation (observation.features:"
                f" {self.config.observation.features}) "
                + ("keeps one" if memory is not None else "keeps none")
            )
        if memory is not None:
            check_memory_state(saved, self.sim.net.num_edges)
        seed = state["np_random_seed"]
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))):
            raise ValueError(f"snapshot: env.np_random_seed must be an int or None, got {seed!r}")
        rng = (
            None
            if state["np_random"] is None
            else snapshot.rng_from_state(state["np_random"], "env.np_random")
        )
        return rng, deciding.astype(np.int64)

    # ------------------------------------------------------------------ misc API
    def state(self) -> np.ndarray | dict[str, np.ndarray]:
        if self.observation_mode == "graph":
            return self.obs_builder.state(self._graph)
        return self._obs_matrix.reshape(-1).copy()

    def render(self, *args, **kwargs):
        """A frame of the current state (see :mod:`carshare_env.envs.render`).

        ``rgb_array``: an (H, W, 3) uint8 array. ``human``: draws the frame in a window and
        returns None; without a display it warns once and draws nothing. ``None``: warns once
        and returns None. Extra arguments (e.g. RLlib's ``render(mode)``) are ignored.
        Needs matplotlib (``pip install carshare-env[render]``).
        """
        mode = self.render_mode
        if mode is None:
            self._warn_once(
                "render() called without a render_mode; create the env with"
                " render_mode='rgb_array' or 'human'"
            )
            return None
        if mode == "human":
            if self._window is None and not self._window_tried:
                from carshare_env.envs.render import Window, has_display

                self._window_tried = True
                self._window = Window.open((720, 960), f"carshare_env: {self.config.name}")
                if self._window is None:
                    why = (
                        "no display"
                        if not has_display()
                        else "no interactive matplotlib backend could open a window"
                    )
                    self._warn_once(
                        f"render_mode='human': {why}; nothing is drawn"
                        " (render_mode='rgb_array' returns frames)"
                    )
            if self._window is not None and not self._window.show(self._frame()):
                self._window.close()  # closed by the user: not reopened
                self._window = None
            return None
        return self._frame()

    def _frame(self) -> np.ndarray:
        r = self._renderer
        if r is None or r.sim is not self.sim:
            from carshare_env.envs.render import Renderer

            r = self._renderer = Renderer(self.sim, color=self.config.env.render_color)
        return r.frame(self.render_title, self.render_route_beta)

    def _warn_once(self, message: str) -> None:
        if not self._render_warned:
            self._render_warned = True
            warnings.warn(message, UserWarning, stacklevel=3)

    def close(self) -> None:
        if self._window is not None:
            self._window.close()
            self._window = None
        self._window_tried = False
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def _as_action(act: Any) -> int | None:
    if type(act) is int or isinstance(act, np.integer):  # the common case, without numpy calls
        return int(act)
    try:
        arr = np.asarray(act)
        if (
            arr.size != 1
            or not np.issubdtype(arr.dtype, np.integer)
            and not (
                np.issubdtype(arr.dtype, np.floating)
                and float(arr.reshape(())) == int(arr.reshape(()))
            )
        ):
            return None
        return int(arr.reshape(()))
    except (TypeError, ValueError, OverflowError):
        return None
