"""Disruptions drawn per episode: incidents, volume surges and RSU outages (``disruptions:``).

At every ``reset(seed)`` the simulator hands :meth:`Disruptions.draw` the *last* child of the
episode's ``SeedSequence`` (appended after traffic, demand, sensing and fleet, whose draws
stay as they were). The draw depends on the seed and the config only, never on what the CAVs
do, so every policy meets the same disruptions on the same seed (common random numbers).
Each kind draws from its own grandchild generator, so turning surges on leaves the incidents
of a seed as they were.

What is drawn (arrays sized for the config ranges' maxima; the first ``n_*`` rows are used):

- **Incidents**: a connected stretch of 1..k edges (forward from a first edge, one or both
  directions), a window, and a severity (``jam_fraction``, ``speed_factor``,
  ``capacity_factor``). They become schedule entries exactly like ``traffic.incidents``.
- **Volume surges**: extra background vehicles in an area (edges whose midpoint lies within a
  radius of a centre node). They are trips that start in the area: placed there at the
  surge's start and every ``respawn_s`` after (the previous batch leaves the map), gone at
  its end. Between respawns they drive at random like all background traffic.
- **RSU outages**: an RSU stops reporting for an interval. While it is out, its edges count
  as uncovered (unless another working RSU covers them): the observation's RSU flag reads 0,
  they age like any edge no RSU sees, they belong to the ``uncovered`` AoI edge set, and
  ``aoi_patrol`` may pick them.

Places are weighted by demand (:func:`demand_edge_usage`: how many free-flow fastest paths
between pickup and drop-off nodes, both ways, use an edge) or uniform. Times lie inside the
named phase's window (or the whole episode).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from carshare_env.config import CarShareConfig, ConfigError
from carshare_env.core.network import RoadNetwork

MAX_SOURCES = 64  # free-flow shortest-path trees of the demand usage (more pickups: a fixed sample)


def demand_nodes(
    cfg: CarShareConfig, net: RoadNetwork
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Pickup and drop-off node indices with weights, as the demand config defines them (all
    nodes where it names none; scripted trips: their own pickups and drop-offs)."""
    d = cfg.demand
    every = np.arange(net.num_nodes)

    def nodes(labels, weights):
        if labels is None:
            return every, np.ones(len(every))
        idx = np.array([net.node_index(x) for x in labels], dtype=np.int64)
        return idx, np.ones(len(idx)) if weights is None else np.asarray(weights, dtype=np.float64)

    if d.mode == "scripted":
        pick = np.array([net.node_index(t.pickup) for t in d.trips], dtype=np.int64)
        drop = np.array([net.node_index(t.dropoff) for t in d.trips], dtype=np.int64)
        return pick, np.ones(len(pick)), drop, np.ones(len(drop))
    if d.mode == "on_demand" and d.zones:
        pick = np.concatenate([[net.node_index(x) for x in z.nodes] for z in d.zones]).astype(
            np.int64
        )
        pw = np.concatenate([np.full(len(z.nodes), z.rate_per_min / len(z.nodes)) for z in d.zones])
        return (pick, pw, *nodes(d.dropoff_nodes, d.dropoff_weights))
    return (*nodes(d.pickup_nodes, d.pickup_weights), *nodes(d.dropoff_nodes, d.dropoff_weights))


def demand_edge_usage(
    net: RoadNetwork,
    origins: np.ndarray,
    o_w: np.ndarray,
    dests: np.ndarray,
    d_w: np.ndarray,
) -> np.ndarray:
    """(E,) weighted count of free-flow fastest paths from ``origins`` to ``dests`` that use
    each edge (origin weight x destination weight; at most :data:`MAX_SOURCES` origins, a fixed
    sample by weight beyond that). Parallel edges: the faster one carries the path."""
    usage = np.zeros(net.num_edges)
    if o_w.sum() <= 0:
        o_w = np.ones(len(origins))
    origins, o_w = origins[o_w > 0], o_w[o_w > 0] / o_w.sum()
    if len(origins) > MAX_SOURCES:  # build-time sample, the same for every episode
        keep = np.random.default_rng(0).choice(len(origins), MAX_SOURCES, replace=False, p=o_w)
        origins, o_w = origins[keep], o_w[keep] / o_w[keep].sum()
    n = net.num_nodes
    # the fastest edge of each (u, v) pair
    order = np.lexsort((net.t_free_s, net.edge_dst, net.edge_src))
    key = net.edge_src[order] * n + net.edge_dst[order]
    first = np.ones(len(order), bool)
    first[1:] = key[1:] != key[:-1]
    best = order[first]
    graph = csr_matrix((net.t_free_s[best], (net.edge_src[best], net.edge_dst[best])), shape=(n, n))
    edge_of = dict(zip((net.edge_src[best] * n + net.edge_dst[best]).tolist(), best.tolist()))
    dest_w = np.zeros(n)
    np.add.at(dest_w, dests, d_w)
    dist, pred = dijkstra(graph, indices=origins, return_predecessors=True)
    for j in range(len(origins)):
        acc = dest_w.copy()
        reach = np.flatnonzero(np.isfinite(dist[j]))
        for v in reach[np.argsort(-dist[j][reach], kind="stable")].tolist():
            p = pred[j, v]
            if p >= 0 and acc[v] > 0:
                acc[p] += acc[v]
                usage[edge_of[int(p) * n + v]] += o_w[j] * acc[v]
    return usage


class Disruptions:
    """The drawn disruptions of the current episode, and the build-time tables they are drawn
    from. The schedule (:class:`~carshare_env.core.traffic.Schedule`) reads the drawn rows;
    snapshots carry them (this is a container of the simulator)."""

    #: the drawn episode a snapshot copies (:mod:`~carshare_env.core.snapshot`)
    state_fields = (
        "n_incidents",
        "inc_start_s",
        "inc_end_s",
        "inc_jam_fraction",
        "inc_speed_factor",
        "inc_capacity_factor",
        "inc_edges",
        "n_surges",
        "surge_start_s",
        "surge_end_s",
        "surge_center",
        "surge_radius_m",
        "surge_vehicles",
        "surge_area",
        "n_outages",
        "outage_start_s",
        "outage_end_s",
        "outage_rsu",
        "rng_place",
        "breakpoints",
    )
    #: the build-time tables the episode is drawn from
    static_fields = (
        "cfg",
        "net",
        "enabled",
        "edge_weight",
        "node_weight",
        "windows",
        "static_points",
        "edge_mid",
        "rsu_names",
        "rsu_covered",
        "max_incidents",
        "max_inc_edges",
        "max_surges",
        "max_surge_vehicles",
        "max_outages",
        "n_points",
        "warned",
    )

    def __init__(
        self,
        cfg: CarShareConfig,
        net: RoadNetwork,
        static_points: np.ndarray,
        rsu_covered: np.ndarray | None = None,
    ) -> None:
        self.cfg, self.net = cfg, net
        # (E,) bool: edges an RSU covers (by design, outages aside), which
        # incidents.uncovered_only avoids
        self.rsu_covered = (
            np.zeros(net.num_edges, bool) if rsu_covered is None else np.asarray(rsu_covered, bool)
        )
        d = cfg.disruptions
        inc, sur, out = d.incidents, d.surges, d.rsu_outages
        self.enabled = d.enabled
        self.max_incidents = int(inc.count[1])
        self.max_inc_edges = 2 * int(inc.edges[1])  # a stretch and its opposite direction
        self.max_surges = int(sur.count[1])
        self.max_surge_vehicles = int(sur.vehicles[1]) if self.max_surges else 0
        self.max_outages = int(out.count[1])
        self.rsu_names = [r.name for r in cfg.sensing.rsus]
        self._check_candidates()
        # the fields whose shortfall was warned about, once each (None: quiet, while building)
        self.warned: set[str] | None = None
        self.windows = cfg.phase_windows()  # [start, end) [s] by phase name
        self.static_points = np.asarray(static_points, dtype=np.float64)
        a, b = net.node_xy[net.edge_src], net.node_xy[net.edge_dst]
        self.edge_mid = 0.5 * (a + b)  # (E, 2) [m]
        demand = (self.max_incidents and inc.placement == "demand") or (
            self.max_surges and sur.placement == "demand"
        )
        self.edge_weight = None
        self.node_weight = None
        if demand:
            pick, pw, drop, dw = demand_nodes(cfg, net)
            use = demand_edge_usage(net, pick, pw, drop, dw) + demand_edge_usage(
                net, drop, dw, pick, pw
            )
            self.edge_weight = use  # (E,) [-]
            self.node_weight = np.bincount(
                net.edge_dst, weights=use, minlength=net.num_nodes
            )  # (N,)
        # breakpoints: the static ones, then every start, end and respawn (inf padded)
        # (a surge lasts at most its longest duration plus the rounding to whole ticks)
        longest = sur.duration_s[1] + 2 * cfg.traffic.dt_s
        respawns = int(np.ceil(longest / sur.respawn_s)) + 1 if self.max_surges else 0
        self.n_points = (
            len(self.static_points)
            + 2 * self.max_incidents
            + self.max_surges * (respawns + 1)
            + 2 * self.max_outages
        )
        self.draw(np.random.SeedSequence(0))  # placeholders until the first reset
        self.warned = set()

    def _check_candidates(self) -> None:
        """Refuse, at build time, a kind that asks for what this map cannot give: incidents
        where no edge may hold one (``uncovered_only`` with every edge under an RSU), stretches
        longer than the edges that may hold them, surges of more vehicles than the map holds."""
        d, net = self.cfg.disruptions, self.net
        inc, sur = d.incidents, d.surges
        if self.max_incidents:
            allowed = ~self.rsu_covered if inc.uncovered_only else np.ones(net.num_edges, bool)
            n_allowed = int(allowed.sum())
            where = (
                f"edges outside every RSU's range (sensing.rsus: {', '.join(self.rsu_names)})"
                if inc.uncovered_only
                else "edges on the map"
            )
            if n_allowed == 0:
                raise ConfigError(
                    f"disruptions.incidents.uncovered_only: the RSUs ({', '.join(self.rsu_names)})"
                    f" cover every edge of the map, so none of disruptions.incidents.count ="
                    f" [{inc.count[0]}, {inc.count[1]}] can be drawn; set uncovered_only: false"
                    " or shrink the RSUs' range"
                )
            if n_allowed < inc.edges[0]:
                raise ConfigError(
                    f"disruptions.incidents.edges = [{inc.edges[0]}, {inc.edges[1]}]: a stretch"
                    f" needs at least {inc.edges[0]} edges, but there are only {n_allowed} {where}"
                )
        if self.max_surges:
            room = int(net.capacity.sum())
            if room < sur.vehicles[0]:
                raise ConfigError(
                    f"disruptions.surges.vehicles = [{sur.vehicles[0]}, {sur.vehicles[1]}]: a"
                    f" surge needs room for at least {sur.vehicles[0]} vehicles, but the whole map"
                    f" holds {room}"
                )

    def warn_short(self, field: str, message: str) -> None:
        """Warn that ``field`` got fewer than it asked for (``message``), once per field and
        simulator (not during the build's placeholder draw)."""
        if self.warned is None or field in self.warned:
            return
        self.warned.add(field)
        warnings.warn(f"{field}: {message} (said once per simulator)", UserWarning, stacklevel=2)

    # ------------------------------------------------------------------ drawing
    def draw(self, seed: np.random.SeedSequence) -> None:
        """Draw a fresh schedule; ``seed`` is the disruptions' child of the episode's
        SeedSequence."""
        e, i_max, s_max, o_max = (
            self.net.num_edges,
            self.max_incidents,
            self.max_surges,
            self.max_outages,
        )
        # incidents
        self.n_incidents = 0
        self.inc_start_s = np.zeros(i_max)  # (I,) [s]
        self.inc_end_s = np.zeros(i_max)  # (I,) [s]
        self.inc_jam_fraction = np.zeros(i_max)  # (I,) [-]
        self.inc_speed_factor = np.ones(i_max)  # (I,) [-]
        self.inc_capacity_factor = np.ones(i_max)  # (I,) [-]
        self.inc_edges = np.full((i_max, self.max_inc_edges), -1, np.int64)  # (I, 2k) -1 padded
        # surges
        self.n_surges = 0
        self.surge_start_s = np.zeros(s_max)  # (S,) [s]
        self.surge_end_s = np.zeros(s_max)  # (S,) [s]
        self.surge_center = np.full(s_max, -1, np.int64)  # (S,) node
        self.surge_radius_m = np.zeros(s_max)  # (S,) [m]
        self.surge_vehicles = np.zeros(s_max, np.int64)  # (S,) [-]
        self.surge_area = np.zeros((s_max, e), bool)  # (S, E) edges of the area
        # RSU outages
        self.n_outages = 0
        self.outage_start_s = np.zeros(o_max)  # (O,) [s]
        self.outage_end_s = np.zeros(o_max)  # (O,) [s]
        self.outage_rsu = np.full(o_max, -1, np.int64)  # (O,) RSU index
        self.rng_place = None  # surge vehicles' places during the episode
        if not self.enabled:
            self.breakpoints = self.static_points.copy()
            return
        ss_inc, ss_sur, ss_out, ss_place = seed.spawn(4)
        self.rng_place = np.random.default_rng(ss_place)
        self._draw_incidents(np.random.default_rng(ss_inc))
        self._draw_surges(np.random.default_rng(ss_sur))
        self._draw_outages(np.random.default_rng(ss_out))
        pts = self.schedule_points(vars(self))
        self.breakpoints = np.full(self.n_points, np.inf)  # (P,) [s] sorted, inf padded
        self.breakpoints[: len(pts)] = pts

    def schedule_points(self, drawn: Mapping[str, Any]) -> np.ndarray:
        """The sorted times at which a drawn schedule changes (:attr:`breakpoints` without
        its padding): the static ones, each incident's and outage's start and end, and each
        surge's start, respawns and end. ``drawn``: the drawn rows by attribute name (this
        episode's ``vars(self)``, or a snapshot's, whose breakpoints must be these)."""
        if not self.enabled:
            return self.static_points.copy()
        ni, no = drawn["n_incidents"], drawn["n_outages"]
        points = [
            self.static_points,
            drawn["inc_start_s"][:ni],
            drawn["inc_end_s"][:ni],
            drawn["outage_start_s"][:no],
            drawn["outage_end_s"][:no],
        ]
        respawn = self.cfg.disruptions.surges.respawn_s
        for j in range(drawn["n_surges"]):
            a, b = drawn["surge_start_s"][j], drawn["surge_end_s"][j]
            points.append(np.append(a + respawn * np.arange(int(np.ceil((b - a) / respawn))), b))
        return np.unique(np.concatenate(points))

    def _interval(self, rng: np.random.Generator, sub) -> tuple[float, float]:
        """A start and end inside the window of ``sub.phase`` (a duration, then a start)."""
        ws, we = self.windows[sub.phase]
        dur = float(rng.uniform(*sub.duration_s))
        if sub.start_s is None:
            start = float(rng.uniform(ws, max(ws, we - dur)))
        else:
            start = ws + float(rng.uniform(*sub.start_s))
        # whole ticks (readable tables; events at tick starts), inside the window
        dt = self.cfg.traffic.dt_s
        start = min(max(ws, round(start / dt) * dt), we - dt)
        end = min(we, max(start + dt, round((start + dur) / dt) * dt))
        return float(start), float(end)

    def _count(self, rng: np.random.Generator, sub) -> int:
        """How many to draw: uniform in ``count`` (the config refuses a window past the
        horizon, so every drawn one fits)."""
        return int(rng.integers(sub.count[0], sub.count[1] + 1))

    def _pick(self, rng: np.random.Generator, weight: np.ndarray | None, n: int) -> int:
        if weight is None or weight.sum() <= 0:
            return int(rng.integers(n))
        return int(rng.choice(n, p=weight / weight.sum()))

    def _draw_incidents(self, rng: np.random.Generator) -> None:
        cfg, net = self.cfg.disruptions.incidents, self.net
        weight = self.edge_weight if cfg.placement == "demand" else None
        if cfg.uncovered_only:  # only where no RSU sees (some edge does: _check_candidates)
            allowed = ~self.rsu_covered
            weight = (
                allowed.astype(np.float64) if weight is None else np.where(allowed, weight, 0.0)
            )
            if weight.sum() <= 0:  # demand never uses an uncovered edge: uniform among them
                weight = allowed.astype(np.float64)
        n = self._count(rng, cfg)
        short = []  # (incident, edges asked for, edges drawn) of stretches the road cut
        for i in range(n):
            start, end = self._interval(rng, cfg)
            stretch = [self._pick(rng, weight, net.num_edges)]
            length = int(rng.integers(cfg.edges[0], cfg.edges[1] + 1))
            while (
                len(stretch) < length
            ):  # onward along the road, by weight (uniform where all weigh 0)
                last = stretch[-1]
                head = net.edge_dst[last]
                nxt = net.out_edges[net.out_ptr[head] : net.out_ptr[head + 1]]
                taken = stretch + [int(net.reverse_edge[x]) for x in stretch]
                nxt = nxt[~np.isin(nxt, taken)]
                if cfg.uncovered_only:
                    nxt = nxt[~self.rsu_covered[nxt]]
                if not len(nxt):
                    break
                w = None if weight is None else weight[nxt] + 1e-12
                stretch.append(int(nxt[self._pick(rng, w, len(nxt))]))
            if len(stretch) < length:
                short.append((i, length, len(stretch)))
            both = rng.random() < cfg.both_directions
            edges = list(stretch)
            if both:
                edges += [
                    int(r)
                    for r in net.reverse_edge[stretch]
                    if r >= 0 and not (cfg.uncovered_only and self.rsu_covered[r])
                ]
            self.inc_start_s[i], self.inc_end_s[i] = start, end
            self.inc_jam_fraction[i] = rng.uniform(*cfg.jam_fraction)
            self.inc_speed_factor[i] = rng.uniform(*cfg.speed_factor)
            self.inc_capacity_factor[i] = rng.uniform(*cfg.capacity_factor)
            self.inc_edges[i, : len(edges)] = edges
        self.n_incidents = n
        if short:
            i, asked, got = short[0]
            road = "uncovered edge" if cfg.uncovered_only else "edge"
            self.warn_short(
                "disruptions.incidents.edges",
                f"{len(short)} of {n} drawn incidents got a shorter stretch than drawn from"
                f" [{cfg.edges[0]}, {cfg.edges[1]}] (incident {i}: {got} of {asked} edges), where"
                f" the road gave no new {road}",
            )

    def _draw_surges(self, rng: np.random.Generator) -> None:
        cfg, net = self.cfg.disruptions.surges, self.net
        weight = self.node_weight if cfg.placement == "demand" else None
        n = self._count(rng, cfg)
        for j in range(n):
            start, end = self._interval(rng, cfg)
            center = self._pick(rng, weight, net.num_nodes)
            radius = float(rng.uniform(*cfg.radius_m))
            area = np.hypot(*(self.edge_mid - net.node_xy[center]).T) <= radius
            area |= (net.edge_src == center) | (net.edge_dst == center)
            self.surge_start_s[j], self.surge_end_s[j] = start, end
            self.surge_center[j], self.surge_radius_m[j] = center, radius
            self.surge_vehicles[j] = rng.integers(cfg.vehicles[0], cfg.vehicles[1] + 1)
            self.surge_area[j] = area
            room = int(net.capacity[area].sum())
            if room < self.surge_vehicles[j]:
                self.warn_short(
                    "disruptions.surges.vehicles",
                    f"surge {j} drew {int(self.surge_vehicles[j])} vehicles, but its area (radius"
                    f" {radius:g} m around node {net.node_ids[center]}) holds only {room}: at most"
                    f" {room} are placed",
                )
        self.n_surges = n

    def _draw_outages(self, rng: np.random.Generator) -> None:
        cfg = self.cfg.disruptions.rsu_outages
        n = self._count(rng, cfg)
        if n:
            self.outage_rsu[:n] = rng.choice(len(self.rsu_names), size=n, replace=False)
        for k in range(n):
            self.outage_start_s[k], self.outage_end_s[k] = self._interval(rng, cfg)
        self.n_outages = n

    # ------------------------------------------------------------------ reading
    def incidents(self) -> list[tuple[float, float, np.ndarray, float, float, float]]:
        """The drawn incidents as schedule entries (start, end, edges, speed, capacity, jam)."""
        return [
            (
                float(self.inc_start_s[i]),
                float(self.inc_end_s[i]),
                self.inc_edges[i][self.inc_edges[i] >= 0],
                float(self.inc_speed_factor[i]),
                float(self.inc_capacity_factor[i]),
                float(self.inc_jam_fraction[i]),
            )
            for i in range(self.n_incidents)
        ]

    def rsus_down(self, t: float) -> np.ndarray:
        """(R,) bool: the RSUs out at time ``t``."""
        down = np.zeros(len(self.rsu_names), bool)
        n = self.n_outages
        on = (self.outage_start_s[:n] <= t) & (t < self.outage_end_s[:n])
        down[self.outage_rsu[:n][on]] = True
        return down

    def surge_epoch(self, j: int, t: float) -> int:
        """Which batch of surge ``j``'s vehicles is on the map at ``t`` (-1: none)."""
        a, b = self.surge_start_s[j], self.surge_end_s[j]
        if not a <= t < b:
            return -1
        return int(np.floor((t - a) / self.cfg.disruptions.surges.respawn_s + 1e-9))

    def table(self) -> list[dict]:
        """What was drawn this episode, one record per disruption (plain Python values)."""
        net, out = self.net, []

        def labels(edges):
            return [
                [net.node_ids[net.edge_src[x]], net.node_ids[net.edge_dst[x]]]
                for x in edges.tolist()
            ]

        for i, (start, end, edges, sf, cf, jam) in enumerate(self.incidents()):
            out.append(
                {
                    "kind": "incident",
                    "index": i,
                    "start_s": start,
                    "end_s": end,
                    "edges": labels(edges),
                    "jam_fraction": jam,
                    "speed_factor": sf,
                    "capacity_factor": cf,
                }
            )
        for j in range(self.n_surges):
            out.append(
                {
                    "kind": "surge",
                    "index": j,
                    "start_s": float(self.surge_start_s[j]),
                    "end_s": float(self.surge_end_s[j]),
                    "edges": labels(np.flatnonzero(self.surge_area[j])),
                    "center": net.node_ids[self.surge_center[j]],
                    "radius_m": float(self.surge_radius_m[j]),
                    "vehicles": int(self.surge_vehicles[j]),
                }
            )
        for k in range(self.n_outages):
            out.append(
                {
                    "kind": "rsu_outage",
                    "index": k,
                    "start_s": float(self.outage_start_s[k]),
                    "end_s": float(self.outage_end_s[k]),
                    "rsu": self.rsu_names[self.outage_rsu[k]],
                }
            )
        return out
