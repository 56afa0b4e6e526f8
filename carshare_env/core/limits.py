"""What a config may ask of the simulator: sizes checked against a memory budget.

Every field has a range (:mod:`carshare_env.config`), but some combinations inside those
ranges ask for more than a machine holds or than an episode can get through: a tick of
``1e-6`` s over a 1500 s horizon is 1.5e9 ticks of per-tick records, ``rate_per_min:
1e6`` books millions of requests, and 64 drawn surges of 100,000 vehicles reserve 6.4 million
vehicle rows. :func:`check_limits` derives the sizes the simulator preallocates (or grows to)
from the config and the built network, the rows that the ``disruptions`` ranges' maxima can
draw included (:func:`drawn_sizes`), and refuses a config whose sizes exceed the budget
(:func:`memory_budget_bytes`) with a :class:`ConfigError` naming the fields and the computed
size. It also refuses more CAVs than the roads at their start nodes can hold.

The budget is 2 GiB by default; ``CARSHARE_ENV_MEMORY_BUDGET_GIB`` in the environment sets
another (e.g. ``8`` on a big machine).
"""

from __future__ import annotations

import math
import os

import numpy as np

from carshare_env.config import CarShareConfig, ConfigError
from carshare_env.core.network import RoadNetwork

#: GiB the simulator may preallocate for one episode's arrays
#: (``CARSHARE_ENV_MEMORY_BUDGET_GIB`` overrides)
DEFAULT_BUDGET_GIB = 2.0
# bytes per item of what grows with a config's sizes
TICK_BYTES = 6 * 8  # per tick: 5 metric records + one exp-table entry of eq. 2 (float64 / int64)
VEHICLE_BYTES = 5 * 8 + 1  # per vehicle: edge, position, wait, two scratch values, active flag
REQUEST_BYTES = 2 * 12 * 8  # per booked request: 12 columns, up to twice that while the book grows


def memory_budget_bytes() -> int:
    """The budget [bytes]: ``CARSHARE_ENV_MEMORY_BUDGET_GIB`` [GiB] or 2 GiB."""
    raw = os.environ.get("CARSHARE_ENV_MEMORY_BUDGET_GIB", "").strip()
    try:
        gib = float(raw) if raw else DEFAULT_BUDGET_GIB
    except ValueError:
        raise ConfigError(
            f"CARSHARE_ENV_MEMORY_BUDGET_GIB must be a number of GiB, got {raw!r}"
        ) from None
    if not (gib > 0 and math.isfinite(gib)):
        raise ConfigError(f"CARSHARE_ENV_MEMORY_BUDGET_GIB must be > 0, got {raw!r}")
    return int(gib * 2**30)


def _gib(n_bytes: float) -> str:
    return f"{n_bytes / 2**30:.3g} GiB"


def requests_rate_per_s(cfg: CarShareConfig) -> float:
    """[1/s] the highest total request rate of an on-demand config (0 otherwise)."""
    d = cfg.demand
    if d.mode != "on_demand":
        return 0.0
    base = sum(z.rate_per_min for z in d.zones) if d.zones else d.rate_per_min
    mult = max([d.rate_profile.get(p.name, 1.0) for p in cfg.traffic.phases])
    return base * mult / 60.0


def drawn_sizes(cfg: CarShareConfig, net: RoadNetwork) -> dict[str, int]:
    """What the ranges' maxima of ``disruptions`` can draw, as the simulator reserves it:
    vehicle rows of surges (``count[1] x vehicles[1]``) and of incident queues (fixed and
    drawn incidents' stopped vehicles: ``count[1] x 2 edges[1] x ceil(jam_fraction[1] x`` the
    map's largest edge capacity``)``), and the schedule's breakpoints (every start, end and
    surge respawn)."""
    d, t = cfg.disruptions, cfg.traffic
    inc, sur, out = d.incidents, d.surges, d.rsu_outages
    cap_max = int(net.capacity.max(initial=1))
    fixed = sum(len(i.edges) * math.ceil(i.jam_fraction * cap_max) for i in t.incidents)
    queued = inc.count[1] * 2 * inc.edges[1] * math.ceil(inc.jam_fraction[1] * cap_max)
    surge = sur.count[1] * sur.vehicles[1]
    respawns = math.ceil((sur.duration_s[1] + 2 * t.dt_s) / sur.respawn_s) + 1
    points = (
        1  # t = 0
        + 2 * len(t.incidents)
        + len(t.volume)
        + 2 * inc.count[1]
        + sur.count[1] * (respawns + 1)
        + 2 * out.count[1]
    )
    return {"surge_rows": surge, "queue_rows": fixed + queued, "breakpoints": points}


def episode_sizes(cfg: CarShareConfig, net: RoadNetwork) -> dict[str, float]:
    """What one episode of ``cfg`` on ``net`` allocates: ticks, vehicles (background, CAVs,
    and the rows reserved for drawn surges and incident queues), requests, schedule
    breakpoints, and the bytes of each (see the module docstring)."""
    t = cfg.traffic
    ticks = math.ceil((cfg.horizon_s + t.warmup_s) / t.dt_s) + 2
    drawn = drawn_sizes(cfg, net)
    background = max([t.n_vehicles] + [v.n_vehicles for v in t.volume])
    vehicles = background + cfg.fleet.n_cavs + drawn["surge_rows"] + drawn["queue_rows"]
    rate = requests_rate_per_s(cfg)
    requests = rate * cfg.horizon_s
    waiting = rate * (
        cfg.demand.max_wait_s + cfg.demand.dispatch_interval_s
    )  # held by one dispatch
    return {
        "ticks": ticks,
        "tick_bytes": ticks * TICK_BYTES,
        "background": background,
        **drawn,
        "vehicles": vehicles,
        "vehicle_bytes": vehicles * VEHICLE_BYTES,
        "breakpoint_bytes": drawn["breakpoints"] * 8,
        "requests": requests,
        "request_bytes": requests * REQUEST_BYTES,
        "waiting": waiting,
        "dispatch_bytes": waiting * (net.num_nodes + cfg.fleet.n_cavs) * 8,
    }


def check_limits(cfg: CarShareConfig, net: RoadNetwork) -> None:
    """Raise :class:`ConfigError` if an episode of ``cfg`` on ``net`` exceeds the memory budget."""
    budget = memory_budget_bytes()
    s = episode_sizes(cfg, net)
    t, d, dr = cfg.traffic, cfg.demand, cfg.disruptions
    checks = [
        (
            "tick_bytes",
            f"horizon_s = {cfg.horizon_s:g} and traffic.warmup_s = {t.warmup_s:g} at traffic.dt_s ="
            f" {t.dt_s:g} make {s['ticks']:,.0f} ticks, whose per-tick records need",
        ),
        (
            "vehicle_bytes",
            f"traffic.n_vehicles / traffic.volume ({s['background']:,}), fleet.n_cavs"
            f" ({cfg.fleet.n_cavs:,}), disruptions.surges.count x vehicles"
            f" ({dr.surges.count[1]} x {dr.surges.vehicles[1]:,} = {s['surge_rows']:,} rows)"
            " and the incident queues (traffic.incidents, disruptions.incidents.count x edges x"
            f" jam_fraction: {s['queue_rows']:,} rows) make {s['vehicles']:,.0f} vehicle"
            " rows, whose arrays need",
        ),
        (
            "breakpoint_bytes",
            f"disruptions.surges.count x duration_s / respawn_s ({dr.surges.count[1]} x"
            f" {dr.surges.duration_s[1]:g} / {dr.surges.respawn_s:g}) with the other drawn"
            f" starts and ends make {s['breakpoints']:,} schedule breakpoints, which need",
        ),
        (
            "request_bytes",
            f"demand.rate_per_min / demand.zones (peak {s['requests'] / cfg.horizon_s * 60:g} per"
            f" min) over horizon_s = {cfg.horizon_s:g} book about {s['requests']:,.0f} requests,"
            " which need",
        ),
        (
            "dispatch_bytes",
            f"demand.rate_per_min / demand.zones with demand.max_wait_s = {d.max_wait_s:g} keep"
            f" about {s['waiting']:,.0f} requests waiting, whose dispatch cost matrix needs",
        ),
    ]
    for key, text in checks:
        if s[key] > budget:
            raise ConfigError(
                f"{text} {_gib(s[key])}, over the memory budget of {_gib(budget)}"
                " (set CARSHARE_ENV_MEMORY_BUDGET_GIB to allow more)"
            )


def check_fleet_fits(
    cfg: CarShareConfig, net: RoadNetwork, start_nodes: np.ndarray | None, pool: np.ndarray | None
) -> None:
    """Raise :class:`ConfigError` if the CAVs cannot stand on the edges into their start nodes
    (explicit ``start_nodes``, or nodes drawn from ``pool``) without exceeding their capacity."""
    cap_in = np.zeros(net.num_nodes, np.int64)
    np.add.at(cap_in, net.edge_dst, net.capacity)
    n = cfg.fleet.n_cavs
    if start_nodes is not None:
        nodes, counts = np.unique(start_nodes, return_counts=True)
        over = np.flatnonzero(counts > cap_in[nodes])
        if len(over):
            v = int(nodes[over[0]])
            raise ConfigError(
                f"fleet.start_nodes puts {int(counts[over[0]])} CAVs at node '{net.node_ids[v]}',"
                f" whose incoming edges hold {int(cap_in[v])} vehicles"
            )
        return
    if pool is not None:
        room = int(cap_in[np.unique(pool)].sum())
        if n > room:
            raise ConfigError(
                f"fleet.n_cavs = {n}: the edges into the {len(np.unique(pool))} start nodes"
                f" (demand.pickup_nodes) hold only {room} vehicles"
            )
