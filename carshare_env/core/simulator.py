"""The simulator: the one place that knows the order of a tick.

A tick of ``dt`` seconds:

1. the traffic schedule (volume, incidents, drawn disruptions; RSU outages in the twin) is
   applied for the current time;
2. every vehicle moves (:class:`~carshare_env.core.traffic.Traffic`); CAVs enter the edges
   they were given;
3. the clock advances; RSUs and CAVs sense, and the twin updates (:class:`DigitalTwin`);
4. CAVs that reached a node handle their task (pickup → dwell, drop-off → next task), and
   each CAV that needs a next edge gets one: forced when there is a single legal exit,
   from the autopilot when its phase is not controlled from outside, or it is left
   *pending* for an external controller (the RL env);
5. metrics are recorded.

The autopilot is the paper's analytic routing: empty CAVs take the next hop of the shortest
path under the AoI-weighted travel time (β = ``routing.beta``), loaded CAVs under β = 0. The
:class:`~carshare_env.core.planner.Planner` (``sim.planner``) makes these decisions and holds
their per-tick route cache; the simulator hands it the clock and the CAVs' state, and applies
what it decides.

Randomness: ``reset(seed)`` splits one ``SeedSequence`` into independent generators for
traffic, demand, sensing and the fleet's start, so two policies run on the same seed see the
same background traffic draws. A fifth child, appended after those four (which so stay as
they were), draws the episode's disruptions (:mod:`~carshare_env.core.disruptions`).
"""

from __future__ import annotations

import math

import numpy as np

from carshare_env.config import CarShareConfig, ConfigError, check_seed, load_config, validated
from carshare_env.core import kernels, limits, routing_kernels, snapshot
from carshare_env.core.backends import make_traffic
from carshare_env.core.demand import ScriptedTrips, make_task_source
from carshare_env.core.disruptions import Disruptions
from carshare_env.core.fleet import DWELL, IDLE, TO_DROPOFF, TO_PICKUP, Fleet, TaskLog
from carshare_env.core.maps import build_network
from carshare_env.core.metrics import Metrics, StepEvents, phase_summary, record_tick
from carshare_env.core.network import RoadNetwork
from carshare_env.core.planner import Planner
from carshare_env.core.routing import Router
from carshare_env.core.service import Service
from carshare_env.core.traffic import Traffic
from carshare_env.core.twin import DigitalTwin

SUBSYSTEMS = ("traffic", "demand", "sensing", "fleet")


class Simulator:
    """Road network + background traffic + CAV fleet + digital twin, free of RL libraries.

    ``controlled_phases`` lists the CAV phases (``TO_PICKUP``, ``TO_DROPOFF``) whose route
    choices are left pending for an external controller; all others follow the autopilot.

    The engine is chosen once, here, from config ``simulator.kernels``
    (:func:`~carshare_env.core.jit.choose`): ``kernels`` is ``"numba"`` or ``"numpy"`` and
    ``kernels_reason`` says why the compiled path is off (None when it is on). The traffic,
    the twin, the router and the observation builder follow it.
    """

    #: the state a snapshot copies and writes back (:mod:`~carshare_env.core.snapshot`):
    #: the clock, the generators, the CAVs' counters and accumulators
    state_fields = (
        "_n_ticks",
        "t",
        "rngs",
        "idle_next_decision_s",
        "idle_target",
        "odometer_m",
        "empty_m",
        "info_gain_acc",
        "pickups_acc",
        "dropoffs_acc",
        "cav_tasks",
        "_ticks",
    )
    #: the subsystems, each copied by its own declaration (``None`` when absent)
    part_fields = (
        "traffic",
        "twin",
        "disruptions",
        "tasks_source",
        "planner",
        "service",
        "fleet",
        "task_log",
        "metrics",
    )
    #: built from the config and network, or set by the env that drives it: a restore keeps
    #: the target's own
    static_fields = (
        "cfg",
        "net",
        "n_cavs",
        "dt",
        "horizon_s",
        "_meso",
        "_outages",
        "phase_names",
        "_start_nodes",
        "compiled_loop",
        "controlled_phases",
        "_controlled_phase",
        "controlled_cavs",
        "kernels",
        "kernels_reason",
        "_compiled",
        "router",
        "_phase_starts",
        "_record_buf",
        "_loop_inputs",
    )

    def __init__(
        self,
        config: CarShareConfig | str | None = None,
        network: RoadNetwork | None = None,
        controlled_phases: tuple[int, ...] = (),
        controlled_cavs: np.ndarray | None = None,
    ) -> None:
        # a config object is validated again: one changed by model_copy(update=...) is not trusted
        cfg = (
            validated(config)
            if isinstance(config, CarShareConfig)
            else load_config("paper_campus" if config is None else config)
        )
        self.cfg = cfg
        self.net = network if network is not None else build_network(cfg.network, cfg.env.max_slots)
        limits.check_limits(cfg, self.net)
        self.n_cavs = cfg.fleet.n_cavs
        self.dt = cfg.traffic.dt_s
        self.horizon_s = cfg.horizon_s
        self.controlled_phases = tuple(controlled_phases)
        self._controlled_phase = np.isin(np.arange(4), self.controlled_phases)  # (phases,) lookup
        # (C,) bool: whose decisions an external controller takes (default: every CAV)
        self.controlled_cavs = (
            np.ones(cfg.fleet.n_cavs, bool)
            if controlled_cavs is None
            else np.asarray(controlled_cavs, bool)
        )
        # the engine, chosen here once (config simulator.kernels, see core/jit.py): "numba" or
        # "numpy", and why the compiled path is off when it is
        try:
            self.kernels, self.kernels_reason = kernels.choose(cfg.simulator.kernels)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        compiled = self.kernels == "numba"
        self._compiled = compiled
        self.router = Router(self.net, compiled=compiled)
        self.traffic = make_traffic(cfg.traffic, self.net, self.n_cavs, compiled=compiled)
        self._meso = (
            type(self.traffic) is Traffic
        )  # the compiled loops know the mesoscopic model only
        self.twin = DigitalTwin(cfg.sensing, self.net, cfg.traffic.v_min_mps, compiled=compiled)
        # disruptions drawn per episode (config 'disruptions'): schedule entries the traffic reads
        self.disruptions = Disruptions(
            cfg, self.net, self.traffic.schedule.static_breakpoints, self.twin.rsu_covered
        )
        self.traffic.schedule.attach_drawn(self.disruptions)
        self._outages = self.disruptions.max_outages > 0
        self.tasks_source = make_task_source(cfg.demand, self.net)
        self.phase_names = self.traffic.schedule.phase_names
        self._phase_starts = self.traffic.schedule.phase_starts.astype(np.float64)
        self._record_buf = np.empty(max(1, self.net.num_edges))  # scratch of the compiled record
        # the route decisions (autopilot, slot costs) and their per-tick cache
        self.planner = Planner(
            self.net,
            self.router,
            self.twin,
            beta=cfg.routing.beta,
            dt=self.dt,
            span_s=self.horizon_s + cfg.traffic.warmup_s,
            patrol=cfg.demand.idle_policy == "aoi_patrol",
            compiled=compiled,
        )
        # the compiled loop's static inputs (kernels.INPUTS), built once of its owners' tuples
        self._loop_inputs = (
            (
                self.traffic.tick_inputs,
                self.twin.sensing_inputs,
                self.planner.compiled_inputs,
                (  # kernels.PARAMS
                    float(cfg.demand.idle_decision_interval_s),
                    float(cfg.fleet.dwell_s),
                    self._phase_starts,
                    self._controlled_phase,
                    self.controlled_cavs,
                ),
            )
            if self._meso
            else None
        )
        self.service = Service(self) if cfg.demand.mode == "on_demand" else None
        self._start_nodes = None
        if cfg.fleet.start_nodes is not None:
            try:
                self._start_nodes = np.array(
                    [self.net.node_index(x) for x in cfg.fleet.start_nodes]
                )
            except ConfigError as exc:
                raise ConfigError(f"fleet.start_nodes: {exc}") from None
        limits.check_fleet_fits(
            cfg,
            self.net,
            self._start_nodes,
            None if isinstance(self.tasks_source, ScriptedTrips) else self._start_pool(),
        )
        self._n_ticks = int(np.ceil(self.horizon_s / self.dt - 1e-9))
        self.t = 0.0
        self.compiled_loop = (
            True  # False: tick by tick in Python (same results; for probes of tick())
        )
        self.reset(0)

    # ------------------------------------------------------------------ reset
    def reset(self, seed: int | np.random.SeedSequence | None = None) -> None:
        if not isinstance(seed, np.random.SeedSequence):
            seed = check_seed(seed)
        ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        # the disruptions' child comes last, so the subsystems' draws are those of spawn(4)
        *children, drawn_ss = ss.spawn(len(SUBSYSTEMS) + 1)
        rngs = dict(zip(SUBSYSTEMS, (np.random.default_rng(s) for s in children)))
        self.rngs = rngs
        self.planner.clear()
        c = self.n_cavs
        self.disruptions.draw(drawn_ss)
        self.traffic.reset(rngs["traffic"])
        self.twin.reset(rngs["sensing"])
        self.tasks_source.reset(rngs["demand"])
        if self.service is not None:
            self.service.reset(rngs["demand"])
        self.idle_next_decision_s = np.zeros(
            c
        )  # [s] an idle CAV waiting at a node decides again then
        self.idle_target = np.full(c, -1, np.int64)  # aoi_patrol: node an idle CAV drives to
        self.odometer_m = np.zeros(c)  # [m] distance driven this episode
        self.empty_m = np.zeros(c)  # [m] of it without a passenger (idle or to a pickup)
        self.fleet = Fleet.empty(c)
        self.task_log = TaskLog()
        self.metrics = Metrics.empty(self._n_ticks + 1)
        self.info_gain_acc = np.zeros(c)  # [s] AoI reset by each CAV since last read
        self.pickups_acc = np.zeros(c, np.int64)
        self.dropoffs_acc = np.zeros(c, np.int64)
        self.cav_tasks = np.zeros(c, np.int64)  # tasks completed per CAV this episode
        # warm-up: background traffic only, from -warmup_s to 0
        warm = self.cfg.traffic.warmup_s
        self.t = -warm if warm > 0 else 0.0
        self.traffic.apply_schedule(0.0)
        n_warm = 0  # the ticks of the loop `while t < 0: tick; t = min(0, t + dt)`
        while self.t < -1e-9:
            n_warm += 1
            self.t = min(0.0, self.t + self.dt)
        self.traffic.ticks(n_warm, np.full(c, -1, np.int64), np.zeros(c, bool))
        self.t = 0.0
        self._ticks = 0
        self._apply_outages()
        self._place_cavs(rngs["fleet"])
        self.twin.sense(0.0, self.sensor_counts(), self.cav_edge, self.cav_xy())
        self._start_tasks()
        self._handle_nodes(np.arange(c))
        self._record_tick()

    def _place_cavs(self, rng: np.random.Generator) -> None:
        net, veh, c = self.net, self.traffic.veh, self.n_cavs
        if self._start_nodes is not None:
            nodes = self._start_nodes
        elif isinstance(self.tasks_source, ScriptedTrips):
            nodes = np.array([self._scripted_start(i, rng) for i in range(c)])
        else:
            pool = self._start_pool()
            nodes = rng.choice(pool, size=c, replace=len(pool) < c)
        counts = self.traffic.count()
        cavs_in = np.zeros(net.num_edges, np.int64)  # CAVs placed so far per edge
        for i, node in enumerate(nodes):
            ins = net.in_edges[net.in_ptr[node] : net.in_ptr[node + 1]]
            if self._start_nodes is None and not (cavs_in[ins] < self.traffic.capacity[ins]).any():
                # a node drawn again whose edges CAVs fill: the nearest pool node in index order
                # with room
                # (fits: check_fleet_fits bounds n_cavs by the pool's capacity)
                pool = np.unique(self._start_pool())
                ok = [
                    v
                    for v in pool
                    if (
                        cavs_in[net.in_edges[net.in_ptr[v] : net.in_ptr[v + 1]]]
                        < self.traffic.capacity[net.in_edges[net.in_ptr[v] : net.in_ptr[v + 1]]]
                    ).any()
                ]
                node = ok[int(np.searchsorted(ok, node)) % len(ok)]
                ins = net.in_edges[net.in_ptr[node] : net.in_ptr[node + 1]]
            room = ins[
                (counts[ins] < self.traffic.capacity[ins])
                & (cavs_in[ins] < self.traffic.capacity[ins])
            ]
            if not len(room):
                room = ins[
                    cavs_in[ins] < self.traffic.capacity[ins]
                ]  # full of background: one gives way
                room = room if len(room) else ins
            e = int(rng.choice(room if len(room) else ins))
            if counts[e] >= self.traffic.capacity[e]:
                bg = np.flatnonzero(veh.active & (veh.edge == e))
                bg = bg[bg >= c]
                if len(bg):
                    self.traffic.relocate(int(bg[0]))
            veh.edge[i], veh.pos_m[i], veh.wait_s[i], veh.active[i] = e, net.length_m[e], 0.0, True
            counts[e] += 1
            cavs_in[e] += 1
        self.traffic.counts = self.traffic.count()

    def _start_pool(self) -> np.ndarray:
        """Nodes a CAV's start is drawn from: the pickup nodes (default: every node)."""
        return np.asarray(getattr(self.tasks_source, "pickups", np.arange(self.net.num_nodes)))

    def _scripted_start(self, cav: int, rng: np.random.Generator) -> int:
        trip = self.tasks_source.first_trip(cav)
        if trip is not None:
            return trip.pickup
        return int(rng.integers(self.net.num_nodes))

    def _start_tasks(self) -> None:
        for i in range(self.n_cavs):
            self._next_task(i, self.cav_node(i))

    def sensor_counts(self) -> np.ndarray:
        """(E,) vehicles per edge as the sensors count them: the true counts (meso), or the
        detected positions mapped onto edges by the twin (micro, as the paper does)."""
        if self.cfg.traffic.backend == "micro":
            return self.twin.counts_from_positions(*self.traffic.detections())
        return self.traffic.counts

    # ------------------------------------------------------------------ CAV geometry
    @property
    def cav_edge(self) -> np.ndarray:
        return self.traffic.veh.edge[: self.n_cavs]

    def cav_at_node(self) -> np.ndarray:
        """(C,) bool: the CAV stands at the end of its edge (at an intersection)."""
        veh = self.traffic.veh
        c = self.n_cavs
        return veh.pos_m[:c] >= self.net.length_m[veh.edge[:c]]

    def cav_node(self, i: int) -> int:
        return int(self.net.edge_dst[self.traffic.veh.edge[i]])

    def cav_xy(self) -> np.ndarray:
        """(C, 2) positions [m]."""
        net, veh, c = self.net, self.traffic.veh, self.n_cavs
        e = veh.edge[:c]
        frac = (veh.pos_m[:c] / net.length_m[e])[:, None]
        a, b = net.node_xy[net.edge_src[e]], net.node_xy[net.edge_dst[e]]
        return a + frac * (b - a)

    # ------------------------------------------------------------------ tasks
    def _next_task(self, i: int, node: int) -> None:
        f, t = self.fleet, self.t
        trip = self.tasks_source.next_task(i, node, t)
        if trip is None:
            f.set_phase(i, IDLE, t)
            f.pickup[i] = f.dropoff[i] = -1
            return
        f.pickup[i], f.dropoff[i] = trip.pickup, trip.dropoff
        f.task_start_s[i], f.task_pickup_s[i] = t, np.nan
        if trip.start_loaded:
            f.task_pickup_s[i] = t
            f.set_phase(i, TO_DROPOFF, t)
        else:
            f.set_phase(i, TO_PICKUP, t)

    def start_task(self, i: int, pickup: int, dropoff: int) -> None:
        """Send CAV ``i`` (idle, or re-assigned) to a new pickup; the task starts now."""
        f, t = self.fleet, self.t
        f.pickup[i], f.dropoff[i] = pickup, dropoff
        f.task_start_s[i], f.task_pickup_s[i] = t, np.nan
        f.set_phase(i, TO_PICKUP, t)
        f.pending[i] = False
        self.idle_target[i] = -1

    def _handle_nodes(self, cavs: np.ndarray) -> None:
        """Task events and next-edge needs of CAVs standing at a node."""
        f, t = self.fleet, self.t
        at_node = self.cav_at_node()
        for i in cavs:
            if not at_node[i] or f.next_edge[i] >= 0:
                continue
            node = self.cav_node(i)
            for _ in range(4):  # a chain of events at one node: drop-off, next pickup here, ...
                ph = f.phase[i]
                if ph == IDLE:
                    if self.service is not None:
                        break  # on demand: a task comes from the dispatcher
                    self._next_task(i, node)
                    if f.phase[i] == IDLE:
                        break
                elif ph == TO_PICKUP and node == f.pickup[i]:
                    f.task_pickup_s[i] = t
                    f.dwell_until_s[i] = t + self.cfg.fleet.dwell_s
                    f.set_phase(i, DWELL, t)
                    self.pickups_acc[i] += 1
                    if self.service is not None:
                        self.service.on_pickup(i)
                elif ph == DWELL and t >= f.dwell_until_s[i] - 1e-9:
                    f.set_phase(i, TO_DROPOFF, t)
                elif ph == TO_DROPOFF and node == f.dropoff[i]:
                    self.task_log.add(
                        int(i),
                        int(f.pickup[i]),
                        int(f.dropoff[i]),
                        float(f.task_start_s[i]),
                        float(f.task_pickup_s[i]),
                        t,
                        self.traffic.schedule.phase_index(t),
                    )
                    self.dropoffs_acc[i] += 1
                    self.cav_tasks[i] += 1
                    if self.service is not None:
                        self.service.on_dropoff(i)
                        f.set_phase(i, IDLE, t)
                        f.pickup[i] = f.dropoff[i] = -1
                        self.idle_next_decision_s[i] = t
                    else:
                        self._next_task(i, node)
                else:
                    break
            f.pending[i] = f.phase[i] in (TO_PICKUP, TO_DROPOFF) or (
                f.phase[i] == IDLE
                and self.service is not None
                and t >= self.idle_next_decision_s[i] - 1e-9
            )
        self._resolve_pending()

    def legal_exits(self, cavs: np.ndarray) -> np.ndarray:
        """(m, S) legal exits of the CAVs' nodes (slot order, -1 padded; no U-turn but at dead
        ends)."""
        return self.router.legal_by_edge[self.cav_edge[cavs]]

    def _resolve_pending(self) -> None:
        f = self.fleet
        pend = np.flatnonzero(f.pending)
        if not len(pend):
            return
        legal = self.legal_exits(pend)
        n_legal = (legal >= 0).sum(1)
        forced = (n_legal == 1) & (f.phase[pend] != IDLE)  # an idle CAV may also stay
        if forced.any():
            rows = pend[forced]
            f.next_edge[rows] = legal[forced].max(1)
            f.pending[rows] = False
        auto = ~forced & ~(self._controlled_phase[f.phase[pend]] & self.controlled_cavs[pend])
        if auto.any():
            self._apply_autopilot(pend[auto])

    def _apply_autopilot(self, rows: np.ndarray) -> None:
        f = self.fleet
        f.next_edge[rows] = self.autopilot(rows)
        f.pending[rows] = False
        staying = rows[f.next_edge[rows] < 0]
        self.idle_next_decision_s[staying] = self.t + self.cfg.demand.idle_decision_interval_s

    # ------------------------------------------------------------------ decisions
    # The planner decides (carshare_env.core.planner); these read it for CAVs by index, at
    # the simulator's clock.
    def route_weights(self, beta: float) -> np.ndarray:
        """(E,) the twin's AoI-weighted travel time for this β, now (:meth:`Planner.route_weights`,
        cached per tick)."""
        return self.planner.route_weights(self.t, beta)

    def cost_rows(
        self, beta: float, targets: np.ndarray, need: np.ndarray | None = None
    ) -> np.ndarray:
        """(len(targets), N) cost [s] from every node to each target under β, now
        (:meth:`Planner.cost_rows`: cached per tick, read-only; with ``need`` exact only there)."""
        return self.planner.cost_rows(self.t, beta, targets, need)

    def slot_costs(
        self, cavs: np.ndarray, beta: float, targets: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(m, S) cost-to-target [s] via each legal exit slot of the CAVs ``cavs`` (inf where
        illegal) and the exits; targets default to the CAVs' own (:meth:`Planner.slot_costs`)."""
        cavs = np.asarray(cavs, dtype=np.int64)
        targets = self.fleet.target()[cavs] if targets is None else targets
        return self.planner.slot_costs(self.t, self.cav_edge[cavs], targets, beta)

    def decision_costs(
        self, cavs: np.ndarray, n_slots: int, targets: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(m, n_slots) cost-to-target [s] via each exit slot of the CAVs ``cavs`` (at a node)
        under β = 0 and under β = ``routing.beta``; ``inf`` where a slot is illegal and for a
        CAV without a target (:meth:`Planner.decision_costs`). ``targets`` (m,) default to the
        CAVs' own (``fleet.target()[cavs]``)."""
        cavs = np.asarray(cavs, dtype=np.int64)
        targets = self.fleet.target()[cavs] if targets is None else targets
        return self.planner.decision_costs(self.t, self.cav_edge[cavs], targets, n_slots)

    def autopilot(self, cavs: np.ndarray) -> np.ndarray:
        """The analytic next hop for each CAV at a node: β = routing.beta when empty, 0 when
        loaded (:meth:`Planner.autopilot`); an idle CAV under 'stay' gets -1. A patrolling
        CAV's target is kept in :attr:`idle_target`."""
        cavs = np.asarray(cavs, dtype=np.int64)
        f = self.fleet
        hops, patrol_to = self.planner.autopilot(
            self.t, self.cav_edge[cavs], f.phase[cavs], f.target()[cavs], self.idle_target[cavs]
        )
        self.idle_target[cavs] = patrol_to
        return hops

    def pending_decisions(self) -> np.ndarray:
        """CAVs waiting for an external route choice."""
        return self.fleet.pending.nonzero()[0]  # np.flatnonzero, without its Python layer

    def set_next_edges(self, cavs, edges, check: bool = True) -> None:
        """Give CAVs standing at a node their next edge (must be a legal exit; ``check=False``
        skips the test for callers that picked ``edges`` from :meth:`legal_exits` themselves)."""
        cavs = np.atleast_1d(np.asarray(cavs, dtype=np.int64))
        edges = np.atleast_1d(np.asarray(edges, dtype=np.int64))
        flat = cavs.ravel().tolist()  # plain ints: cheaper than two numpy reductions per step
        if flat and (min(flat) < 0 or max(flat) >= self.n_cavs):
            raise ValueError(
                f"set_next_edges: CAV indices must be in [0, {self.n_cavs}), got {cavs.tolist()}"
            )
        if len(cavs) != len(edges):
            raise ValueError(f"set_next_edges: {len(cavs)} CAVs but {len(edges)} edges")
        if not check:
            self.fleet.next_edge[cavs] = edges
            self.fleet.pending[cavs] = False
            return
        legal = self.legal_exits(cavs)
        ok = (legal == edges[:, None]).any(1) & (edges >= 0)
        if not ok.all():
            i = int(np.flatnonzero(~ok)[0])
            raise ValueError(
                f"edge {int(edges[i])} is not a legal exit for CAV {int(cavs[i])} at node"
                f" '{self.net.node_ids[self.cav_node(int(cavs[i]))]}'"
            )
        self.fleet.next_edge[cavs] = edges
        self.fleet.pending[cavs] = False

    # ------------------------------------------------------------------ time
    @property
    def done(self) -> bool:
        return self.t >= self.horizon_s - 1e-9

    def tick(self) -> None:
        """Advance one ``dt`` (see the module docstring for the order)."""
        f = self.fleet
        if f.pending.any():
            # an external controller did not decide: the autopilot does
            self._apply_autopilot(np.flatnonzero(f.pending))
        self._apply_schedule()
        veh, c = self.traffic.veh, self.n_cavs
        veh.wait_s[:c][f.next_edge < 0] = 0.0  # waiting for a decision is not being stuck
        e0, p0 = veh.edge[:c].copy(), veh.pos_m[:c].copy()
        empty = (f.phase == IDLE) | (f.phase == TO_PICKUP)
        entered = self.traffic.tick(f.next_edge, f.phase != DWELL)
        f.next_edge[entered] = -1
        moved = np.where(entered, self.net.length_m[e0] - p0 + veh.pos_m[:c], veh.pos_m[:c] - p0)
        self.odometer_m += moved
        self.empty_m += np.where(empty, moved, 0.0)
        self.idle_next_decision_s[entered & (f.phase == IDLE)] = (
            0.0  # a driving idle CAV decides at the next node
        )
        self._ticks += 1
        self.t = self._ticks * self.dt  # no float drift over long episodes
        gain = self.twin.sense(self.t, self.sensor_counts(), self.cav_edge, self.cav_xy())
        self.info_gain_acc += gain
        if self.service is not None:
            self.service.tick()
        arrived = np.flatnonzero((f.next_edge < 0) & self.cav_at_node())
        if len(arrived):
            self._handle_nodes(arrived)
        self._record_tick()

    def run_until_decision(self, max_duration_s: float = np.inf) -> float:
        """Tick until some CAV waits for an external decision, ``max_duration_s`` passed, or
        the horizon; returns the simulated time advanced [s]."""
        max_duration_s = _time_arg("max_duration_s", max_duration_s, allow_inf=True)
        t0 = self.t
        while not self.done:
            # never past max_duration_s: stop when one more tick would exceed it (one tick at least)
            if self.fused:
                self._advance(t0, max_duration_s + 1e-9, self.horizon_s - 1e-9)
            else:
                self.tick()
            if len(self.pending_decisions()) or self.t - t0 + self.dt > max_duration_s + 1e-9:
                break
        return self.t - t0

    def run(self, until_s: float | None = None) -> None:
        """Run under the autopilot until ``until_s`` (default: the horizon)."""
        end = self.horizon_s if until_s is None else _time_arg("until_s", until_s)
        while self.t < end - 1e-9:
            if self.fused:
                self._advance(self.t, np.inf, end - 1e-9)
            else:
                self.tick()

    # ------------------------------------------------------------------ compiled fast path
    @property
    def fused(self) -> bool:
        """Whether ticks run in the compiled loop (:func:`kernels.advance`): the numba engine
        (:attr:`kernels`), the mesoscopic backend, and no per-tick Python subsystem (on-demand
        service, detection misses or delays)."""
        return (
            self._compiled
            and self.compiled_loop
            and self._meso
            and self.service is None
            and self.twin.compiled
        )

    def _totals(self) -> tuple:
        """The per-CAV totals and step accumulators for the compiled code
        (:data:`kernels.TOTALS`), built per call: a reset or a restore puts new arrays in place
        of the old."""
        return (
            self.odometer_m,
            self.empty_m,
            self.idle_next_decision_s,
            self.info_gain_acc,
            self.pickups_acc,
        )

    def _advance(self, t0: float, max_after_s: float, stop_at_s: float) -> None:
        """Ticks in the compiled loop (the order of :meth:`tick`) until the caller's loop test
        holds (clock ``t`` after a tick: ``t - t0 + dt > max_after_s`` or ``t >= stop_at_s``),
        a node event needs Python, or the schedule changes."""
        f = self.fleet
        tr, tw, net, m = self.traffic, self.twin, self.net, self.metrics
        rows = self.pending_decisions()
        if len(rows):  # undecided by the controller: the autopilot, compiled where it can
            if self.planner.auto_beta >= 0 and routing_kernels.autopilot_in_loop(
                rows,
                self.t,
                self.planner.compiled_inputs,
                tw.loop_state(),
                f.loop_state(),
                tr.veh.edge,
                self.idle_next_decision_s,
                float(self.cfg.demand.idle_decision_interval_s),
            ):
                f.pending[rows] = False
            else:
                self._apply_autopilot(rows)
        if max(f.next_edge.tolist()) >= net.num_edges:  # the compiled loop indexes unchecked
            raise ValueError(
                f"fleet.next_edge holds an edge >= {net.num_edges}; use set_next_edges()"
            )
        self._apply_schedule()
        bp = tr.schedule.breakpoints
        nxt = tr.segment  # the next breakpoint's index
        no_start_s = float(bp[nxt]) if nxt < len(bp) else math.inf
        # room for every tick up to the stop time (the loop also stops when the arrays are full)
        until = min(stop_at_s, no_start_s, self.t + max_after_s)
        ahead = (until - self.t) / self.dt + 2 if until < math.inf else 1
        if m.n + ahead > len(m.time_s):
            m.reserve(int(min(max(1, ahead), 4096)))
        done, why, teleports, tr.counts, tr.speed_mps = kernels.advance(
            (self._ticks, self.dt, t0, max_after_s, stop_at_s, no_start_s),
            self._loop_inputs,
            tr.rng,
            tr.loop_state(),
            f.loop_state(),
            self._totals(),
            tw.loop_state(),
            m.loop_state(len(self.task_log)),
        )
        tr.teleports += teleports
        self._ticks += done
        self.t = self._ticks * self.dt
        if why == kernels.ARRIVED:
            m.n += done - 1
            self._handle_nodes(((f.next_edge < 0) & self.cav_at_node()).nonzero()[0])
            self._record_tick()
        else:
            m.n += done

    # ------------------------------------------------------------------ schedule
    def _apply_schedule(self) -> None:
        """The traffic schedule at the current time, and RSU outages when a segment begins."""
        tr = self.traffic
        seg = tr.segment
        tr.apply_schedule(self.t)
        if self._outages and tr.segment != seg:
            self._apply_outages()

    def _apply_outages(self) -> None:
        if self._outages:
            self.twin.set_rsus_down(self.disruptions.rsus_down(self.t))

    def disruptions_table(self) -> list[dict]:
        """The disruptions drawn for this episode (see :meth:`Disruptions.table`)."""
        return self.disruptions.table()

    # ------------------------------------------------------------------ snapshots
    def state_dict(self) -> dict:
        """A copy of everything a tick may change (traffic, twin, fleet, demand, RNG states,
        clock, metrics); it pickles. See :mod:`carshare_env.core.snapshot`. ``ValueError`` on
        the ``micro`` traffic backend, whose highway-env vehicles a snapshot does not copy."""
        self._check_snapshot_backend()
        return snapshot.capture(self)

    def load_state_dict(self, state: dict) -> None:
        """Restore a :meth:`state_dict` taken from a simulator of the same config; the future
        then replays exactly. ``ValueError`` if it does not fit (other config or network)."""
        self._check_snapshot_backend()
        snapshot.restore(self, state)

    def _check_snapshot_backend(self) -> None:
        if not self._meso:
            raise ValueError(
                f"state snapshots need traffic.backend 'meso' (this simulator runs"
                f" {self.cfg.traffic.backend!r}, whose highway-env vehicles a snapshot does not"
                " copy)"
            )

    # ------------------------------------------------------------------ events
    def take_step_events(self, first_record: int) -> StepEvents:
        """The fleet's events since the last call (or the reset), and the integral of the
        spatial mean AoI over the metrics records from ``first_record`` on; the event
        counters start again from zero. Events of :meth:`reset` (a scripted CAV that starts
        at its pickup) so belong to the first stretch, not lost."""
        m = self.metrics
        events = StepEvents(
            pickups=self.pickups_acc.copy(),
            dropoffs=self.dropoffs_acc.copy(),
            info_gain_s=self.info_gain_acc.copy(),
            aoi_integral_s2=float(m.mean_aoi_s[first_record : m.n].sum() * self.dt),
        )
        self.info_gain_acc[:] = 0.0
        self.pickups_acc[:] = 0
        self.dropoffs_acc[:] = 0
        return events

    # ------------------------------------------------------------------ metrics
    def _record_tick(self) -> None:
        t, m = self.t, self.metrics
        if self._compiled and self._meso:  # the same arithmetic, compiled
            m.reserve(1)
            record_tick(
                m.n,
                float(t),
                self._phase_starts,
                self.twin.loop_state(),
                self.twin.sensing_inputs,
                self.traffic.counts,
                m.loop_state(len(self.task_log)),
                self._record_buf,
            )
            m.n += 1
            return
        k_true = self.traffic.density()
        m.append(
            t,
            self.traffic.schedule.phase_index(t),
            self.twin.mean_aoi(t),
            self.twin.error(k_true),
            len(self.task_log),
        )

    def summary(self) -> dict:
        """The paper's metrics per traffic phase: tasks/min and peak spatial mean AoI."""
        sched = self.traffic.schedule
        out = {
            "phases": phase_summary(
                self.metrics,
                self.task_log.table()["phase"],
                sched.phase_starts,
                sched.phase_names,
                self.horizon_s,
                self.t,
            ),
            "total_tasks": int(len(self.task_log)),
            "sim_time_s": float(self.t),
            "empty_km": float(self.empty_m.sum() / 1000.0),
            "total_km": float(self.odometer_m.sum() / 1000.0),
        }
        if self.service is not None:
            out["service"] = self.service.metrics()
        return out


def _time_arg(name: str, value: object, allow_inf: bool = False) -> float:
    """A time [s] given to the run methods: a real number (not a bool or a string), not NaN."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(
        value, (int, float, np.integer, np.floating)
    ):
        raise ValueError(
            f"{name} must be a number of seconds, got {type(value).__name__} {value!r}"
        )
    if value != value or (not allow_inf and not math.isfinite(value)):
        raise ValueError(
            f"{name} must be {'a number, not NaN' if allow_inf else 'finite'}, got {value!r}"
        )
    return float(value)
