"""Per-CAV observations with fixed ranges: the flat slot vector, or the whole road graph.

Times, AoIs and costs are squashed as ``x / (x + s)`` with ``s = env.time_scale_s``, which
maps ``[0, ∞]`` onto ``[0, 1]`` (``inf`` → 1), so no feature depends on the map's size.

- :class:`SlotObservation` (``observation.mode: vector``, the default): one vector per CAV
  whose shape does not depend on the map; ``observation.features: route_aoi`` appends the
  columns of :mod:`carshare_env.envs.route_features` after the base ones, ``route_risk`` (the
  v1 tasks) those of :mod:`carshare_env.envs.route_risk`.
- :class:`GraphObservation` (``observation.mode: graph``): node and edge features of the
  whole road network, its fixed ``edge_index``, the CAV's exit slots and its context (own
  and global features of the vector mode); shapes follow the map (N nodes, E edges).
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from carshare_env.core import kernels
from carshare_env.core.fleet import NUM_PHASES
from carshare_env.core.metrics import spatial_mean_aoi_scalar
from carshare_env.core.simulator import Simulator
from carshare_env.core.travel_time import t_dynamic_scalar
from carshare_env.envs.route_features import RouteFeatures
from carshare_env.envs.route_risk import RouteRisk

OWN_FEATURES = (
    "phase_idle",
    "phase_to_pickup",
    "phase_dwell",
    "phase_to_dropoff",
    "time_in_phase",
    "at_decision",
)
SLOT_FEATURES = (
    "valid",
    "t_free",
    "t_dynamic",
    "aoi",
    "rsu",
    "other_cavs",
    "cost_to_target_beta0",
    "cost_to_target_beta",
)
GLOBAL_FEATURES = ("mean_aoi", "stale_fraction", "traffic_phase", "episode_progress")
# graph mode
NODE_FEATURES = ("current", "target", "rsu")
EDGE_FEATURES = ("t_free", "t_dynamic", "aoi", "k_hat", "cav_count", "rsu")
CONTEXT_FEATURES = OWN_FEATURES + GLOBAL_FEATURES
STATE_NODE_FEATURES = ("cavs", "targets", "rsu")


def obs_size(max_slots: int) -> int:
    return len(OWN_FEATURES) + max_slots * len(SLOT_FEATURES) + len(GLOBAL_FEATURES)


def squash(x: np.ndarray, scale: float) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    out = np.where(np.isinf(x), 1.0, x / (np.where(np.isinf(x), 1.0, x) + scale))
    return np.clip(out, 0.0, 1.0)


class SlotObservation:
    """Builds the (C, obs_size) observation matrix of every CAV from the simulator's state."""

    def __init__(
        self, sim: Simulator, max_slots: int, time_scale_s: float, stale_threshold_s: float
    ) -> None:
        self.sim, self.S, self.scale, self.stale = sim, max_slots, time_scale_s, stale_threshold_s
        self.base_size = obs_size(max_slots)
        features = sim.cfg.observation.features
        self.route: RouteFeatures | RouteRisk | None = None
        if features == "route_aoi":
            self.route = RouteFeatures(sim, max_slots, time_scale_s, stale_threshold_s)
        elif features == "route_risk":
            self.route = RouteRisk(sim, max_slots, time_scale_s)
        self.size = self.base_size + (self.route.size if self.route is not None else 0)
        n_phases = len(sim.phase_names)
        self._phase_div = max(1, n_phases - 1)
        # the compiled build's constants (_fill_obs)
        self._consts = (
            float(time_scale_s),
            float(stale_threshold_s),
            float(sim.horizon_s),
            len(SLOT_FEATURES),
        )

    @property
    def route_risk(self) -> RouteRisk | None:
        """The part of the observation that remembers across steps (route_risk's jam memory),
        or None: what env snapshots carry beside the simulator."""
        return self.route if isinstance(self.route, RouteRisk) else None

    def reset(self) -> None:
        """At every episode start, before the first :meth:`build`."""
        if self.route_risk is not None:
            self.route_risk.reset()

    def build(self, deciding: np.ndarray, masks: np.ndarray, exits: np.ndarray) -> np.ndarray:
        """``deciding`` (m,) CAVs at a decision, ``exits`` (m, S) their legal exits (-1 padded)."""
        base = self._build_base(deciding, masks, exits)
        if self.route is None:
            return base
        return np.concatenate([base, self.route.build(deciding, exits)], axis=1)

    def _build_base(self, deciding: np.ndarray, masks: np.ndarray, exits: np.ndarray) -> np.ndarray:
        if self.sim.kernels == "numba":
            return self._build_compiled(deciding, exits)
        sim, s, scale = self.sim, self.S, self.scale
        f, t, c = sim.fleet, sim.t, sim.n_cavs
        obs = np.zeros((c, self.base_size), dtype=np.float32)
        obs[np.arange(c), f.phase] = 1.0
        obs[:, NUM_PHASES] = squash(t - f.phase_since_s, scale)
        obs[deciding, NUM_PHASES + 1] = 1.0
        g0 = len(OWN_FEATURES) + s * len(SLOT_FEATURES)
        aoi = sim.twin.aoi(t)
        obs[:, g0] = squash(sim.twin.mean_aoi(t), scale)
        obs[:, g0 + 1] = float((aoi > self.stale).mean())
        obs[:, g0 + 2] = sim.traffic.schedule.phase_index(t) / self._phase_div
        obs[:, g0 + 3] = min(1.0, max(0.0, t / sim.horizon_s))
        if len(deciding):
            obs[deciding, len(OWN_FEATURES) : g0] = self._slots(deciding, exits, aoi).reshape(
                len(deciding), -1
            )
        return obs

    def _build_compiled(self, deciding: np.ndarray, exits: np.ndarray) -> np.ndarray:
        """:meth:`build` in one compiled call (same values, see ``tests/test_kernels.py``)."""
        sim, twin, f = self.sim, self.sim.twin, self.sim.fleet
        target = f.target()
        cost0, costb = sim.decision_costs(deciding, self.S, target[deciding])
        obs = np.zeros((sim.n_cavs, self.base_size), dtype=np.float32)
        _fill_obs(
            obs,
            sim.t,
            self._consts,
            f.loop_state(),
            target,
            sim.cav_edge,
            deciding,
            exits,
            (cost0, costb),
            sim.planner.eq2_inputs,
            twin.loop_state(),
            sim.traffic.schedule.phase_index(sim.t) / self._phase_div,
        )
        return obs

    def _slots(self, cavs: np.ndarray, exits: np.ndarray, aoi: np.ndarray) -> np.ndarray:
        sim, scale = self.sim, self.scale
        twin = sim.twin
        m = len(cavs)
        feats = np.zeros((m, self.S, len(SLOT_FEATURES)))
        valid = exits >= 0
        safe = np.where(valid, exits, 0)
        heading = np.where(sim.fleet.next_edge >= 0, sim.fleet.next_edge, sim.cav_edge)
        per_edge = np.bincount(heading, minlength=sim.net.num_edges)
        mine = (heading[cavs][:, None] == safe).astype(np.float64)
        cost0, costb = sim.decision_costs(cavs, self.S)
        feats[..., 0] = valid
        feats[..., 1] = squash(twin.t_free[safe], scale)
        feats[..., 2] = squash(twin.t_dynamic()[safe], scale)
        feats[..., 3] = squash(aoi[safe], scale)
        feats[..., 4] = twin.rsu_covered[safe]
        others = per_edge[safe] - mine
        feats[..., 5] = others / (others + 1.0)
        feats[..., 6] = squash(cost0, scale)
        feats[..., 7] = squash(costb, scale)
        feats[~valid] = 0.0
        return feats


@kernels.jit
def _squash(x, scale):
    if np.isinf(x):
        return 1.0
    return min(max(x / (x + scale), 0.0), 1.0)


@kernels.jit
def _fill_obs(obs, t, consts, fleet, target, cav_edge, deciding, exits, costs, eq2, twin, phase_x):
    """:meth:`SlotObservation.build`'s arithmetic, in its order: ``consts`` is
    ``(time_scale_s, stale_threshold_s, horizon_s, slot features)``, ``fleet``
    :meth:`Fleet.loop_state`, ``costs`` the decision costs under β = 0 and β, ``eq2`` the
    planner's eq. 2 inputs (``routing_kernels.EQ2``), ``twin`` :meth:`DigitalTwin.loop_state`
    and ``phase_x`` the traffic phase feature."""
    scale, stale, horizon, n_feat = consts
    next_edge, phase, _, _, _, phase_since, _, _ = fleet
    cost0, costb = costs
    _, _, t_free, length, v_free, k_max, v_min = eq2
    _, rsu_covered, _, k_hat, u_prime, aoi_edges = twin
    c, n_slots = len(phase), exits.shape[1]
    mean_aoi = spatial_mean_aoi_scalar(t, u_prime, aoi_edges, np.empty(len(aoi_edges)))
    n_own = NUM_PHASES + 2
    g0 = n_own + n_slots * n_feat
    n_edges = len(u_prime)
    n_stale = 0
    for e in range(n_edges):
        if max(0.0, t - u_prime[e]) > stale:
            n_stale += 1
    for i in range(c):
        obs[i, phase[i]] = 1.0
        obs[i, NUM_PHASES] = _squash(t - phase_since[i], scale)
        obs[i, g0] = _squash(mean_aoi, scale)
        obs[i, g0 + 1] = n_stale / n_edges
        obs[i, g0 + 2] = phase_x
        obs[i, g0 + 3] = min(1.0, max(0.0, t / horizon))
    if len(deciding) == 0:
        return
    heading_count = np.zeros(n_edges, np.int64)
    for i in range(c):
        heading_count[next_edge[i] if next_edge[i] >= 0 else cav_edge[i]] += 1
    for j in range(len(deciding)):
        i = deciding[j]
        obs[i, NUM_PHASES + 1] = 1.0
        own = next_edge[i] if next_edge[i] >= 0 else cav_edge[i]
        for s in range(n_slots):
            e = exits[j, s]
            if e < 0:
                continue  # an invalid slot stays all zeros
            col = n_own + s * n_feat
            others = heading_count[e] - (1 if own == e else 0)
            obs[i, col] = 1.0
            obs[i, col + 1] = _squash(t_free[e], scale)
            t_dyn = t_dynamic_scalar(length[e], v_free[e], k_hat[e], k_max[e], v_min)
            obs[i, col + 2] = _squash(t_dyn, scale)
            obs[i, col + 3] = _squash(max(0.0, t - u_prime[e]), scale)
            obs[i, col + 4] = 1.0 if rsu_covered[e] else 0.0
            obs[i, col + 5] = others / (others + 1.0)
            obs[i, col + 6] = 1.0 if target[i] < 0 else _squash(cost0[j, s], scale)
            obs[i, col + 7] = 1.0 if target[i] < 0 else _squash(costb[j, s], scale)


class GraphObservation:
    """The road graph as seen by each CAV (``observation.mode: graph``).

    Per CAV (``N`` nodes, ``E`` edges, ``S = max_slots``):

    - ``node_features`` (N, 3): ``current`` (1 at the node the CAV stands at or drives to,
      the head of its edge), ``target`` (1 at its pickup when empty, its drop-off when
      loaded; none when idle or dwelling), ``rsu`` (share of the node's in- and out-edges
      an RSU covers);
    - ``edge_features`` (E, 6): squashed ``T_free``, the twin's ``T_dynamic`` and AoI;
      ``k_hat / k_max`` (clipped to 1); CAVs on the edge ``n / (n + 1)``; RSU-covered;
    - ``edge_index`` (2, E) int64: source and destination node of every edge (fixed);
    - ``slot_edges`` (S,) int64: the edge behind exit slot ``j`` at a decision, -1 where the
      slot is not legal and for CAVs without a decision (so ``slot_edges[j] >= 0`` exactly
      where ``action_mask[1 + j] == 1``);
    - ``context`` (10,): the vector mode's own and global features.

    ``edge_features`` and ``edge_index`` are the same for every CAV: one read-only array
    each, shared by all agents' observations of a step (copy before writing).
    """

    def __init__(
        self, sim: Simulator, max_slots: int, time_scale_s: float, stale_threshold_s: float
    ) -> None:
        self.sim, self.S, self.scale, self.stale = sim, max_slots, time_scale_s, stale_threshold_s
        net = sim.net
        self.N, self.E = net.num_nodes, net.num_edges
        self._phase_div = max(1, len(sim.phase_names) - 1)
        self.edge_index = np.stack([net.edge_src, net.edge_dst]).astype(np.int64)
        self.edge_index.flags.writeable = False
        self._static_nodes = np.zeros((self.N, len(NODE_FEATURES)), np.float32)
        self._static_edges = np.zeros((self.E, len(EDGE_FEATURES)), np.float32)
        self._static_edges[:, 0] = squash(net.t_free_s, time_scale_s)
        self._rsu_features()
        self._k_max = net.k_max_vpm

    def _rsu_features(self) -> None:
        """The RSU columns from the twin's coverage by working RSUs (again after an RSU outage
        starts or ends: the twin then holds a new coverage array)."""
        net = self.sim.net
        rsu = self._rsu_seen = self.sim.twin.rsu_covered
        touching = np.bincount(net.edge_src, minlength=self.N) + np.bincount(
            net.edge_dst, minlength=self.N
        )
        covered = np.bincount(net.edge_src, weights=rsu, minlength=self.N) + np.bincount(
            net.edge_dst, weights=rsu, minlength=self.N
        )
        self.node_rsu = (covered / np.maximum(touching, 1)).astype(np.float32)
        self._static_nodes[:, 2] = self.node_rsu
        self._static_edges[:, 5] = rsu

    def space(self) -> spaces.Dict:
        """One agent's observation space."""
        n, e, s = self.N, self.E, self.S
        return spaces.Dict(
            {
                "node_features": spaces.Box(0.0, 1.0, (n, len(NODE_FEATURES)), np.float32),
                "edge_features": spaces.Box(0.0, 1.0, (e, len(EDGE_FEATURES)), np.float32),
                "edge_index": spaces.Box(0, n - 1, (2, e), np.int64),
                "slot_edges": spaces.Box(-1, e - 1, (s,), np.int64),
                "context": spaces.Box(0.0, 1.0, (len(CONTEXT_FEATURES),), np.float32),
                "action_mask": spaces.Box(0, 1, (1 + s,), np.int8),
            }
        )

    def state_space(self, n_cavs: int) -> spaces.Dict:
        """The fleet-wide graph (for centralised critics)."""
        n, e = self.N, self.E
        return spaces.Dict(
            {
                "node_features": spaces.Box(0.0, 1.0, (n, len(STATE_NODE_FEATURES)), np.float32),
                "edge_features": spaces.Box(0.0, 1.0, (e, len(EDGE_FEATURES)), np.float32),
                "edge_index": spaces.Box(0, n - 1, (2, e), np.int64),
                "context": spaces.Box(0.0, 1.0, (n_cavs, len(CONTEXT_FEATURES)), np.float32),
            }
        )

    def build(self, deciding: np.ndarray) -> dict[str, np.ndarray]:
        """Batched arrays of every CAV: ``node_features`` (C, N, 3), ``edge_features`` (E, 6),
        ``context`` (C, 10), plus ``current`` and ``target`` (C,) node indices (-1: none)."""
        sim, scale = self.sim, self.scale
        net, twin, f, t, c = sim.net, sim.twin, sim.fleet, sim.t, sim.n_cavs
        aoi = twin.aoi(t)
        if twin.rsu_covered is not self._rsu_seen:
            self._rsu_features()
        edges = self._static_edges.copy()
        edges[:, 1] = squash(twin.t_dynamic(), scale)
        edges[:, 2] = squash(aoi, scale)
        edges[:, 3] = np.clip(twin.k_hat / self._k_max, 0.0, 1.0)
        on_edge = np.bincount(sim.cav_edge, minlength=self.E)
        edges[:, 4] = on_edge / (on_edge + 1.0)
        edges.flags.writeable = False
        current = net.edge_dst[sim.cav_edge]
        target = f.target()
        nodes = np.empty((c, self.N, len(NODE_FEATURES)), np.float32)
        nodes[:] = self._static_nodes  # contiguous rows: ~4x faster than filling columns
        rows = np.arange(c)
        nodes[rows, current, 0] = 1.0
        has = target >= 0
        nodes[rows[has], target[has], 1] = 1.0
        ctx = np.zeros((c, len(CONTEXT_FEATURES)), np.float32)
        ctx[rows, f.phase] = 1.0
        ctx[:, NUM_PHASES] = squash(t - f.phase_since_s, scale)
        ctx[deciding, NUM_PHASES + 1] = 1.0
        g0 = len(OWN_FEATURES)
        ctx[:, g0] = squash(twin.mean_aoi(t), scale)
        ctx[:, g0 + 1] = float((aoi > self.stale).mean())
        ctx[:, g0 + 2] = sim.traffic.schedule.phase_index(t) / self._phase_div
        ctx[:, g0 + 3] = min(1.0, max(0.0, t / sim.horizon_s))
        return {
            "node_features": nodes,
            "edge_features": edges,
            "context": ctx,
            "current": current,
            "target": target,
        }

    def agent_obs(
        self, built: dict[str, np.ndarray], i: int, exits: np.ndarray, mask: np.ndarray
    ) -> dict:
        """CAV ``i``'s observation from :meth:`build` (its exit slots ``exits`` (S,), mask
        (1 + S,))."""
        return {
            "node_features": built["node_features"][i],
            "edge_features": built["edge_features"],
            "edge_index": self.edge_index,
            "slot_edges": exits.copy(),
            "context": built["context"][i],
            "action_mask": mask.copy(),
        }

    def state(self, built: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The fleet-wide graph: CAVs at / driving to each node and targets there as
        ``n / (n + 1)``."""
        nodes = np.zeros((self.N, len(STATE_NODE_FEATURES)), np.float32)
        for k, key in enumerate(("current", "target")):
            idx = built[key]
            cnt = np.bincount(idx[idx >= 0], minlength=self.N)
            nodes[:, k] = cnt / (cnt + 1.0)
        nodes[:, 2] = self.node_rsu
        return {
            "node_features": nodes,
            "edge_features": built["edge_features"],
            "edge_index": self.edge_index,
            "context": built["context"].copy(),
        }
