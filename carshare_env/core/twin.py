"""Sensing and the digital twin: last-seen density ``k_hat``, last-update time ``u'``, AoI.

- An RSU covers a fixed set of edges (explicit, or every edge within its range of its
  position) and observes them every tick.
- A CAV observes the edge it is on and every edge within ``cav_radius_m`` of its position
  (point-to-segment distance).
- An observation copies the edge's density into ``k_hat`` and sets ``u'`` to the
  observation time: the true count (mesoscopic backend), or the count of detected vehicle
  positions mapped onto the edge (:meth:`DigitalTwin.counts_from_positions`, micro
  backend). With ``miss_prob`` each vehicle is missed with that probability; with
  ``delay_s`` the twin receives the data that many seconds late (so AoI starts at the delay).
- ``AoI_m(t) = t − u'_m``; at reset ``k_hat = 0`` (free flow) and ``u' = 0``.
- RSU outages (:meth:`DigitalTwin.set_rsus_down`, drawn per episode): ``rsu_covered`` is the
  coverage of the *working* RSUs, so an out RSU's edges lose the RSU flag, age, join the
  ``uncovered`` AoI edge set and become ``aoi_patrol`` targets until it is back.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from carshare_env.config import ConfigError, SensingConfig
from carshare_env.core import jit, twin_kernels
from carshare_env.core.metrics import spatial_mean_aoi
from carshare_env.core.network import RoadNetwork
from carshare_env.core.travel_time import aoi_weighted, t_dynamic


def rsu_coverage_table(cfg: SensingConfig, net: RoadNetwork) -> np.ndarray:
    """(R, E) bool: the edges each RSU covers."""
    table = np.zeros((len(cfg.rsus), net.num_edges), dtype=bool)
    for i, rsu in enumerate(cfg.rsus):
        where = f"sensing.rsus[{i}] ('{rsu.name}')"
        covered = table[i]
        try:
            if rsu.edges is not None:
                covered[[net.edge_index(u, v) for u, v in rsu.edges]] = True
            if rsu.range_m is not None:
                if rsu.node is not None:
                    xy = net.node_xy[net.node_index(rsu.node)]
                else:
                    xy = np.array([rsu.x_m, rsu.y_m], dtype=np.float64)
                covered |= net.segment_distance(xy[None, :])[0] <= rsu.range_m
        except ConfigError as exc:
            raise ConfigError(f"{where}: {exc}") from None
    return table


def rsu_coverage(cfg: SensingConfig, net: RoadNetwork) -> np.ndarray:
    """(E,) bool: edges covered by at least one RSU."""
    return rsu_coverage_table(cfg, net).any(0)


def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab, ap = b - a, p - a
    t = np.clip((ap * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    return np.sqrt(((p - (a + t[:, None] * ab)) ** 2).sum(-1))


def segment_segment_distance(
    a1: np.ndarray, b1: np.ndarray, a2: np.ndarray, b2: np.ndarray
) -> np.ndarray:
    """(P,) distance [m] between segments ``a1 b1`` and ``a2 b2`` (each (P, 2)); 0 if they cross."""

    def orient(p, q, r):
        return (q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1]) - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0])

    crossing = (orient(a1, b1, a2) * orient(a1, b1, b2) < 0) & (
        orient(a2, b2, a1) * orient(a2, b2, b1) < 0
    )
    d = np.minimum(
        np.minimum(_point_segment_distance(a1, a2, b2), _point_segment_distance(b1, a2, b2)),
        np.minimum(_point_segment_distance(a2, a1, b1), _point_segment_distance(b2, a1, b1)),
    )
    return np.where(crossing, 0.0, d)


def sensing_candidates(net: RoadNetwork, radius_m: float, chunk: int = 1 << 18) -> np.ndarray:
    """(E, C) for each edge, the edges that a CAV anywhere on it may see (-1 padded, sorted):
    the edge itself and every edge whose segment comes within ``radius_m`` of its segment.

    The exact test against the CAV's position runs each tick on these candidates only.
    """
    from scipy.spatial import cKDTree

    e = net.num_edges
    a, b = net.node_xy[net.edge_src], net.node_xy[net.edge_dst]
    mid = 0.5 * (a + b)
    # two segments within radius_m have midpoints within radius_m + both half lengths (the
    # straight segments: a map's length_m may be shorter than the drawn segment)
    seg = float(max(np.hypot(*(b - a).T).max(initial=0.0), net.length_m.max(initial=0.0)))
    tol = (
        1e-9 * max(1.0, float(np.abs(net.node_xy).max(initial=0.0))) + 1e-6
    )  # relative: big coordinates
    pairs = cKDTree(mid).query_pairs(radius_m + seg + tol, output_type="ndarray")
    keep = np.zeros(len(pairs), dtype=bool)
    for lo in range(0, len(pairs), chunk):  # bounded memory on big maps
        i, j = pairs[lo : lo + chunk, 0], pairs[lo : lo + chunk, 1]
        keep[lo : lo + chunk] = segment_segment_distance(a[i], b[i], a[j], b[j]) <= radius_m + tol
    i, j = pairs[keep, 0].astype(np.int64), pairs[keep, 1].astype(np.int64)
    self_ = np.arange(e, dtype=np.int64)
    key = np.concatenate([i * e + j, j * e + i, self_ * (e + 1)])  # symmetric, plus the edge itself
    key.sort()
    rows, cols = key // e, key % e
    width = int(np.bincount(rows, minlength=e).max())
    starts = np.searchsorted(rows, self_)
    table = np.full((e, width), -1, dtype=np.int64)
    table[rows, np.arange(len(rows)) - starts[rows]] = cols
    return table


class DigitalTwin:
    """The cloud twin: per-edge ``k_hat``, ``u'`` and the derived travel times."""

    #: the state a snapshot copies (:mod:`~carshare_env.core.snapshot`); the RSU coverage
    #: and the AoI edge set change with RSU outages
    state_fields = (
        "rsu_covered",
        "_always_seen",
        "_rsu_edges",
        "aoi_mask",
        "_aoi_edges",
        "rsus_down",
        "rng",
        "k_hat",
        "u_prime",
        "_u_obs",
        "_queue",
    )
    #: built once (``_match``: the lazily built match grid; ``_n_sensors``: the compiled
    #: sensing's scratch, zero between calls)
    static_fields = (
        "cfg",
        "net",
        "v_min_mps",
        "match_range_m",
        "_edge_dir",
        "_match",
        "rsu_table",
        "candidates",
        "candidate_table",
        "sensing_inputs",
        "compiled",
        "_n_sensors",
    )

    MATCH_HEADING_M = (
        10.0  # [m] added per unit of 1 - cos(heading mismatch): 20 m for a reversed heading
    )

    def __init__(
        self,
        cfg: SensingConfig,
        net: RoadNetwork,
        v_min_mps: float,
        compiled: bool = jit.AVAILABLE,
    ) -> None:
        self.cfg, self.net, self.v_min_mps = cfg, net, v_min_mps
        self.rsu_table = rsu_coverage_table(cfg, net)  # (R, E) bool: each RSU's edges
        self.rsu_covered = self.rsu_table.any(
            0
        )  # (E,) bool: covered by a working RSU (outages: set_rsus_down)
        self._set_always_seen()
        self.candidates = (
            sensing_candidates(net, cfg.cav_radius_m) if cfg.cav_radius_m > 0 else None
        )
        if isinstance(cfg.aoi_edges, str):
            mask = np.ones(net.num_edges, bool) if cfg.aoi_edges == "all" else ~self.rsu_covered
        else:
            mask = np.zeros(net.num_edges, bool)
            try:
                mask[[net.edge_index(u, v) for u, v in cfg.aoi_edges]] = True
            except ConfigError as exc:
                raise ConfigError(f"sensing.aoi_edges: {exc}") from None
        if not mask.any():
            raise ConfigError("sensing.aoi_edges selects no edge (every edge is under an RSU?)")
        self.aoi_mask = mask
        self._aoi_edges = np.flatnonzero(mask)
        self.rsus_down = np.zeros(len(cfg.rsus), bool)  # (R,) RSUs out of service now
        # for the compiled sensing: candidate table (a CAV sees its own edge at radius 0)
        e = net.num_edges
        self.candidate_table = (
            self.candidates if self.candidates is not None else np.arange(e)[:, None]
        )
        # sensing in twin_kernels.sense: the numba engine (``compiled``, the simulator's choice) and
        # neither misses nor delays (those are numpy only)
        self.compiled = bool(compiled and jit.AVAILABLE and cfg.miss_prob == 0 and cfg.delay_s == 0)
        self._n_sensors = np.zeros(e, np.int64)
        #: the compiled sensing's static inputs (:data:`twin_kernels.SENSING_INPUTS`)
        self.sensing_inputs = (
            self.candidate_table,
            float(cfg.cav_radius_m),
            net.node_xy,
            net.edge_src,
            net.edge_dst,
            net.length_m,
            net.lanes,
        )
        # mapping detected positions onto edges (used by the micro backend)
        self.match_range_m = (
            4.0 * float(net.lanes.max()) + 2.0
        )  # [m] farthest a detection may be from its edge
        d = net.node_xy[net.edge_dst] - net.node_xy[net.edge_src]
        self._edge_dir = d / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12)[:, None]  # (E, 2)
        self._match = None
        self.reset(np.random.default_rng(0))

    def reset(self, rng: np.random.Generator) -> None:
        """Initial twin: ``k_hat = 0`` (free flow), ``u' = 0``; ``rng`` draws detection misses."""
        self.rng = rng
        e = self.net.num_edges
        self.k_hat = np.zeros(e)  # (E,) [veh/m per lane] last seen density
        self.u_prime = np.zeros(e)  # (E,) [s] time of the data the twin holds
        self._u_obs = np.zeros(e)  # (E,) [s] time of the newest observation, delivered or in flight
        self._queue: deque = deque()
        self.set_rsus_down(np.zeros(len(self.cfg.rsus), bool))

    def set_rsus_down(self, down: np.ndarray) -> None:
        """RSU outages: the RSUs marked in ``down`` (R,) stop reporting. Their edges (unless a
        working RSU covers them too) lose the RSU flag, age like edges no RSU sees, join the
        ``uncovered`` AoI edge set, and become ``aoi_patrol`` targets."""
        down = np.asarray(down, bool)
        if np.array_equal(down, self.rsus_down):
            return
        self.rsus_down = down.copy()
        self.rsu_covered = (
            self.rsu_table[~down].any(0) if len(down) else np.zeros(self.net.num_edges, bool)
        )
        self._set_always_seen()
        if self.cfg.aoi_edges == "uncovered":
            self.aoi_mask = ~self.rsu_covered
            self._aoi_edges = np.flatnonzero(self.aoi_mask)

    def _set_always_seen(self) -> None:
        """Edges observed every tick: the working RSUs' (``full_information``: every edge, while
        ``rsu_covered`` keeps the physical RSUs for the observation's flag and the 'uncovered'
        set)."""
        self._always_seen = (
            np.ones(self.net.num_edges, bool) if self.cfg.full_information else self.rsu_covered
        )
        self._rsu_edges = np.flatnonzero(self._always_seen)

    @property
    def u_obs(self) -> np.ndarray:
        """(E,) [s] time of the newest observation of each edge, delivered or in flight
        (the array itself: the compiled sensing updates it in place)."""
        return self._u_obs

    @property
    def aoi_edges(self) -> np.ndarray:
        """Indices of the edges the spatial mean AoI averages over (``sensing.aoi_edges``)."""
        return self._aoi_edges

    @property
    def rsu_edges(self) -> np.ndarray:
        """Indices of the edges observed every tick (working RSUs; every edge under
        ``full_information``)."""
        return self._rsu_edges

    def loop_state(self) -> tuple:
        """The twin's state for the compiled code (:data:`twin_kernels.STATE`), built per call:
        a reset, an outage or a restore puts new arrays in place of the old."""
        return (
            self._rsu_edges,
            self.rsu_covered,
            self._u_obs,
            self.k_hat,
            self.u_prime,
            self._aoi_edges,
        )

    # ------------------------------------------------------------------ sensing
    def sense(
        self, t: float, counts: np.ndarray, cav_edge: np.ndarray, cav_xy: np.ndarray
    ) -> np.ndarray:
        """Observe at time ``t``; returns each CAV's information gain [s] (the AoI it reset).

        ``counts`` (E,) vehicles per edge; ``cav_edge`` (C,) and ``cav_xy`` (C, 2) the CAVs'
        edges and positions. An edge refreshed by several sensors in the same tick splits its
        AoI equally between them (an RSU counts as one sensor).
        """
        net = self.net
        c = len(cav_edge)
        if self.compiled:
            gain = np.empty(c)
            twin_kernels.sense(
                float(t),
                counts,
                np.asarray(cav_edge, np.int64),
                np.ascontiguousarray(cav_xy, np.float64),
                self.sensing_inputs,
                self.loop_state(),
                gain,
                self._n_sensors,
            )
            return gain
        if self.candidates is not None:
            cand = self.candidates[cav_edge]  # (C, W)
            valid = cand >= 0
            safe = np.where(valid, cand, 0)
            d = net.segment_distance(cav_xy, safe)
            seen = valid & ((d <= self.cfg.cav_radius_m) | (safe == cav_edge[:, None]))
            cav_idx = np.nonzero(seen)[0]
            edges = safe[seen]
        else:
            cav_idx, edges = np.arange(c), cav_edge.copy()
        n_sensors = np.bincount(edges, minlength=net.num_edges) + self._always_seen
        # the AoI this observation resets when it arrives: the age since the newest observation
        # (equal to ``t - u'`` without delay; with delay, data in flight is not counted twice)
        aoi_before = np.maximum(0.0, t - self._u_obs)
        gain = np.bincount(cav_idx, weights=aoi_before[edges] / n_sensors[edges], minlength=c)
        observed = np.flatnonzero(n_sensors > 0)
        self._u_obs[observed] = np.maximum(self._u_obs[observed], t)
        detected = counts[observed]
        if self.cfg.miss_prob > 0:
            detected = self.rng.binomial(detected, 1.0 - self.cfg.miss_prob)
        k_obs = detected / (net.length_m[observed] * net.lanes[observed])
        if self.cfg.delay_s > 0:
            self._queue.append((t + self.cfg.delay_s, t, observed, k_obs))
            self.deliver(t)
        else:
            self.k_hat[observed] = k_obs
            self.u_prime[observed] = t
        return gain

    # ------------------------------------------------------------------ detected positions
    def counts_from_positions(
        self, xy: np.ndarray, heading_rad: np.ndarray | None = None
    ) -> np.ndarray:
        """(E,) vehicles per edge from detected positions (P, 2) [m] and headings (P,) [rad, from
        the x axis], each mapped onto an edge by :meth:`edges_at`; unmatched detections count
        nowhere."""
        e = self.edges_at(xy, heading_rad)
        return np.bincount(e[e >= 0], minlength=self.net.num_edges)

    def edges_at(self, xy: np.ndarray, heading_rad: np.ndarray | None = None) -> np.ndarray:
        """(P,) the edge each detected object is on, -1 if no edge is within ``match_range_m``.

        The edge whose segment is nearest, where a heading mismatch counts as distance
        (``MATCH_HEADING_M`` per unit of 1 - cos of the angle between the object's heading and
        the edge), so the two directions of a street and crossing streets are told apart.
        Candidates come from a uniform grid of cells (built on the first call).
        """
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if not len(xy):
            return np.zeros(0, np.int64)
        if self._match is None:
            self._match = self._build_match_grid()
        origin, cell, ny, keys, table = self._match
        ij = np.floor((xy - origin) / cell).astype(np.int64)
        key = ij[:, 0] * ny + ij[:, 1]
        pos = np.minimum(np.searchsorted(keys, key), len(keys) - 1)
        hit = (keys[pos] == key) & (ij >= 0).all(1) & (ij[:, 1] < ny)
        cand = np.where(hit[:, None], table[pos], -1)  # (P, W)
        valid = cand >= 0
        safe = np.where(valid, cand, 0)
        score = self.net.segment_distance(xy, safe)
        score[~valid | (score > self.match_range_m)] = np.inf
        if heading_rad is not None:
            h = np.asarray(heading_rad, dtype=np.float64).reshape(-1)
            d = self._edge_dir[safe]  # (P, W, 2)
            cos = d[..., 0] * np.cos(h)[:, None] + d[..., 1] * np.sin(h)[:, None]
            score = score + self.MATCH_HEADING_M * (1.0 - cos)
        best = np.argmin(score, axis=1)
        out = safe[np.arange(len(xy)), best]
        out[~np.isfinite(score[np.arange(len(xy)), best])] = -1
        return out

    def _build_match_grid(self):
        """Cells of ``2 · match_range_m``; each lists the edges passing through it or its 8
        neighbours (edges sampled every half cell), so any edge within range of a point in the
        cell is a candidate."""
        net = self.net
        cell = 2.0 * self.match_range_m
        a, b = net.node_xy[net.edge_src], net.node_xy[net.edge_dst]
        geo = np.hypot(*(b - a).T)
        n_samp = np.maximum(2, np.ceil(geo / (0.5 * cell)).astype(np.int64) + 1)
        edge_rep = np.repeat(np.arange(net.num_edges), n_samp)
        starts = np.repeat(np.cumsum(n_samp) - n_samp, n_samp)
        t = (np.arange(len(edge_rep)) - starts) / (n_samp[edge_rep] - 1)
        pts = a[edge_rep] + t[:, None] * (b - a)[edge_rep]
        origin = net.node_xy.min(0) - 2.0 * cell
        ny = int(np.ceil((net.node_xy[:, 1].max() - origin[1]) / cell)) + 3
        ij = np.floor((pts - origin) / cell).astype(np.int64)
        keys, edges = [], []
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                keys.append((ij[:, 0] + dx) * ny + ij[:, 1] + dy)
                edges.append(edge_rep)
        pairs = np.unique(np.stack([np.concatenate(keys), np.concatenate(edges)], 1), axis=0)
        ukeys, first, count = np.unique(pairs[:, 0], return_index=True, return_counts=True)
        table = np.full((len(ukeys), int(count.max())), -1, np.int64)
        rank = np.arange(len(pairs)) - np.repeat(first, count)
        table[np.repeat(np.arange(len(ukeys)), count), rank] = pairs[:, 1]
        return origin, cell, ny, ukeys, table

    def deliver(self, t: float) -> None:
        """Apply delayed observations that have reached the cloud by ``t``."""
        while self._queue and self._queue[0][0] <= t + 1e-9:
            _, t_obs, edges, k_obs = self._queue.popleft()
            newer = self.u_prime[edges] <= t_obs
            self.k_hat[edges[newer]] = k_obs[newer]
            self.u_prime[edges[newer]] = t_obs

    # ------------------------------------------------------------------ derived arrays
    def aoi(self, t: float) -> np.ndarray:
        """(E,) Age of Information ``t − u'`` [s]."""
        return np.maximum(0.0, t - self.u_prime)

    def mean_aoi(self, t: float) -> float:
        """Spatially averaged AoI over the configured edge set [s]."""
        return spatial_mean_aoi(t, self.u_prime, self._aoi_edges)

    @property
    def t_free(self) -> np.ndarray:
        return self.net.t_free_s

    def t_dynamic(self) -> np.ndarray:
        """(E,) Greenshields travel time on the twin's ``k_hat`` (static map's v_free, k_max)
        [s]."""
        net = self.net
        return t_dynamic(net.length_m, net.speed_mps, self.k_hat, net.k_max_vpm, self.v_min_mps)

    def t_weighted(self, t: float, beta: float) -> np.ndarray:
        """(E,) the paper's AoI-weighted travel time (eq. 2) [s]."""
        return aoi_weighted(self.t_dynamic(), self.net.t_free_s, self.aoi(t), beta)

    def error(self, k_true: np.ndarray) -> float:
        """Twin error: mean |k_hat − k| over all edges [veh/m per lane]."""
        return float(np.abs(self.k_hat - k_true).mean())
