"""Mesoscopic traffic: vehicles on edges, Greenshields speeds, random turns, spillback.

Every vehicle, background or CAV, is a row of the struct-of-arrays :class:`Vehicles`. Rows
``0 … n_cavs-1`` are the CAVs; the rest are background vehicles that turn at random at every
intersection, like AWSIM's RandomTrafficSimulator: the scheduled volume's rows, then the rows
of drawn volume surges (``disruptions.surges``), then the stopped vehicles of incident queues.

Model (one tick of ``dt`` seconds)
----------------------------------
1. Density per lane ``k = n / (length · lanes_eff)`` counts every vehicle on the edge.
2. Speed ``v = max(v_min, v_free_eff · (1 − k / k_max))`` (Greenshields), where incidents
   scale ``v_free`` (``speed_factor``) and lanes (``capacity_factor``).
3. Vehicles advance ``v · dt`` and stop at the end of their edge.
4. A background vehicle at the end of its edge draws its next edge among the exits that are
   not full, by turn weight (no U-turn, except at a dead end). A CAV takes the edge it was
   given. Entries compete for free space in random order; who finds no space waits
   (spillback). The free space of an edge is measured at the start of the tick.
5. A background vehicle stuck longer than ``max_wait_s`` is teleported to a random edge with
   free space (as SUMO's teleport does); a stuck CAV pushes one background vehicle off its
   target edge by the same teleport, and enters.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

from carshare_env.config import TrafficConfig
from carshare_env.core import jit, traffic_kernels
from carshare_env.core.network import RoadNetwork, edge_capacity
from carshare_env.core.travel_time import greenshields_speed

STRAIGHT, LEFT, RIGHT, UTURN = 0, 1, 2, 3


def turn_class(bearing_in_deg: np.ndarray, bearing_out_deg: np.ndarray) -> np.ndarray:
    """Classify turns: straight (|Δ| < 45°), right (45–135° clockwise), left, U-turn (> 135°)."""
    delta = np.mod(bearing_out_deg - bearing_in_deg + 180.0, 360.0) - 180.0
    out = np.full(delta.shape, STRAIGHT, dtype=np.int8)
    out[(delta >= 45.0) & (delta <= 135.0)] = RIGHT
    out[(delta <= -45.0) & (delta >= -135.0)] = LEFT
    out[np.abs(delta) > 135.0] = UTURN
    return out


@dataclass
class TurnTable:
    succ: np.ndarray  # (E, S) successor edges of each edge, -1 padded, slot order
    weight: np.ndarray  # (E, S) turn weight, 0 for padding and for U-turns (but at dead ends)
    legal: np.ndarray  # (E, S) bool: a legal next edge (no U-turn unless dead end)

    @classmethod
    def build(cls, net: RoadNetwork, straight: float, left: float, right: float) -> TurnTable:
        node_exits = exit_table(net)
        succ = node_exits[net.edge_dst]  # (E, S)
        valid = succ >= 0
        safe = np.where(valid, succ, 0)
        is_uturn = valid & (succ == net.reverse_edge[:, None])
        n_exits = valid.sum(1, keepdims=True)
        legal = valid & (~is_uturn | (n_exits == 1))
        cls_ = turn_class(net.bearing_deg[:, None], net.bearing_deg[safe])
        w = np.choose(np.minimum(cls_, 2), [straight, left, right]).astype(np.float64)
        w = np.where(legal, w, 0.0)
        # a legal exit whose turn class has weight 0 is never drawn; if every legal exit has
        # weight 0, fall back to uniform so that vehicles never get stuck by configuration
        dead = legal.any(1) & (w.sum(1) == 0)
        w[dead] = legal[dead].astype(np.float64)
        return cls(succ=succ, weight=w, legal=legal)


def exit_table(net: RoadNetwork) -> np.ndarray:
    """(N, S) exits of each node in slot order, -1 padded (S = max out-degree)."""
    deg = net.out_degree()
    s = max(1, int(deg.max()))
    table = np.full((net.num_nodes, s), -1, dtype=np.int64)
    rows = np.repeat(np.arange(net.num_nodes), deg)
    cols = net.slot_of_edge[net.out_edges]
    table[rows, cols] = net.out_edges
    return table


class Schedule:
    """Background volume, incidents and named phases over time (piecewise constant)."""

    def __init__(self, cfg: TrafficConfig, net: RoadNetwork) -> None:
        self.phase_names = [p.name for p in cfg.phases]
        self.phase_starts = np.array([p.start_s for p in cfg.phases])
        self._phase_starts = self.phase_starts.tolist()  # for bisect: a lookup per step
        self.volume_times = np.array([0.0] + [v.time_s for v in cfg.volume if v.time_s > 0])
        first = [v.n_vehicles for v in cfg.volume if v.time_s == 0]
        self.volume_levels = np.array(
            [first[0] if first else cfg.n_vehicles]
            + [v.n_vehicles for v in cfg.volume if v.time_s > 0]
        )
        self.incidents = []
        self._net_capacity_max = int(net.capacity.max(initial=1))
        for i, inc in enumerate(cfg.incidents):
            try:
                edges = np.array([net.edge_index(u, v) for u, v in inc.edges], dtype=np.int64)
            except ValueError as exc:
                raise type(exc)(f"traffic.incidents[{i}] ('{inc.name}'): {exc}") from None
            self.incidents.append(
                (
                    inc.start_s,
                    inc.end_s,
                    edges,
                    inc.speed_factor,
                    inc.capacity_factor,
                    inc.jam_fraction,
                )
            )
        self.max_vehicles = int(max(self.volume_levels.max(), cfg.n_vehicles))
        # stopped vehicles of incidents with a jam_fraction: rows reserved after the background
        self.max_stalled = self._fixed_stalled = int(
            sum(np.ceil(inc[5] * net.capacity[inc[2]]).sum() for inc in self.incidents)
        )
        self.max_surge = (
            0  # rows of drawn volume surges (between the background and the stopped rows)
        )
        points = {0.0, *self.volume_times.tolist()}
        for start, end, *_ in self.incidents:
            points.update((start, end))
        self.static_breakpoints = np.array(sorted(points))
        self.drawn = None  # the episode's drawn disruptions (attach_drawn), read at every query

    def attach_drawn(self, drawn) -> None:
        """Read the drawn disruptions (:class:`~carshare_env.core.disruptions.Disruptions`) too;
        rows for their queues and surges are reserved for the config ranges' maxima."""
        self.drawn = drawn if drawn.enabled else None
        if self.drawn is None:
            return
        jam_hi = drawn.cfg.disruptions.incidents.jam_fraction[1]
        per_edge = int(np.ceil(jam_hi * self._net_capacity_max))
        self.max_stalled = (
            self._fixed_stalled + drawn.max_incidents * drawn.max_inc_edges * per_edge
        )
        self.max_surge = drawn.max_surges * drawn.max_surge_vehicles

    @property
    def breakpoints(self) -> np.ndarray:
        """[s] times at which anything changes (sorted; inf padded when disruptions are drawn)."""
        return self.static_breakpoints if self.drawn is None else self.drawn.breakpoints

    def all_incidents(self) -> list:
        return self.incidents if self.drawn is None else self.incidents + self.drawn.incidents()

    def phase_index(self, t: float) -> int:
        # np.searchsorted(phase_starts, t, side="right") - 1, without numpy's per-call cost
        return bisect.bisect_right(self._phase_starts, t) - 1 if t >= 0 else 0

    def volume(self, t: float) -> int:
        return int(
            self.volume_levels[max(0, np.searchsorted(self.volume_times, t, side="right") - 1)]
        )

    def factors(self, t: float, num_edges: int) -> tuple[np.ndarray, np.ndarray]:
        speed = np.ones(num_edges)
        cap = np.ones(num_edges)
        for start, end, edges, sf, cf, _ in self.all_incidents():
            if start <= t < end:
                speed[edges] *= sf
                cap[edges] *= cf
        return speed, cap

    def jams(self, t: float) -> list[tuple[np.ndarray, float]]:
        """(edges, jam_fraction) of the incidents active at ``t`` that hold stopped vehicles."""
        return [
            (inc[2], inc[5]) for inc in self.all_incidents() if inc[5] > 0 and inc[0] <= t < inc[1]
        ]

    def segment(self, t: float, hint: int = -1) -> int:
        """Index of the schedule segment containing ``t`` (changes when anything changes):
        ``searchsorted(breakpoints, t, "right")``. ``hint``, a likely answer (the segment of
        the last call), is checked first, which saves the search on most ticks."""
        bp = self.breakpoints
        if 0 <= hint <= len(bp) and (hint == 0 or bp[hint - 1] <= t):
            if hint == len(bp) or t < bp[hint]:
                return hint
        return int(np.searchsorted(bp, t, side="right"))


@dataclass
class Vehicles:
    edge: np.ndarray  # (V,) int64 current edge
    pos_m: np.ndarray  # (V,) [m] distance from the edge's start
    wait_s: np.ndarray  # (V,) [s] time spent waiting at the end of the edge
    active: np.ndarray  # (V,) bool: on the road
    n_cavs: int

    #: a snapshot copies the other fields (:mod:`~carshare_env.core.snapshot`)
    static_fields = ("n_cavs",)

    @classmethod
    def empty(cls, n_cavs: int, n_background: int) -> Vehicles:
        v = n_cavs + n_background
        return cls(
            edge=np.zeros(v, dtype=np.int64),
            pos_m=np.zeros(v),
            wait_s=np.zeros(v),
            active=np.zeros(v, dtype=bool),
            n_cavs=n_cavs,
        )


class BackgroundPopulation:
    """What both traffic backends share: the vehicle rows, the background volume and incident
    queues of the schedule, counts and densities, and random exit draws.

    A backend sets ``net``, ``schedule``, ``turns``, ``rng``, ``veh``, ``capacity``,
    ``counts``, ``_bg`` (background rows) and ``_stalled`` (rows of incident queues).
    """

    @property
    def segment(self) -> int:
        """Index of the schedule segment applied last (-1 before the first): equal to
        ``searchsorted(schedule.breakpoints, t, "right")``, the next breakpoint's index."""
        return self._segment

    def _apply_factors(self, t: float) -> None:
        """The schedule's speed and capacity factors at ``t``, the lanes they leave open and
        the capacity of each edge with those lanes."""
        net = self.net
        self.speed_factor, self.capacity_factor = self.schedule.factors(t, net.num_edges)
        self.lanes_eff = net.lanes * self.capacity_factor
        self.capacity = edge_capacity(net.k_max_vpm, net.length_m, self.lanes_eff)

    def _release_cleared_queues(self, t: float) -> None:
        """The stopped queues of incidents that cleared by ``t`` leave (before new background
        vehicles come)."""
        jammed = np.zeros(self.net.num_edges, dtype=bool)
        for edges, _ in self.schedule.jams(t):
            jammed[edges] = True
        self.veh.active[self._stalled[~jammed[self.veh.edge[self._stalled]]]] = False

    def count(self) -> np.ndarray:
        veh = self.veh
        return np.bincount(veh.edge[veh.active], minlength=self.net.num_edges)

    def ticks(self, n_ticks: int, cav_next_edge: np.ndarray, cav_moving: np.ndarray) -> None:
        """``n_ticks`` calls of the backend's ``tick`` with the same CAV inputs (the
        simulator's warm-up)."""
        for _ in range(n_ticks):
            self.tick(cav_next_edge, cav_moving)

    def density(self, counts: np.ndarray | None = None) -> np.ndarray:
        """True density per lane on the map's lanes [veh/m per lane] (what a sensor measures)."""
        counts = self.counts if counts is None else counts
        return counts / (self.net.length_m * self.net.lanes)

    def set_background_volume(self, target: int) -> None:
        veh = self.veh
        bg_active = self._bg[veh.active[self._bg]]
        diff = target - len(bg_active)
        if diff < 0:
            gone = self.rng.choice(bg_active, size=-diff, replace=False)
            veh.active[gone] = False
        elif diff > 0:
            idle = self._bg[~veh.active[self._bg]][:diff]
            self._insert(idle)

    def _insert(self, rows: np.ndarray) -> None:
        """Place vehicles on random edges with free space, spread by free space."""
        veh, net = self.veh, self.net
        counts = self.count()
        free = np.maximum(0, self.capacity - counts).astype(np.float64)
        if free.sum() < len(rows):
            raise ValueError(
                f"cannot place {len(rows)} background vehicles: the network holds only"
                f" {int(free.sum())} more (lower traffic.n_vehicles / traffic.volume, or raise"
                " network.k_max_vpm)"
            )
        # draw edges one by one without exceeding capacity: repeat edge ids by free slots
        slots = np.repeat(np.arange(net.num_edges), free.astype(np.int64))
        chosen = self.rng.choice(slots, size=len(rows), replace=False)
        veh.edge[rows] = chosen
        veh.pos_m[rows] = self.rng.uniform(0.0, 1.0, len(rows)) * net.length_m[chosen]
        self._inserted(rows, chosen)
        veh.wait_s[rows] = 0.0
        veh.active[rows] = True

    def _inserted(self, rows: np.ndarray, edges: np.ndarray) -> None:
        """Hook: ``rows`` were just placed on ``edges`` (their draws come after the placement's)."""

    def _place_jams(self, t: float) -> None:
        """Stopped queues of active incidents: ``jam_fraction`` of each edge's capacity, as far
        as there is room; they count in density, block space, and vanish when it clears."""
        veh, net = self.veh, self.net
        veh.active[self._stalled] = False
        used = 0  # rows of self._stalled taken so far, in order (the rest stay inactive)
        counts = self.count()
        for edges, frac in self.schedule.jams(t):
            if len(np.unique(edges)) < len(edges):  # an edge listed twice: one at a time
                groups = [edges[i : i + 1] for i in range(len(edges))]
            else:
                groups = [edges]
            for grp in groups:
                cap = self.capacity[grp]
                n = np.minimum(np.floor(frac * cap), np.maximum(0, cap - counts[grp])).astype(
                    np.int64
                )
                total = int(n.sum())
                if not total:
                    continue
                rows = self._stalled[used : used + total]
                used += total
                e = np.repeat(grp, n)
                k = np.arange(total) - np.repeat(
                    np.cumsum(n) - n, n
                )  # index within its edge's queue
                veh.edge[rows], veh.pos_m[rows], veh.active[rows] = (
                    e,
                    net.length_m[e] * (k + 0.5) / n.repeat(n),
                    True,
                )
                veh.wait_s[rows] = 0.0
                counts[grp] += n
        # rows past the queues in use are inactive until the next schedule change: the compiled
        # loops skip them (rows sized for the ranges' maxima cost nothing while unused)
        self.n_live = len(veh.edge) - len(self._stalled) + used

    def _draw_exits(self, edges: np.ndarray, free: np.ndarray) -> np.ndarray:
        succ = self.turns.succ[edges]
        w = self.turns.weight[edges] * (free[np.where(succ >= 0, succ, 0)] > 0)
        total = w.sum(1)
        cum = np.cumsum(w, axis=1)
        u = self.rng.random(len(edges)) * total
        pick = np.minimum((cum <= u[:, None]).sum(1), succ.shape[1] - 1)
        out = succ[np.arange(len(edges)), pick]
        out[total <= 0] = -1
        return out


class Traffic(BackgroundPopulation):
    """Moves every vehicle one tick; knows nothing about tasks, twins or RL."""

    #: the state a snapshot copies (:mod:`~carshare_env.core.snapshot`)
    state_fields = (
        "rng",
        "_surge_rows",
        "_surge_epoch",
        "_stalled",
        "speed_factor",
        "vfree_eff",
        "capacity_factor",
        "lanes_eff",
        "capacity",
        "_segment",
        "counts",
        "speed_mps",
        "teleports",
        "_bg",
        "stalled0",
        "n_live",
    )
    part_fields = ("veh",)
    #: built once (``_scratch``: the compiled tick's scratch, written before it is read)
    static_fields = (
        "cfg",
        "net",
        "n_cavs",
        "compiled",
        "schedule",
        "turns",
        "tick_inputs",
        "_scratch",
    )

    def __init__(
        self, cfg: TrafficConfig, net: RoadNetwork, n_cavs: int, compiled: bool = jit.AVAILABLE
    ) -> None:
        self.cfg, self.net, self.n_cavs = cfg, net, n_cavs
        self.compiled = bool(compiled and jit.AVAILABLE)  # tick in traffic_kernels.traffic_tick
        self.schedule = Schedule(cfg, net)
        tw = cfg.turn_weights
        self.turns = TurnTable.build(net, tw.straight, tw.left, tw.right)
        #: the compiled tick's static inputs (:data:`traffic_kernels.TICK_INPUTS`), built once
        self.tick_inputs = (
            int(n_cavs),
            net.length_m,
            net.k_max_vpm,
            self.turns.succ,
            self.turns.weight,
            float(cfg.v_min_mps),
            float(cfg.dt_s),
            float(cfg.max_wait_s),
        )
        self.reset(np.random.default_rng(0))

    def reset(self, rng: np.random.Generator) -> None:
        """Empty road, no schedule applied yet; ``rng`` is the traffic subsystem's generator."""
        net, n_cavs = self.net, self.n_cavs
        self.rng = rng
        n_bg = self.schedule.max_vehicles
        n_surge = self.schedule.max_surge
        self.veh = Vehicles.empty(n_cavs, n_bg + n_surge + self.schedule.max_stalled)
        self._surge_rows = np.arange(
            n_cavs + n_bg, n_cavs + n_bg + n_surge
        )  # rows of drawn surges' vehicles
        drawn = self.schedule.drawn
        self._surge_epoch = np.full(
            drawn.max_surges if drawn else 0, -1, np.int64
        )  # (S,) batch of each surge now
        self._stalled = np.arange(
            n_cavs + n_bg + n_surge, len(self.veh.edge)
        )  # rows of stopped vehicles
        self.speed_factor = np.ones(net.num_edges)
        self.vfree_eff = net.speed_mps * self.speed_factor  # [m/s] free speed under incidents
        self.capacity_factor = np.ones(net.num_edges)
        self.lanes_eff = net.lanes.copy()
        self.capacity = net.capacity.copy()
        self._segment = -1
        self.counts = np.zeros(net.num_edges, dtype=np.int64)
        self.speed_mps = net.speed_mps.copy()
        self.teleports = 0
        self._bg = np.arange(n_cavs, n_cavs + n_bg)
        self.stalled0 = n_cavs + n_bg + n_surge  # first row of the stopped vehicles
        v = len(self.veh.edge)
        self._scratch = (np.empty(v, np.int64), np.empty(v))  # for the compiled tick
        self.n_live = (
            self.stalled0
        )  # rows the compiled loops visit (every row from n_live on is inactive)

    # ------------------------------------------------------------------ schedule
    def apply_schedule(self, t: float) -> None:
        seg = self.schedule.segment(t, hint=self._segment)
        if seg == self._segment:
            return
        self._segment = seg
        self._apply_factors(t)
        self.vfree_eff = self.net.speed_mps * self.speed_factor
        self._release_cleared_queues(t)
        self.set_background_volume(self.schedule.volume(t))
        if self.schedule.drawn is not None and self.schedule.drawn.n_surges:
            self._place_surges(t)
        self._place_jams(t)

    def _place_surges(self, t: float) -> None:
        """Drawn volume surges: a new batch of each active surge's vehicles starts on free
        space in its area (the previous batch leaves the map); an ended surge's vehicles leave."""
        drawn, veh, net = self.schedule.drawn, self.veh, self.net
        per = drawn.max_surge_vehicles
        for j in range(drawn.n_surges):
            epoch = drawn.surge_epoch(j, t)
            if epoch == self._surge_epoch[j]:
                continue
            self._surge_epoch[j] = epoch
            rows = self._surge_rows[j * per : (j + 1) * per]
            veh.active[rows] = False
            if epoch < 0:
                continue
            rows = rows[: drawn.surge_vehicles[j]]
            area = np.flatnonzero(drawn.surge_area[j])
            free = np.maximum(0, self.capacity[area] - self.count()[area])
            slots = np.repeat(area, free)
            if len(slots) < len(rows):
                drawn.warn_short(
                    "disruptions.surges.vehicles",
                    f"surge {j}'s batch at t = {t:g} s placed {len(slots)} of its {len(rows)}"
                    " vehicles: the rest of its area was full",
                )
            if not len(slots):
                continue
            rows = rows[: len(slots)]
            chosen = drawn.rng_place.choice(slots, size=len(rows), replace=False)
            veh.edge[rows] = chosen
            veh.pos_m[rows] = drawn.rng_place.uniform(0.0, 1.0, len(rows)) * net.length_m[chosen]
            veh.wait_s[rows] = 0.0
            veh.active[rows] = True

    # ------------------------------------------------------------------ state
    def speeds(self, counts: np.ndarray) -> np.ndarray:
        net = self.net
        k_eff = counts / (net.length_m * self.lanes_eff)
        return greenshields_speed(
            net.speed_mps * self.speed_factor, k_eff, net.k_max_vpm, self.cfg.v_min_mps
        )

    # ------------------------------------------------------------------ one tick
    def tick(self, cav_next_edge: np.ndarray, cav_moving: np.ndarray) -> np.ndarray:
        """Advance every vehicle by ``dt``.

        ``cav_next_edge`` (C,) is the edge each CAV takes at the end of its edge (-1: none
        yet); ``cav_moving`` (C,) is False for a CAV that holds still (dwelling, idle).
        Returns a (C,) bool array: the CAVs that entered a new edge this tick.
        """
        if self.compiled:
            return self._tick_compiled(
                np.asarray(cav_next_edge, np.int64), np.asarray(cav_moving, bool)
            )
        veh, net, dt = self.veh, self.net, self.cfg.dt_s
        c = veh.n_cavs
        counts = self.count()
        speed = self.speeds(counts)
        self.speed_mps = speed
        length = net.length_m[veh.edge]
        moving = veh.active.copy()
        moving[:c] &= cav_moving
        moving[self._stalled] = False
        raw = veh.pos_m + np.where(moving, speed[veh.edge] * dt, 0.0)
        veh.pos_m = np.minimum(raw, length)
        excess = raw - veh.pos_m
        at_end = moving & (veh.pos_m >= length)

        rows = np.flatnonzero(at_end)
        want = np.full(len(rows), -1, dtype=np.int64)
        is_cav = rows < c
        free = self.capacity - counts
        if is_cav.any():
            want[is_cav] = cav_next_edge[rows[is_cav]]
        bg = ~is_cav
        if bg.any():
            want[bg] = self._draw_exits(veh.edge[rows[bg]], free)
        entered_cav = np.zeros(c, dtype=bool)
        ok = want >= 0
        if ok.any():
            cand, targets = rows[ok], want[ok]
            accepted = self._resolve(targets, free)
            movers, dest = cand[accepted], targets[accepted]
            veh.edge[movers] = dest
            veh.pos_m[movers] = np.minimum(excess[movers], 0.999 * net.length_m[dest])
            veh.wait_s[movers] = 0.0
            entered_cav[movers[movers < c]] = True
            keep = np.ones(len(rows), bool)
            keep[np.flatnonzero(ok)[accepted]] = False
            stuck = rows[keep]
        else:
            stuck = rows
        veh.wait_s[stuck] += dt
        late = stuck[veh.wait_s[stuck] > self.cfg.max_wait_s]
        if len(late):
            entered_cav |= self._teleport(late, cav_next_edge)
        self.counts = self.count()
        return entered_cav

    def ticks(self, n_ticks: int, cav_next_edge: np.ndarray, cav_moving: np.ndarray) -> None:
        """:meth:`BackgroundPopulation.ticks`, in one compiled call where it can."""
        if self.compiled and n_ticks > 0:
            self._tick_compiled(
                np.asarray(cav_next_edge, np.int64), np.asarray(cav_moving, bool), n_ticks
            )
        else:
            super().ticks(n_ticks, cav_next_edge, cav_moving)

    def loop_state(self) -> tuple:
        """The compiled tick's state (:data:`traffic_kernels.STATE`), built per call: a reset,
        a schedule change or a restore puts new arrays in place of the old."""
        veh, n = self.veh, self.n_live
        return (
            veh.edge[:n],
            veh.pos_m[:n],
            veh.wait_s[:n],
            veh.active[:n],
            self.stalled0,
            self.capacity,
            self.lanes_eff,
            self.vfree_eff,
        )

    def _tick_compiled(
        self, cav_next_edge: np.ndarray, cav_moving: np.ndarray, n_ticks: int = 1
    ) -> np.ndarray:
        e = self.net.num_edges
        counts, speed = np.empty(e, np.int64), np.empty(e)
        entered = np.zeros(self.n_cavs, dtype=bool)
        self.teleports += traffic_kernels.traffic_tick(
            n_ticks,
            self.tick_inputs,
            self.loop_state(),
            self.rng,
            cav_next_edge,
            cav_moving,
            (counts, speed, entered),
            self._scratch,
        )
        self.counts, self.speed_mps = counts, speed
        return entered

    def _resolve(self, targets: np.ndarray, free: np.ndarray) -> np.ndarray:
        """Random-priority admission: at most ``free[e]`` entries into each edge ``e``."""
        m = len(targets)
        order = self.rng.permutation(m)
        t_ord = targets[order]
        srt = np.argsort(t_ord, kind="stable")
        ts = t_ord[srt]
        new_group = np.empty(m, dtype=bool)
        new_group[0] = True
        np.not_equal(ts[1:], ts[:-1], out=new_group[1:])
        starts = np.flatnonzero(new_group)
        rank = np.arange(m) - np.repeat(starts, np.diff(np.append(starts, m)))
        accepted = np.empty(m, dtype=bool)
        accepted[order[srt]] = rank < free[ts]
        return accepted

    def _teleport(self, rows: np.ndarray, cav_next_edge: np.ndarray) -> np.ndarray:
        veh = self.veh
        c = veh.n_cavs
        entered = np.zeros(c, dtype=bool)
        for r in rows:  # rare: only vehicles stuck for max_wait_s
            if r < c:
                target = cav_next_edge[r]
                if target < 0:
                    continue
                others = np.flatnonzero(veh.active & (veh.edge == target))
                others = others[
                    (others >= c) & (others < self._stalled[0] if len(self._stalled) else True)
                ]
                if self.count()[target] >= self.capacity[target]:
                    if len(others) == 0:
                        continue
                    self.relocate(others[self.rng.integers(len(others))])
                veh.edge[r], veh.pos_m[r], veh.wait_s[r] = target, 0.0, 0.0
                entered[r] = True
            else:
                self.relocate(r)
        return entered

    def relocate(self, r: int) -> None:
        """Teleport row ``r`` to the start of a random other edge with free space."""
        veh = self.veh
        counts = self.count()
        free = np.flatnonzero(counts < self.capacity)
        free = free[free != veh.edge[r]]
        if len(free) == 0:
            return
        e = free[self.rng.integers(len(free))]
        veh.edge[r], veh.pos_m[r], veh.wait_s[r] = e, 0.0, 0.0
        self.teleports += 1
