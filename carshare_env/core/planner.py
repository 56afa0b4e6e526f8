"""The route decisions of the paper, on the twin's current data: what the CAVs would do.

:class:`Planner` holds what a decision reads besides the CAVs' state: the road network, the
:class:`~carshare_env.core.routing.Router` (searches, legal exits), the
:class:`~carshare_env.core.twin.DigitalTwin` (``k_hat``, ``u'``), the configured β, and
the per-tick route cache. It is given the clock ``t`` and the CAVs' state (their edges,
phases, targets) by each call, and returns decisions; it writes no state but its cache, so
the :class:`~carshare_env.core.simulator.Simulator`, which owns the state, applies them.

- **Weights.** The AoI-weighted travel time of eq. 2 on the twin
  (:meth:`DigitalTwin.t_weighted`), per β, computed once per tick (:meth:`route_weights`).
- **Costs.** One reverse search per distinct target gives every node's cost to it
  (:meth:`cost_rows`, cached per tick and shared by every caller of the tick); the cost via
  an exit slot is the exit's weight plus the cost from its head (:meth:`slot_costs`,
  :meth:`decision_costs`).
- **The autopilot** (:meth:`autopilot`), the paper's analytic routing: empty CAVs take the
  next hop of the shortest path under β = ``routing.beta``, loaded CAVs under β = 0, idle
  CAVs under ``aoi_patrol`` drive to the stalest edge no RSU covers
  (:meth:`patrol_targets`).
- **The compiled engine.** Its route decisions (``routing_kernels.autopilot_in_loop``,
  ``routing_kernels.decision_costs``) read :attr:`compiled_inputs`, and eq. 2's factors
  ``exp(−β·AoI)`` from :attr:`exp_table`, computed by numpy, so that they are numpy's own in
  the last bit; :attr:`auto_beta` is −1 when that table cannot be used (the clock is not a
  whole multiple of a power-of-2 ``dt``, or idle CAVs patrol) and Python decides.

The cache is keyed by the clock: a call at another ``t`` empties it. Whoever changes the
twin's data within a tick (a test, a snapshot restore) calls :meth:`clear`.
"""

from __future__ import annotations

import numpy as np

from carshare_env.core import routing_kernels
from carshare_env.core.fleet import IDLE, TO_DROPOFF, TO_PICKUP
from carshare_env.core.network import RoadNetwork
from carshare_env.core.routing import Router
from carshare_env.core.twin import DigitalTwin

#: maps from this many nodes on stop a compiled search once the nodes a caller needs are
#: settled (smaller maps search fully: that costs no more than the bookkeeping)
EARLY_STOP_MIN_NODES = 1000


class Planner:
    """Route decisions on ``net`` with ``router``, on the data of ``twin``.

    ``beta`` [1/s] is the configured β (``routing.beta``); ``dt`` [s] the tick, and
    ``span_s`` [s] the longest clock the exp table must reach (horizon + warm-up);
    ``patrol``: idle CAVs follow ``aoi_patrol``; ``compiled``: the simulator's engine is
    numba (its kernels score the slots, its searches may stop early).
    """

    #: no state of its own (:mod:`~carshare_env.core.snapshot`): build-time values, and the
    #: per-tick route cache, which a restore empties (it refills with the same values)
    state_fields = ()
    static_fields = (
        "net",
        "router",
        "twin",
        "beta",
        "dt",
        "patrol",
        "compiled",
        "auto_beta",
        "exp_table",
        "eq2_inputs",
        "compiled_inputs",
    )
    cache_fields = ("_cache",)

    def __init__(
        self,
        net: RoadNetwork,
        router: Router,
        twin: DigitalTwin,
        *,
        beta: float,
        dt: float,
        span_s: float,
        patrol: bool = False,
        compiled: bool = False,
    ) -> None:
        self.net, self.router, self.twin = net, router, twin
        self.beta = float(beta)
        self.dt = float(dt)
        self.patrol = bool(patrol)
        self.compiled = bool(compiled)
        # eq. 2's exp factors for the compiled decisions, tabulated by numpy per whole tick of
        # AoI: exact when the clock is a whole multiple of dt (dt a power of 2)
        exact_clock = self.dt == 2.0 ** round(np.log2(self.dt))
        #: β of the compiled decisions, or −1: they are not used (Python decides)
        self.auto_beta = self.beta if exact_clock and not self.patrol else -1.0
        n_tab = int(np.ceil(span_s / self.dt)) + 2
        #: (n,) ``exp(−β·n·dt)`` by numpy (one entry when unused)
        self.exp_table = (
            np.exp(-self.beta * (np.arange(n_tab) * self.dt)) if self.auto_beta >= 0 else np.ones(1)
        )
        net, r = self.net, self.router
        #: eq. 2's inputs for the compiled code (``routing_kernels.EQ2``): ``dt``, the exp
        #: table, the map's T_free, lengths, free speeds and jam densities, v_min
        self.eq2_inputs = (
            self.dt,
            self.exp_table,
            net.t_free_s,
            net.length_m,
            net.speed_mps,
            net.k_max_vpm,
            float(self.twin.v_min_mps),
        )
        #: what the compiled route decisions read besides the twin's data, built once:
        #: ``(auto_beta, eq2_inputs, graph)``, the graph being the legal exits and their heads
        #: and the reversed graph in CSR form (``routing_kernels.GRAPH``)
        self.compiled_inputs = (
            float(self.auto_beta),
            self.eq2_inputs,
            (r.legal_by_edge, r.legal_heads_by_edge, *r.reverse_graph),
        )
        # t -> the tick's clock; (t, β) -> (weights, {target: (cost row, nodes exact or None)})
        self._cache: dict = {}

    def clear(self) -> None:
        """Empty the route cache (the twin's data changed within a tick, or a new episode)."""
        self._cache.clear()

    # ------------------------------------------------------------------ weights and costs
    def route_weights(self, t: float, beta: float) -> np.ndarray:
        """(E,) the twin's AoI-weighted travel time [s] (eq. 2) for this β at time ``t``
        (cached per tick)."""
        key = (t, float(beta))
        cache = self._cache
        if cache.get("key") != t:
            cache.clear()
            cache["key"] = t
        if key not in cache:
            cache[key] = (self.twin.t_weighted(t, beta), {})
        return cache[key][0]

    def cost_rows(
        self, t: float, beta: float, targets: np.ndarray, need: np.ndarray | None = None
    ) -> np.ndarray:
        """(len(targets), N) cost [s] from every node to each target under β at time ``t``
        (cached per tick).

        With ``need`` ((len(targets), k) nodes, -1 padded), only the costs of row ``j``'s
        nodes ``need[j]`` are guaranteed; on big maps others may be ``inf`` (the search
        stops once the needed nodes are settled). Rows are read-only (shared within the tick).
        """
        w = self.route_weights(t, beta)
        rows = self._cache[(t, float(beta))][1]  # target -> (row, nodes it is exact on or None)
        targets = np.asarray(targets, dtype=np.int64).reshape(-1).tolist()
        if need is not None and (self.net.num_nodes < EARLY_STOP_MIN_NODES or not self.compiled):
            need = None  # small maps: a full search costs no more than the bookkeeping
        wanted: dict[int, set | None] = {}
        for j, g in enumerate(targets):
            cached = rows.get(g)
            if cached is not None and cached[1] is None:
                continue  # exact everywhere
            nodes = None if need is None else {int(v) for v in need[j] if v >= 0}
            if cached is not None and nodes is not None and nodes <= cached[1]:
                continue  # already exact where needed
            if g in wanted:
                wanted[g] = None if nodes is None or wanted[g] is None else wanted[g] | nodes
            else:
                wanted[g] = nodes if cached is None or nodes is None else nodes | cached[1]
        if wanted:
            missing = sorted(wanted)
            exact = [wanted[g] for g in missing]
            full = any(x is None for x in exact)
            need_arg = None if full else [np.fromiter(x, np.int64, len(x)) for x in exact]
            for g, x, row in zip(
                missing, exact, self.router.costs_to(np.array(missing, np.int64), w, need=need_arg)
            ):
                row.flags.writeable = False  # shared by every caller of this tick
                rows[g] = (row, None if full else x)
        if len(targets) == 1:
            return rows[targets[0]][0][None, :]
        out = np.empty((len(targets), self.net.num_nodes))
        for j, g in enumerate(targets):
            out[j] = rows[g][0]
        # read-only like the one-row view above: the compiled slot costs then see one array type
        # (numba types a read-only array apart), so no path compiles a second signature
        out.flags.writeable = False
        return out

    def slot_costs(
        self, t: float, edges: np.ndarray, targets: np.ndarray, beta: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """(m, S) cost-to-target [s] under β at time ``t`` via each legal exit slot of a
        vehicle at the end of ``edges[j]`` bound for node ``targets[j]`` (inf where illegal),
        and the exits (-1 padded)."""
        ex, heads = self.router.legal_by_edge[edges], self.router.legal_heads_by_edge[edges]
        w = self.route_weights(t, beta)
        dist = self.cost_rows(t, beta, np.maximum(targets, 0), need=heads)
        if self.compiled:
            return routing_kernels.slot_costs_from_dist(ex, heads, w, dist), ex
        cost = w[ex] + dist[np.arange(len(edges))[:, None], heads]
        return np.where(ex >= 0, cost, np.inf), ex

    def decision_costs(
        self, t: float, edges: np.ndarray, targets: np.ndarray, n_slots: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """(m, n_slots) cost-to-target [s] at time ``t`` via each exit slot of a vehicle at the
        end of ``edges[j]`` bound for ``targets[j]``, under β = 0 and under the configured β;
        ``inf`` where a slot is illegal and for a vehicle without a target (-1). Compiled in
        one call where it can (``routing_kernels.decision_costs``)."""
        m = len(edges)
        cost0 = np.empty((m, n_slots))  # np.full(..., inf), cheaper: once per env step
        cost0.fill(np.inf)
        costb = cost0.copy()
        if not m:
            return cost0, costb
        if (
            self.compiled
            and self.auto_beta >= 0
            and routing_kernels.decision_costs(
                np.arange(m, dtype=np.int64),
                targets,
                t,
                self.compiled_inputs,
                self.twin.loop_state(),
                edges,
                cost0,
                costb,
            )
        ):
            return cost0, costb
        c0, _ = self.slot_costs(t, edges, targets, 0.0)
        cb, _ = self.slot_costs(t, edges, targets, self.beta)
        cost0[:, : c0.shape[1]], costb[:, : cb.shape[1]] = c0, cb
        cost0[targets < 0] = np.inf
        costb[targets < 0] = np.inf
        return cost0, costb

    # ------------------------------------------------------------------ decisions
    def autopilot(
        self,
        t: float,
        edges: np.ndarray,
        phase: np.ndarray,
        targets: np.ndarray,
        patrol_to: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The analytic next hop at time ``t`` of vehicles at the end of ``edges`` in
        ``phase`` bound for ``targets`` (each (m,)): β = ``routing.beta`` when empty (to a
        pickup, or patrolling), 0 when loaded; ties take the lowest slot. Returns the next
        edges (-1: an idle vehicle under 'stay' waits at its node) and the patrol targets:
        ``patrol_to`` (their targets so far, -1 none) with the patrolling vehicles' updated
        (:meth:`patrol_targets`)."""
        out = np.full(len(edges), -1, np.int64)
        patrol = (phase == IDLE) & self.patrol
        patrol_to = np.array(patrol_to, dtype=np.int64)
        targets = np.array(targets, dtype=np.int64)
        if patrol.any():
            patrol_to[patrol] = self.patrol_targets(t, edges[patrol], patrol_to[patrol])
            targets[patrol] = patrol_to[patrol]
        for b, mask in ((self.beta, (phase == TO_PICKUP) | patrol), (0.0, phase == TO_DROPOFF)):
            if mask.any():
                cost, ex = self.slot_costs(t, edges[mask], targets[mask], b)
                out[mask] = ex[np.arange(int(mask.sum())), np.argmin(cost, axis=1)]
        return out, patrol_to

    def patrol_targets(self, t: float, edges: np.ndarray, kept: np.ndarray) -> np.ndarray:
        """aoi_patrol: the target of each idle vehicle at the end of ``edges``, given the
        targets ``kept`` so far (-1 none): a target is kept until reached; a new one is the
        head node of the stalest edge no RSU covers (ties: the cheapest to reach under the
        AoI-weighted cost at time ``t``)."""
        net, twin = self.net, self.twin
        here = net.edge_dst[edges]
        out = np.array(kept, dtype=np.int64)
        need = ~((out >= 0) & (out != here))
        if need.any():
            aoi = np.where(twin.rsu_covered, -np.inf, twin.aoi(t))
            if not np.isfinite(aoi).any():
                aoi = twin.aoi(t)
            stalest = np.flatnonzero(aoi >= aoi.max() - 1e-9)
            heads = np.unique(net.edge_dst[stalest])
            here_nodes = here[need]
            rows = self.cost_rows(t, self.beta, heads, need=np.tile(here_nodes, (len(heads), 1)))
            cost = rows[:, here_nodes]  # (H, m)
            cost[heads[:, None] == here_nodes[None, :]] = np.inf
            out[need] = heads[np.argmin(cost, axis=0)]
        return out
