"""Microscopic traffic: highway-env IDM vehicles on the same road graph.

Chosen by ``traffic.backend: micro``.

Same public interface as the mesoscopic :class:`~carshare_env.core.traffic.Traffic` (the
simulator, the env and the evaluator do not know which one runs): the struct-of-arrays
``veh`` (rows ``0 … n_cavs-1`` are the CAVs), ``counts``, ``count()``, ``capacity``,
``density()``, ``speeds()``, ``speed_mps``, ``schedule``, ``teleports``, ``reset(rng)``,
``apply_schedule(t)``, ``tick(cav_next_edge, cav_moving)``, ``relocate(r)``, ``segment``. It adds
:meth:`MicroTraffic.detections`: the vehicles' positions and headings, from which the twin
estimates densities (as the paper does) instead of reading the true counts.

Model (one tick of ``dt_s``, integrated in ``round(dt_s / micro.step_s)`` steps of ~0.2 s)
-------------------------------------------------------------------------------------
- Every vehicle is a highway-env ``IDMVehicle`` (IDM car-following, MOBIL lane changes on
  multi-lane edges, highway-env's steering controller and kinematics) on one lane per edge
  and lane (:mod:`carshare_env.core.micro_road`). Its leader is the next vehicle ahead on its
  lane, or, near the end of the edge, the rearmost vehicle on the edge it enters next. The
  IDM jam distance (centre to centre) is ``1 / k_max``, so a standing queue has the map's jam
  density. Speeds are capped by the lane's speed limit, the edge's free speed (times an
  incident's ``speed_factor``). Collisions are off.
- At the end of its edge a vehicle enters the edge it was given: a CAV the one its policy
  chose; a background vehicle one drawn from this backend's own traffic generator when it
  entered the edge (one hop ahead, like AWSIM's RandomTrafficSimulator), by turn weight, no
  U-turn but at a dead end, among exits not full (by the same capacity as the mesoscopic
  model), drawn again while it waits. It enters the lane of that edge with the longest free
  stretch from its start, if that stretch is at least the jam distance and the edge is not
  full (the mesoscopic capacity); otherwise it stops at the end of its edge (spillback).
  Who enters first when several wait is drawn at random. At most the lead vehicle of a lane
  crosses. A vehicle waiting at the end longer than
  ``max_wait_s`` is teleported (background) or pushes the nearest background vehicle off its
  target edge (CAV), as in the mesoscopic model.
- A CAV that holds still (dwelling, or waiting at a node without a next edge) is parked at
  the kerb: it does not block the lane.
- An incident's ``jam_fraction`` queue is that many stopped vehicles, spread along the edge
  at the kerb (right of the outer lane): sensors detect them and they take capacity, as in
  the mesoscopic model, but they are not IDM vehicles and do not block a lane. The lanes'
  speed limit on that edge drops to the Greenshields speed of the queue's density (times the
  incident's ``speed_factor``), and the vehicles passing follow each other by IDM under it.
  (Queues that block lanes lock the road; a queue that circulates on the edge packs at its
  start and blocks entry: both make an incident a closure, which is not what the scenarios
  describe.)
  A ``capacity_factor`` closes lanes: ``max(1, round(lanes · capacity_factor))`` stay open;
  nobody enters or changes into a closed lane.
- Volume changes and placements draw edges by free capacity and a uniform position, as the
  mesoscopic model; new vehicles start at rest.

Randomness: only the traffic generator passed to :meth:`reset` (highway-env's own
``np_random`` is seeded from it and not drawn from), so an episode is a function of its seed.
"""

from __future__ import annotations

import importlib

import numpy as np

from carshare_env.config import ConfigError, TrafficConfig
from carshare_env.core.network import RoadNetwork
from carshare_env.core.traffic import BackgroundPopulation, Schedule, TurnTable, Vehicles
from carshare_env.core.travel_time import greenshields_speed


def _import_road():
    try:
        micro_road = importlib.import_module("carshare_env.core.micro_road")
    except ImportError as exc:  # highway-env missing or broken
        raise ConfigError(
            "traffic.backend: 'micro' needs highway-env (pip install 'carshare-env[micro]'); "
            f"importing it failed: {exc}"
        ) from None
    return micro_road


KERB_M = 1.0  # [m] an incident's stopped vehicles stand this far right of the outer lane


class MicroTraffic(BackgroundPopulation):
    """Moves every vehicle one tick with highway-env; knows nothing about tasks, twins or RL."""

    def __init__(self, cfg: TrafficConfig, net: RoadNetwork, n_cavs: int) -> None:
        self._mr = _import_road()
        self.cfg, self.net, self.n_cavs = cfg, net, n_cavs
        self.schedule = Schedule(cfg, net)
        tw = cfg.turn_weights
        self.turns = TurnTable.build(net, tw.straight, tw.left, tw.right)
        self.n_sub = max(1, int(round(cfg.dt_s / cfg.micro.step_s)))
        self.step_s = cfg.dt_s / self.n_sub  # [s] integration step
        self.jam_spacing_m = (
            1.0 / net.k_max_vpm
        )  # (E,) [m] IDM standstill distance, centre to centre
        d = net.node_xy[net.edge_dst] - net.node_xy[net.edge_src]
        norm = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12)
        self._dir = d / norm[:, None]  # (E, 2) unit direction of each edge on the map
        self._left = np.stack([-self._dir[:, 1], self._dir[:, 0]], axis=1)  # (E, 2)
        self._heading = np.arctan2(d[:, 1], d[:, 0])  # (E,) [rad] direction angle (x axis = 0)
        self._len = net.length_m.tolist()
        self.reset(np.random.default_rng(0))

    # ------------------------------------------------------------------ reset
    def reset(self, rng: np.random.Generator) -> None:
        """Empty road, no schedule applied yet; ``rng`` is the traffic subsystem's generator."""
        net, n_cavs = self.net, self.n_cavs
        self.rng = rng
        n_bg = self.schedule.max_vehicles
        self.veh = Vehicles.empty(n_cavs, n_bg + self.schedule.max_stalled)
        v = len(self.veh.edge)
        self._stalled = np.arange(n_cavs + n_bg, v)  # rows of the incidents' stopped queues
        self._first_stalled = n_cavs + n_bg
        self._bg = np.arange(n_cavs, n_cavs + n_bg)
        self.speed_factor = np.ones(net.num_edges)
        self.capacity_factor = np.ones(net.num_edges)
        self.lanes_eff = net.lanes.copy()
        self.capacity = net.capacity.copy()
        self.open_lanes = net.lanes.astype(np.int64)  # (E,) lanes 0 … open-1 are open
        self._segment = -1
        self.counts = np.zeros(net.num_edges, dtype=np.int64)
        self.speed_mps = net.speed_mps.copy()
        self.speed_limit_mps = net.speed_mps.copy()  # (E,) [m/s] the lanes' speed limit now
        self.teleports = 0
        self.road = self._mr.GraphRoad(net, int(rng.integers(2**31 - 1)))
        self._hv: list = [None] * v  # highway-env vehicle of each row (built when first placed)
        self._on_road = np.zeros(v, dtype=bool)  # row has a vehicle in the highway-env road
        self._lane_pref = np.full(v, -1, np.int64)  # lane for the next placement (-1: most room)
        # the arrays as this backend last wrote them: a difference is an outside edit to apply
        self._edge_c = self.veh.edge.copy()
        self._pos_c = self.veh.pos_m.copy()
        self._act_c = self.veh.active.copy()

    # ------------------------------------------------------------------ schedule
    def apply_schedule(self, t: float) -> None:
        seg = self.schedule.segment(t, hint=self._segment)
        if seg == self._segment:
            return
        self._segment = seg
        net = self.net
        self._apply_factors(t)
        self.open_lanes = np.maximum(1, np.round(net.lanes * self.capacity_factor)).astype(np.int64)
        self._release_cleared_queues(t)
        self.set_background_volume(self.schedule.volume(t))
        self._place_jams(t)
        # speed limits: free speed x speed_factor, and on an edge with a queue the Greenshields
        # speed of the queue's density (the queue's vehicles do not drive; the others pass them)
        queued = np.bincount(
            self.veh.edge[self._stalled[self.veh.active[self._stalled]]], minlength=net.num_edges
        )
        k_queue = queued / (net.length_m * self.lanes_eff)
        self.speed_limit_mps = greenshields_speed(
            net.speed_mps * self.speed_factor, k_queue, net.k_max_vpm, self.cfg.v_min_mps
        )
        for e in range(net.num_edges):
            limit = float(self.speed_limit_mps[e])
            for k, lane in enumerate(self.road.lanes[e]):
                lane.speed_limit = limit
                lane.forbidden = k >= self.open_lanes[e]

    # ------------------------------------------------------------------ state
    def _inserted(self, rows: np.ndarray, edges: np.ndarray) -> None:
        """A lane for each new vehicle, drawn after its place (at rest)."""
        lanes = self.open_lanes[edges]
        self._lane_pref[rows] = np.floor(self.rng.uniform(0.0, 1.0, len(rows)) * lanes).astype(
            np.int64
        )

    def speeds(self, counts: np.ndarray | None = None) -> np.ndarray:
        """(E,) [m/s] the mean speed of the vehicles on each edge now (parked CAVs excluded),
        the speed limit where nobody drives, floored at ``v_min``. ``counts`` is ignored (it is
        there for the mesoscopic signature)."""
        return self.speed_mps

    def _measure_speeds(self, moving: list) -> None:
        net = self.net
        limit = self.speed_limit_mps
        if moving:
            sp = np.array([v.speed for v in moving])
            e = np.array([v.edge for v in moving])
            n = np.bincount(e, minlength=net.num_edges)
            tot = np.bincount(e, weights=sp, minlength=net.num_edges)
            mean = np.where(n > 0, tot / np.maximum(n, 1), limit)
        else:
            mean = limit.copy()
        self.speed_mps = np.maximum(mean, self.cfg.v_min_mps)

    def detections(self) -> tuple[np.ndarray, np.ndarray]:
        """What detectors report of every vehicle on the road: positions (V, 2) [m] on the map
        and headings (V,) [rad, from the x axis]. The twin maps them onto edges."""
        self._sync()
        rows = np.flatnonzero(self.veh.active)
        e = self.veh.edge[rows]
        s = np.empty(len(rows))
        lat = np.empty(len(rows))
        dh = np.empty(len(rows))
        for i, r in enumerate(rows):
            hv = self._hv[r]
            lane = hv.lane
            si, li = lane.local_coordinates(hv.position)
            s[i] = si
            lat[i] = (
                li - (hv.lane_no + 0.5) * self._mr.LANE_WIDTH_M
            )  # from the edge's centreline (left +)
            dh[i] = hv.heading - lane.heading
        net = self.net
        a, b = net.node_xy[net.edge_src[e]], net.node_xy[net.edge_dst[e]]
        frac = np.clip(s / net.length_m[e], 0.0, 1.0)[:, None]
        xy = a + frac * (b - a) + lat[:, None] * self._left[e]
        return xy, self._heading[e] + dh

    # ------------------------------------------------------------------ placement
    def _vehicle(self, r: int, e: int, lane: int, s: float):
        hv = self._hv[r]
        if hv is None:
            hv = self._mr.GraphVehicle(
                self.road,
                int(r),
                e,
                lane,
                s,
                0.0,
                float(self.jam_spacing_m[e]),
                self.cfg.micro.lane_changes,
            )
            self._hv[r] = hv
        else:
            hv.place(e, lane, s, 0.0)
        hv.DISTANCE_WANTED = float(self.jam_spacing_m[e])
        return hv

    def _entry_lane(self, e: int, s: float) -> tuple[int, float]:
        """Open lane of edge ``e`` with the longest free stretch from ``s`` on, and that
        stretch [m]."""
        best, gap = 0, -np.inf
        for k in range(int(self.open_lanes[e])):
            rear = [v.s for v in self.road.lane_vehicles(e, k)]
            g = (min(rear) - s) if rear else np.inf
            if g > gap:
                best, gap = k, g
        return best, gap

    def _place(self, r: int) -> None:
        """(Re)build row ``r``'s vehicle from the arrays (after placements and outside edits)."""
        veh = self.veh
        e = int(veh.edge[r])
        s = float(min(veh.pos_m[r], self._len[e]))
        lane = int(self._lane_pref[r])
        queue = r >= self._first_stalled
        if queue:
            lane = self.road.n_lanes[e] - 1  # the outer lane, then to the kerb
        elif lane < 0 or lane >= self.open_lanes[e]:
            lane = self._entry_lane(e, s)[0]
        hv = self._vehicle(r, e, lane, s)
        self._lane_pref[r] = -1
        hv.next_edge = -1
        if queue:
            hv.position = hv.lane.position(s, -(self._mr.LANE_WIDTH_M / 2 + KERB_M))
        elif r >= self.n_cavs:
            hv.next_edge = int(self._draw_exits(np.array([e]), self.capacity - self.count())[0])
        self._on_road[r] = True
        self._edge_c[r], self._pos_c[r], self._act_c[r] = veh.edge[r], veh.pos_m[r], True

    def _sync(self) -> None:
        """Apply edits made to ``veh`` from outside (the simulator places CAVs; tests build states)
        or by the schedule: rows that appeared, moved or left."""
        veh = self.veh
        changed = np.flatnonzero(
            (veh.active != self._act_c)
            | (veh.active & ((veh.edge != self._edge_c) | (veh.pos_m != self._pos_c)))
        )
        for r in changed:
            if veh.active[r]:
                self._place(int(r))
            else:
                self._on_road[r] = False
                self._act_c[r] = False
        if len(changed):
            self.road.vehicles = [
                self._hv[r] for r in np.flatnonzero(self._on_road[: self._first_stalled])
            ]
            self.road.index()

    # ------------------------------------------------------------------ one tick
    def tick(self, cav_next_edge: np.ndarray, cav_moving: np.ndarray) -> np.ndarray:
        """Advance every vehicle by ``dt``.

        ``cav_next_edge`` (C,) is the edge each CAV takes at the end of its edge (-1: none
        yet); ``cav_moving`` (C,) is False for a CAV that holds still (dwelling, idle).
        Returns a (C,) bool array: the CAVs that entered a new edge this tick.
        """
        veh, c, dt = self.veh, self.n_cavs, self.cfg.dt_s
        self._sync()
        hv = self._hv
        cnt = self.count()
        # CAVs: the edge they were given; parked when holding still or waiting at a node
        parked = np.zeros(len(veh.edge), dtype=bool)
        for i in range(c):
            if not veh.active[i]:
                continue
            v = hv[i]
            v.next_edge = int(cav_next_edge[i])
            if not cav_moving[i] or (v.next_edge < 0 and v.s >= self._len[v.edge]):
                parked[i] = True
                v.speed = 0.0
        # background vehicles waiting at the end of their edge draw their next edge again
        fs = self._first_stalled
        waiting = np.flatnonzero(veh.active[c:fs] & (veh.wait_s[c:fs] > 0)) + c
        if len(waiting):
            nxt = self._draw_exits(veh.edge[waiting], self.capacity - cnt)
            for r, ne in zip(waiting, nxt):
                hv[r].next_edge = int(ne)
        moving = [hv[r] for r in np.flatnonzero((veh.active & ~parked)[:fs])]  # queues stand still
        self.road.vehicles = moving
        entered = np.zeros(len(veh.edge), dtype=bool)
        at_end = np.zeros(len(veh.edge), dtype=bool)
        h = self.step_s
        for _ in range(self.n_sub):
            self.road.index()
            for v in moving:
                v.act()
            for v in moving:
                v.step(h)
            self._junctions(moving, cnt, entered, at_end)
        # waits, teleports
        stuck = np.flatnonzero(at_end & ~entered & veh.active)
        if c:
            stuck = stuck[(stuck >= c) | (cav_next_edge[np.minimum(stuck, c - 1)] >= 0)]
        veh.wait_s[entered] = 0.0
        veh.wait_s[stuck] += dt
        late = stuck[veh.wait_s[stuck] > self.cfg.max_wait_s]
        for r in late:
            self._teleport(int(r), cav_next_edge, entered)
        # write the arrays back
        rows = np.flatnonzero(veh.active[:fs])
        for r in rows:
            v = hv[r]
            veh.edge[r] = v.edge
            veh.pos_m[r] = self.net.length_m[v.edge] if v.s >= self._len[v.edge] else max(0.0, v.s)
        self._edge_c[:] = veh.edge
        self._pos_c[:] = veh.pos_m
        self._act_c[:] = veh.active
        self.road.vehicles = [hv[r] for r in np.flatnonzero(self._on_road[: self._first_stalled])]
        self.road.index()
        self.counts = self.count()
        self._measure_speeds(moving)
        return entered[:c].copy()

    def _junctions(
        self, moving: list, cnt: np.ndarray, entered: np.ndarray, at_end: np.ndarray
    ) -> None:
        """Vehicles past the end of their edge enter the next one, or stop at its end."""
        length = self._len
        over = [v for v in moving if v.s >= length[v.edge]]
        if not over:
            return
        # only the lead vehicle of a lane may cross; the others stop behind it at the end
        lead: dict = {}
        for v in over:
            key = (v.edge, v.lane_no)
            if key not in lead or v.s > lead[key].s:
                lead[key] = v
        leaders = list(lead.values())
        if len(leaders) > 1:
            leaders = [leaders[i] for i in self.rng.permutation(len(leaders))]
        crossed = set()
        for v in leaders:
            tgt = v.next_edge
            if tgt < 0 or entered[v.row]:
                continue  # no next edge yet, or already crossed a node this tick
            s_new = min(v.s - length[v.edge], 0.999 * length[tgt])
            if cnt[tgt] >= self.capacity[tgt]:
                continue  # the edge is full (the same capacity as the mesoscopic model)
            k, gap = self._entry_lane(tgt, s_new)
            if gap < self.jam_spacing_m[tgt]:
                continue  # no room at the start of any lane
            old, key_old = v.edge, (v.edge, v.lane_no)
            v.place(tgt, k, s_new)
            cnt[old] -= 1
            cnt[tgt] += 1
            entered[v.row] = True
            v.DISTANCE_WANTED = float(self.jam_spacing_m[tgt])
            if v.row >= self.n_cavs:
                v.next_edge = int(self._draw_exits(np.array([tgt]), self.capacity - cnt)[0])
            else:
                v.next_edge = -1
            self.road.moved(v, key_old)
            crossed.add(id(v))
        for v in over:
            if id(v) in crossed:
                continue
            lane = v.lane
            _, lat = lane.local_coordinates(v.position)
            v.position = lane.position(length[v.edge], lat)
            v.s = length[v.edge]
            at_end[v.row] = True
            if not (v.row < self.n_cavs and v.next_edge < 0):
                # blocked at the end of the edge (a CAV awaiting a decision keeps its speed)
                v.speed = 0.0

    def _teleport(self, r: int, cav_next_edge: np.ndarray, entered: np.ndarray) -> None:
        veh, c = self.veh, self.n_cavs
        if r >= c:
            self.relocate(r)
            return
        target = int(cav_next_edge[r])
        if target < 0:
            return
        k, gap = self._entry_lane(target, 0.0)
        if gap < self.jam_spacing_m[target] or self.count()[target] >= self.capacity[target]:
            blockers = [
                v
                for kk in range(int(self.open_lanes[target]))
                for v in self.road.lane_vehicles(target, kk)
                if v.row >= self.n_cavs
            ]
            if not blockers:
                return
            self.relocate(min(blockers, key=lambda v: v.s).row)
            k, _ = self._entry_lane(target, 0.0)
        v = self._hv[r]
        v.place(target, k, 0.0, 0.0)
        v.next_edge = -1
        self.road.index()
        veh.edge[r], veh.pos_m[r], veh.wait_s[r] = target, 0.0, 0.0
        entered[r] = True

    def relocate(self, r: int) -> None:
        """Teleport background row ``r`` to the start of a random other edge with free space."""
        veh = self.veh
        counts = self.count()
        free = np.flatnonzero(counts < self.capacity)
        free = free[free != veh.edge[r]]
        if len(free) == 0:
            return
        e = int(free[self.rng.integers(len(free))])
        veh.edge[r], veh.pos_m[r], veh.wait_s[r] = e, 0.0, 0.0
        self._lane_pref[r] = -1
        self._place(int(r))
        self.road.index()
        self.teleports += 1
