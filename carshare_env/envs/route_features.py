"""Optional observation features: staleness along each slot's route, and jams the twin has seen.

``observation.features: route_aoi`` appends :data:`ROUTE_SLOT_FEATURES` per exit slot and
:data:`ROUTE_GLOBAL_FEATURES` to the vector observation, after the base features (whose
positions and values stay as in ``observation.features: base``, the default):

- per slot ``j`` (CAVs at a decision with a target, legal slots; zeros otherwise), on the
  route that leaves by the slot's exit and then follows the twin's fastest path (β = 0, the
  latest data) to the CAV's target, exit edge included, at most :data:`MAX_HOPS` edges:
  - ``route_aoi``: the mean AoI of the route's edges, squashed ``x / (x + time_scale_s)``;
  - ``route_jam``: the densest estimate on the route, ``max k_hat / k_max`` (clipped to 1);
  - ``route_stale_jam``: the share of the route's edges whose last estimate is a jam
    (``k_hat / k_max > JAM_FRACTION``) older than ``env.stale_threshold_s``: a disruption the
    twin saw and that may have cleared since (what AoI-aware routing goes back to check);
- global: ``jam_fraction`` (share of edges the twin currently estimates jammed) and
  ``stale_jam_fraction`` (share of edges with a stale jammed estimate).

Everything reads the twin only (``k_hat``, ``u'``), never the true traffic: a policy sees
a disruption only once some sensor has.
"""

from __future__ import annotations

import numpy as np

from carshare_env.core.simulator import Simulator

ROUTE_SLOT_FEATURES = ("route_aoi", "route_jam", "route_stale_jam")
ROUTE_GLOBAL_FEATURES = ("jam_fraction", "stale_jam_fraction")
MAX_HOPS = 64  # [edges] a route is followed at most this far
JAM_FRACTION = 0.5  # k_hat / k_max above which an edge's estimate counts as a jam


def route_features_size(max_slots: int) -> int:
    return max_slots * len(ROUTE_SLOT_FEATURES) + len(ROUTE_GLOBAL_FEATURES)


class RouteFeatures:
    """Builds the (C, route_features_size) extra columns of every CAV from the simulator's twin."""

    def __init__(
        self, sim: Simulator, max_slots: int, time_scale_s: float, stale_threshold_s: float
    ) -> None:
        self.sim, self.S, self.scale, self.stale = sim, max_slots, time_scale_s, stale_threshold_s
        self.size = route_features_size(max_slots)

    def build(self, deciding: np.ndarray, exits: np.ndarray) -> np.ndarray:
        """``deciding`` (m,) CAVs at a decision, ``exits`` (m, S) their legal exits (-1 padded)."""
        sim, twin, net = self.sim, self.sim.twin, self.sim.net
        c, n_slot = sim.n_cavs, len(ROUTE_SLOT_FEATURES)
        out = np.zeros((c, self.size), np.float32)
        aoi = twin.aoi(sim.t)  # (E,) [s]
        jam = np.clip(twin.k_hat / net.k_max_vpm, 0.0, 1.0)  # (E,)
        stale_jam = (jam > JAM_FRACTION) & (aoi > self.stale)  # (E,)
        g0 = self.S * n_slot
        out[:, g0] = float((jam > JAM_FRACTION).mean())
        out[:, g0 + 1] = float(stale_jam.mean())
        targets = sim.fleet.target()[deciding] if len(deciding) else np.zeros(0, np.int64)
        pair_row, pair_slot, route = follow_routes(sim, targets, exits, self.S)
        if len(pair_row) == 0:
            return out
        k = len(pair_row)
        aoi_sum = np.zeros(k)
        jam_max = np.zeros(k)
        stale_n = np.zeros(k)
        hops = np.zeros(k)
        for h in range(route.shape[1]):  # hop by hop, in the route's order
            on = route[:, h] >= 0
            e = route[on, h]
            aoi_sum[on] += aoi[e]
            jam_max[on] = np.maximum(jam_max[on], jam[e])
            stale_n[on] += stale_jam[e]
            hops[on] += 1
        cav = deciding[pair_row]
        col = pair_slot * n_slot
        mean_aoi = aoi_sum / np.maximum(hops, 1)
        out[cav, col] = mean_aoi / (mean_aoi + self.scale)
        out[cav, col + 1] = jam_max
        out[cav, col + 2] = stale_n / np.maximum(hops, 1)
        return out


def follow_routes(
    sim: Simulator, targets: np.ndarray, exits: np.ndarray, max_slots: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The route of every legal (CAV, slot) pair of a decision: it leaves by the slot's exit
    and then follows the twin's fastest path (β = 0, the latest data) to the CAV's target,
    exit edge included, at most :data:`MAX_HOPS` edges.

    ``targets`` (m,) the deciding CAVs' targets (-1: none, no route), ``exits`` (m, S) their
    legal exits (-1 padded). Returns ``pair_row`` (k,) the row of ``targets`` of each route,
    ``pair_slot`` (k,) its slot and ``route`` (k, H) its edges in order (-1 after its end)."""
    none = np.zeros(0, np.int64)
    rows = np.flatnonzero(targets >= 0)
    if len(rows) == 0:
        return none, none, np.zeros((0, 0), np.int64)
    exits = np.asarray(exits)[rows][:, :max_slots]
    pair_cav, pair_slot = np.nonzero(exits >= 0)  # one route per legal (CAV, slot)
    if len(pair_cav) == 0:
        return none, none, np.zeros((0, 0), np.int64)
    net = sim.net
    edge = exits[pair_cav, pair_slot]  # (k,) the current edge of each route
    goal = targets[rows][pair_cav]
    uniq, row_of = np.unique(goal, return_inverse=True)
    dist = sim.cost_rows(0.0, uniq)  # (len(uniq), N) [s] cost to each target, latest data
    weights = sim.route_weights(0.0)
    legal, heads = sim.router.legal_by_edge, sim.router.legal_heads_by_edge
    route = np.full((len(edge), MAX_HOPS), -1, np.int64)
    live = np.ones(len(edge), bool)
    for h in range(MAX_HOPS):
        e = edge[live]
        route[live, h] = e
        idx = np.flatnonzero(live)
        arrived = net.edge_dst[e] == goal[idx]
        ex, hd = legal[e], heads[e]  # (k, S) next exits after this edge
        cost = np.where(
            ex >= 0,
            weights[np.maximum(ex, 0)] + dist[row_of[idx][:, None], np.maximum(hd, 0)],
            np.inf,
        )
        best = np.argmin(cost, axis=1)
        stuck = ~np.isfinite(cost[np.arange(len(idx)), best])
        live[idx[arrived | stuck]] = False
        go = ~(arrived | stuck)
        edge[idx[go]] = ex[go, best[go]]
        if not live.any():
            route = route[:, : h + 1]
            break
    return rows[pair_cav], pair_slot, route
