"""What a snapshot may hold: a per-array schema, checked before a restore writes anything.

The compiled loops index with the restored arrays unchecked, so an out-of-range edge id in a
snapshot would crash the process, and a NaN position would run on as nonsense. Every value a
snapshot restores into a subsystem is checked against the target simulator first:

- **Generic rules**, for every attribute: an array keeps the target's dtype and shape (the
  first axis of a growable buffer, :attr:`ArraySpec.grows`, may differ); a number stays a
  number of the same kind (int, float, bool); any other value keeps the target's type (a
  generator, a list, a deque, a dict; ``None`` on either side is let through); a dict keeps
  the target's keys (the generators by subsystem, the request book's columns, each scripted
  CAV's next trip), and each entry is checked as ``attr.key``; float arrays and numbers are
  finite, and arrays nested in lists, tuples, dicts and deques too.
- **The schema** (:data:`SCHEMA`, by class name, or a class attribute ``_snapshot_schema``)
  refines an attribute with an :class:`ArraySpec`, beside the attribute's other facts: a
  value range whose ends may name a size of the target (``"E"`` edges, ``"N"`` nodes, ``"C"``
  CAVs, ``"V"`` vehicle rows, ``"P"`` traffic phases, ``"R"`` booked requests, ``"I"``,
  ``"S"`` and ``"O"`` the capacities for drawn incidents, surges and RSU outages, ``"U"``
  RSUs, ``"H"`` ``horizon_s``) or the snapshot's own clock
  (``"T"``: a time stamp of the past is at most the clock), or that is a ``[lo, hi]`` range
  field of the config (:attr:`ArraySpec.within`: a drawn value lies in the range it was drawn
  from); whether NaN (an unset time) is allowed; which leading rows are in use
  (:attr:`ArraySpec.rows`, the count that says so: the padding after them is never read); and
  its order against another attribute (an end is not before its start) or itself (sorted,
  no entry twice). A dict's entries are checked as ``attr.key``, or all as ``attr.*``.
- **Invariants** (:data:`INVARIANTS`) relate what a range cannot: a vehicle's position lies on
  its edge, a CAV's next edge leaves the node it drives to, a record count fits its buffer,
  the drawn schedule's breakpoints are those of its drawn rows, the twin's data in flight and
  the task log are records of their fixed shape.

A failed check raises ``ValueError`` naming the attribute's path and the offending value. A
later restructuring of the state extends :data:`SCHEMA` (or declares ``_snapshot_schema``)
for its new arrays; arrays it does not declare still get the generic rules.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

#: the :class:`~carshare_env.core.simulator.Simulator` a snapshot belongs to (not imported:
#: the simulator imports this module, and arrows point one way)
Simulator = Any

Bound = float | int | str | None


@dataclass(frozen=True)
class ArraySpec:
    """Allowed values of one array (or number) of a snapshot.

    ``lo`` is the lowest value, ``hi`` one past the highest for ints and the highest for
    floats; either may name a size of the target (see the module docstring)."""

    lo: Bound = None
    hi: Bound = None
    nan: bool = False  # NaN allowed (e.g. a time that is not set yet)
    inf: bool = False  # +inf allowed (padding of a sorted buffer sized for a maximum)
    grows: bool = False  # the first axis may differ from the target's (a buffer that grows)
    lo_open: bool = False  # ``lo`` itself is outside the range (a factor in (0, 1])
    #: a ``[lo, hi]`` range field of the config (dotted path, e.g.
    #: ``"disruptions.incidents.jam_fraction"``): the values lie inside it (to rounding), as
    #: a value drawn from that range does; it replaces ``lo`` and ``hi``
    within: str | None = None
    #: the count attribute of the same subsystem that says how many leading rows are in use:
    #: the range and order checks read those rows only (the padding after them is never read)
    rows: str | None = None
    not_below: str | None = None  # an attribute of the subsystem: no entry is below its entry
    not_above: str | None = None  # an attribute of the subsystem: no entry is above its entry
    ascending: bool = False  # sorted, non-decreasing (a buffer that searchsorted reads)
    distinct: bool = False  # no value twice (each RSU out at most once)
    fixed: bool = False  # the target's own value (one that the config fixes)


_COUNT = ArraySpec(0)
_PAST = ArraySpec(0.0, "T")  # a time stamp of the past: at most the snapshot's clock
_PAST_OR_UNSET = ArraySpec(0.0, "T", nan=True)
_FACTOR = ArraySpec(0.0, 1.0, lo_open=True)  # a multiplier in (0, 1]
_POSITIVE = ArraySpec(0.0, lo_open=True)


def _drawn(count: str, within: str | None = None, **facts: Any) -> ArraySpec:
    """A drawn row's value: its rows in use are the first ``count``; a time of the episode
    (``[0, horizon_s]``) unless it lies ``within`` a range field of the config."""
    if within is None:
        facts.setdefault("lo", 0.0)
        facts.setdefault("hi", "H")
    return ArraySpec(within=within, rows=count, **facts)


_INC = "disruptions.incidents."
SCHEMA: dict[str, dict[str, ArraySpec]] = {
    "Simulator": {
        "_n_ticks": ArraySpec(fixed=True),  # the horizon's ticks, which the config fixes
        "t": _COUNT,
        "_ticks": _COUNT,
        "idle_next_decision_s": ArraySpec(0.0),
        "idle_target": ArraySpec(-1, "N"),
        "odometer_m": ArraySpec(0.0),
        "empty_m": ArraySpec(0.0, not_above="odometer_m"),  # a part of the distance driven
        "pickups_acc": _COUNT,
        "dropoffs_acc": _COUNT,
        "cav_tasks": _COUNT,
        "info_gain_acc": ArraySpec(0.0),
    },
    "Vehicles": {"edge": ArraySpec(0, "E"), "pos_m": ArraySpec(0.0), "wait_s": ArraySpec(0.0)},
    "Traffic": {
        "_bg": ArraySpec(0, "V"),
        "_stalled": ArraySpec(0, "V"),
        "_surge_rows": ArraySpec(0, "V"),
        "_surge_epoch": ArraySpec(-1),
        # the schedule's factors in force, the lanes they leave open, the capacity with them
        "speed_factor": _FACTOR,
        "capacity_factor": _FACTOR,
        "vfree_eff": _POSITIVE,
        "lanes_eff": _POSITIVE,
        "capacity": ArraySpec(1),  # at least one vehicle (network.edge_capacity)
        "counts": _COUNT,
        "_segment": ArraySpec(-1),
        "teleports": _COUNT,
        "speed_mps": ArraySpec(0.0),
        "stalled0": ArraySpec(0, "V+1"),
        "n_live": ArraySpec(0, "V+1"),
    },
    "DigitalTwin": {
        "k_hat": ArraySpec(0.0),
        # the time of the data the twin holds, and of the newest observation (delivered or
        # in flight): both of the past, and the data not newer than the newest observation
        "u_prime": ArraySpec(0.0, "T", not_above="_u_obs"),
        "_u_obs": _PAST,
        # live RSU coverage and the `uncovered` AoI set change size with RSU outages
        "_rsu_edges": ArraySpec(0, "E", grows=True),
        "_aoi_edges": ArraySpec(0, "E", grows=True),
    },
    # the drawn rows in use are the first n_*; each value lies in the config range it is drawn
    # from, each time in the episode, each end not before its start; the sorted breakpoints
    # are padded with +inf up to the ranges' maxima
    "Disruptions": {
        "breakpoints": ArraySpec(0.0, inf=True, ascending=True),
        "n_incidents": ArraySpec(0, "I+1"),
        "inc_start_s": _drawn("n_incidents"),
        "inc_end_s": _drawn("n_incidents", not_below="inc_start_s"),
        "inc_jam_fraction": _drawn("n_incidents", _INC + "jam_fraction"),
        "inc_speed_factor": _drawn("n_incidents", _INC + "speed_factor"),
        "inc_capacity_factor": _drawn("n_incidents", _INC + "capacity_factor"),
        "inc_edges": ArraySpec(-1, "E"),
        "n_surges": ArraySpec(0, "S+1"),
        "surge_start_s": _drawn("n_surges"),
        "surge_end_s": _drawn("n_surges", not_below="surge_start_s"),
        "surge_center": _drawn("n_surges", lo=0, hi="N"),
        "surge_radius_m": _drawn("n_surges", "disruptions.surges.radius_m"),
        "surge_vehicles": _drawn("n_surges", "disruptions.surges.vehicles"),
        "n_outages": ArraySpec(0, "O+1"),
        "outage_start_s": _drawn("n_outages"),
        "outage_end_s": _drawn("n_outages", not_below="outage_start_s"),
        "outage_rsu": _drawn("n_outages", lo=0, hi="U", distinct=True),
    },
    "Fleet": {
        "phase": ArraySpec(0, 4),
        "phase_since_s": _PAST,
        "pickup": ArraySpec(-1, "N"),
        "dropoff": ArraySpec(-1, "N"),
        "next_edge": ArraySpec(-1, "E"),
        "dwell_until_s": ArraySpec(0.0),
        "task_start_s": _PAST_OR_UNSET,
        "task_pickup_s": _PAST_OR_UNSET,
    },
    "Metrics": {
        "time_s": ArraySpec(0.0, "T", grows=True, rows="n", ascending=True),
        "phase": ArraySpec(0, "P", grows=True),
        "n": _COUNT,
        "mean_aoi_s": ArraySpec(0.0, grows=True),
        "twin_error": ArraySpec(0.0, grows=True),
        "tasks_completed": ArraySpec(0, grows=True),
    },
    "RequestBook": {
        "n": _COUNT,
        "_cols.*": ArraySpec(nan=True, grows=True),
        "_cols.request_id": ArraySpec(0, "R", grows=True, rows="n"),
        "_cols.pickup_node": ArraySpec(0, "N", grows=True),
        "_cols.dropoff_node": ArraySpec(0, "N", grows=True),
        "_cols.request_s": ArraySpec(0.0, "T", grows=True, rows="n"),
        "_cols.earliest_s": ArraySpec(0.0, "H", grows=True, rows="n"),
        "_cols.max_wait_s": ArraySpec(0.0, grows=True, rows="n", lo_open=True),
        "_cols.status": ArraySpec(0, 5, grows=True),
        "_cols.cav": ArraySpec(-1, "C", grows=True),
        # when a request was assigned, picked up, delivered or dropped: NaN until then
        **{
            f"_cols.{c}": ArraySpec(0.0, "T", nan=True, grows=True, rows="n")
            for c in ("assign_s", "pickup_s", "dropoff_s", "dropped_s")
        },
    },
    "Service": {"cav_request": ArraySpec(-1, "R"), "next_dispatch_s": ArraySpec(0.0)},
    "ScriptedTrips": {"_next.*": _COUNT},  # each scripted CAV's next trip
}


def _sizes(sim: Simulator, states: dict[str, dict[str, Any]]) -> dict[str, float]:
    book = states.get("service.book", {})
    clock = states.get("", {}).get("t")
    return {
        "E": sim.net.num_edges,
        "N": sim.net.num_nodes,
        "C": sim.n_cavs,
        "V": len(sim.traffic.veh.edge),
        "P": len(sim.phase_names),
        "R": int(book.get("n", 0)) if isinstance(book.get("n", 0), int) else 0,
        # the drawn disruptions' capacities and the RSUs (built from the config)
        "I": len(sim.disruptions.inc_start_s),
        "S": len(sim.disruptions.surge_start_s),
        "O": len(sim.disruptions.outage_start_s),
        "U": len(sim.twin.rsus_down),
        "H": float(sim.horizon_s),
        # the snapshot's own clock, checked first (NaN, which no comparison fails, until it
        # is a number)
        "T": float(clock) if _kind(clock) in ("int", "float") else math.nan,
    }


#: what a named upper bound is, for messages
_BOUND_NOTES = {"T": "up to the snapshot's clock t", "H": "up to horizon_s"}


def _bound(b: Bound, sizes: dict[str, float]) -> float | None:
    if not isinstance(b, str):
        return b
    name, _, plus = b.partition("+")
    return sizes[name] + (int(plus) if plus else 0)


class _Range:
    """A spec's range, resolved against the target: ``lo``/``hi`` (None: unbounded), whether
    each end is excluded, and the cuts that comparisons use (a draw from a config range, and a
    time stamp of the clock, to rounding)."""

    __slots__ = ("spec", "lo", "hi", "lo_open", "hi_open", "low", "high")

    def __init__(self, spec: ArraySpec, sizes: dict[str, float], is_int: bool) -> None:
        self.spec = spec
        self.lo, self.hi = _bound(spec.lo, sizes), _bound(spec.hi, sizes)
        drawn = spec.within is not None  # a draw from the config's [lo, hi]: both ends in
        self.lo_open = spec.lo_open
        self.hi_open = is_int and self.hi is not None and not drawn
        rounded_lo = drawn and not is_int
        rounded_hi = not is_int and (drawn or spec.hi == "T")
        self.low = None if self.lo is None else self.lo - (_slack(self.lo) if rounded_lo else 0)
        self.high = None if self.hi is None else self.hi + (_slack(self.hi) if rounded_hi else 0)

    def outside(self, v: Any) -> Any:
        """Where ``v`` (a number or an array; NaN never counts) lies outside the range."""
        low = False if self.low is None else (v <= self.low if self.lo_open else v < self.low)
        high = False if self.high is None else (v >= self.high if self.hi_open else v > self.high)
        return low | high

    def span(self) -> str:
        """The range for a message, and what it is."""
        lo = "-inf" if self.lo is None else self.lo
        hi = "inf" if self.hi is None else self.hi
        within, hi_name = self.spec.within, self.spec.hi
        named = _BOUND_NOTES.get(hi_name) if isinstance(hi_name, str) else None
        note = f" (the config's {within})" if within else f" ({named})" if named else ""
        return f"{'(' if self.lo_open else '['}{lo}, {hi}{')' if self.hi_open else ']'}{note}"


def _slack(b: float) -> float:
    return 1e-9 * max(1.0, abs(b))


def shown(x: Any) -> str:
    """A value for a message: its repr (of the Python scalar, for a numpy one), cut to 40
    characters."""
    text = repr(x.item() if isinstance(x, np.generic) else x)
    return text if len(text) <= 40 else text[:37] + "..."


def _at(i: Any) -> str:
    return "[" + ", ".join(str(int(j)) for j in i) + "]" if len(i) else ""


def _check_values(
    where: str, v: Any, spec: ArraySpec, sizes: dict[str, float], rows: int | None = None
) -> None:
    """Finiteness and range of an array or a number (fast when it passes: the location of a
    bad value is looked for only then). ``rows``: the range covers the leading rows in use."""
    if not isinstance(v, np.ndarray):  # a Python number
        if (
            isinstance(v, float)
            and not math.isfinite(v)
            and not (spec.nan and math.isnan(v))
            and not (spec.inf and v == math.inf)
        ):
            raise ValueError(
                f"snapshot: {where} is {v!r}; it must be finite"
                + ("" if spec.nan else " (NaN is not allowed)")
            )
        r = _Range(spec, sizes, isinstance(v, int))
        if (r.lo is not None or r.hi is not None) and r.outside(v):
            raise ValueError(f"snapshot: {where} is {v!r}, outside {r.span()}")
        return
    if v.size == 0 or v.dtype.kind not in "iuf":
        return
    is_int = v.dtype.kind in "iu"
    has_nan = False
    if not is_int and not np.isfinite(v).all():
        bad = (np.isinf(v) & ~(spec.inf & (v > 0))) | (np.isnan(v) if not spec.nan else False)
        if bad.any():
            i = np.argwhere(bad)[0]
            raise ValueError(
                f"snapshot: {where}{_at(i)} is {shown(v[tuple(i)])}; it must be finite"
                + ("" if spec.nan else " (NaN is not allowed)")
            )
        has_nan = spec.nan  # allowed NaNs: the range test leaves them out
    if spec.lo is None and spec.hi is None:
        return
    r = _Range(spec, sizes, is_int)
    used = v if rows is None else v[:rows]
    known = used[~np.isnan(used)] if has_nan else used
    if not known.size or not (r.outside(known.min()) or r.outside(known.max())):
        return  # (+inf padding lies inside a range with no upper end)
    with np.errstate(invalid="ignore"):  # NaN compares False
        bad = r.outside(used)
    i = tuple(np.argwhere(bad)[0])
    raise ValueError(f"snapshot: {where}{_at(i)} is {shown(used[i])}, outside {r.span()}")


def _check_nested(where: str, v: Any) -> None:
    """Float arrays and numbers nested in containers are finite (NaN allowed: unset times)."""
    if isinstance(v, np.ndarray):
        if v.dtype.kind == "f" and np.isinf(v).any():
            raise ValueError(f"snapshot: {where} holds an infinite value")
    elif isinstance(v, float) and np.isinf(v):
        raise ValueError(f"snapshot: {where} holds an infinite value")
    elif isinstance(v, (list, tuple, deque, set, frozenset)):
        for x in v:
            _check_nested(where, x)
    elif isinstance(v, dict):
        for x in v.values():
            _check_nested(where, x)


def _kind(x: Any) -> str | None:
    if isinstance(x, (bool, np.bool_)):
        return "bool"
    if isinstance(x, (int, np.integer)):
        return "int"
    if isinstance(x, (float, np.floating)):
        return "float"
    return None


def check_value(
    where: str,
    v: Any,
    current: Any,
    spec: ArraySpec | None,
    sizes: dict[str, float],
    rows: int | None = None,
) -> None:
    """One attribute's value ``v`` against the target's ``current`` value and its spec
    (``rows``: how many leading rows are in use, when the spec names its count)."""
    if spec is not None and spec.fixed and _kind(v) is not None and v != current:
        raise ValueError(
            f"snapshot: {where} is {shown(v)}; this simulator's is {shown(current)} (its config"
            " fixes it)"
        )
    if isinstance(current, np.ndarray):
        if not isinstance(v, np.ndarray):
            raise ValueError(
                f"snapshot: {where} must be an array ({current.dtype}, shape {current.shape}),"
                f" got {type(v).__name__}"
            )
        if v.dtype != current.dtype:
            raise ValueError(
                f"snapshot: {where} has dtype {v.dtype}; this simulator's is {current.dtype}"
            )
        grows = spec is not None and spec.grows
        if (
            (v.shape[1:] != current.shape[1:] or v.ndim != current.ndim)
            if grows
            else v.shape != current.shape
        ):
            raise ValueError(
                f"snapshot: {where} has shape {v.shape}; this simulator's is {current.shape}"
            )
        _check_values(where, v, spec or ArraySpec(), sizes, rows)
        return
    k_now, k_new = _kind(current), _kind(v)
    if k_now is not None:
        if k_new != k_now and not (k_now == "float" and k_new == "int"):
            raise ValueError(
                f"snapshot: {where} must be {'an' if k_now == 'int' else 'a'} {k_now}, got"
                f" {type(v).__name__} {shown(v)}"
            )
        if k_new in ("int", "float"):
            _check_values(
                where, v.item() if isinstance(v, np.generic) else v, spec or ArraySpec(), sizes
            )
        return
    if current is not None and v is not None and type(v) is not type(current):
        # a generator stays a generator, a deque a deque, a list a list: every field is declared
        raise ValueError(
            f"snapshot: {where} must be a {type(current).__name__}, got {type(v).__name__}"
            f" {shown(v)}"
        )
    _check_nested(where, v)


def _rows_in_use(v: Any, spec: ArraySpec | None, state: dict[str, Any]) -> int | None:
    """How many leading rows of ``v`` its spec's count says are in use (None: all of them, or
    a count that is not one, which its own check reports)."""
    if spec is None or spec.rows is None or not isinstance(v, np.ndarray):
        return None
    n = state.get(spec.rows)
    return n if type(n) is int and 0 <= n <= len(v) else None


def _check_order(
    where: str, prefix: str, v: Any, spec: ArraySpec | None, state: dict[str, Any], rows: Any
) -> None:
    """A spec's order facts: against another attribute of the subsystem (``prefix`` is its
    path), and of the array itself (sorted, distinct)."""
    if (
        spec is None
        or not (spec.not_below or spec.not_above or spec.ascending or spec.distinct)
        or not isinstance(v, np.ndarray)
        or v.dtype.kind not in "iuf"
    ):
        return
    if rows is None and spec.rows is not None:
        return  # a count out of range: its own check says so
    used = v[:rows] if rows is not None else v
    for other, below in ((spec.not_below, True), (spec.not_above, False)):
        ref = state.get(other) if other else None
        if not isinstance(ref, np.ndarray) or ref.shape != v.shape:
            continue  # (its own check reports a bad one)
        ref = ref[: len(used)]
        with np.errstate(invalid="ignore"):  # an unset (NaN) time is in no order
            bad = used < ref if below else used > ref
        if bad.any():
            i = tuple(np.argwhere(bad)[0])
            raise ValueError(
                f"snapshot: {where}{_at(i)} is {shown(used[i])},"
                f" {'below' if below else 'above'} {prefix}{other}{_at(i)} ({shown(ref[i])})"
            )
    if spec.ascending and len(used) > 1:
        down = np.flatnonzero(used[1:] < used[:-1])
        if len(down):
            i = int(down[0]) + 1
            raise ValueError(
                f"snapshot: {where}[{i}] is {shown(used[i])}, below {where}[{i - 1}]"
                f" ({shown(used[i - 1])}); it must be sorted"
            )
    if spec.distinct and len(np.unique(used)) < len(used):
        seen = {}
        for i, x in enumerate(used.tolist()):
            if x in seen:
                raise ValueError(
                    f"snapshot: {where}[{i}] is {x!r}, as {where}[{seen[x]}] is; each value"
                    " appears once"
                )
            seen[x] = i


def _spec(specs: dict[str, ArraySpec], name: str) -> ArraySpec | None:
    if name in specs:
        return specs[name]
    head = name.split(".", 1)[0]
    return specs.get(f"{head}.*") if "." in name else None


def specs_of(obj: Any) -> dict[str, ArraySpec]:
    """The schema of a subsystem: :data:`SCHEMA` by class name, and ``_snapshot_schema`` of
    its classes."""
    out = dict(SCHEMA.get(type(obj).__name__, {}))
    for klass in reversed(type(obj).__mro__):
        out.update(getattr(klass, "_snapshot_schema", None) or {})
    return out


# ---------------------------------------------------------------------- invariants


def _vehicles(sim: Simulator, st: dict[str, Any], path: str) -> None:
    edge, pos, active = st.get("edge"), st.get("pos_m"), st.get("active")
    if not all(isinstance(x, np.ndarray) for x in (edge, pos, active)):
        return
    over = active & (pos > sim.net.length_m[edge] + 1e-6)
    if over.any():
        i = int(np.flatnonzero(over)[0])
        raise ValueError(
            f"snapshot: {path}.pos_m[{i}] = {pos[i]!r} lies beyond the end of its edge"
            f" {int(edge[i])} ({sim.net.length_m[edge[i]]:g} m)"
        )


def _fleet(sim: Simulator, st: dict[str, Any], states: dict[str, dict[str, Any]]) -> None:
    nxt, veh = st.get("next_edge"), states.get("traffic.veh", {})
    edge = veh.get("edge")
    if not isinstance(nxt, np.ndarray) or not isinstance(edge, np.ndarray):
        return
    c = len(nxt)
    go = np.flatnonzero(nxt >= 0)
    wrong = go[sim.net.edge_src[nxt[go]] != sim.net.edge_dst[edge[:c][go]]]
    if len(wrong):
        i = int(wrong[0])
        raise ValueError(
            f"snapshot: fleet.next_edge[{i}] = {int(nxt[i])} does not leave the node CAV {i}'s edge"
            f" {int(edge[i])} leads to"
        )


def _buffer(st: dict[str, Any], path: str, count: str, arrays: list[np.ndarray]) -> None:
    n = st.get(count)
    if isinstance(n, int) and arrays and any(n > len(a) for a in arrays):
        raise ValueError(
            f"snapshot: {path}.{count} = {n} exceeds its buffers' length"
            f" {min(len(a) for a in arrays)}"
        )


def _clock(sim: Simulator, st: dict[str, Any]) -> None:
    t, ticks = st.get("t"), st.get("_ticks")
    if (
        isinstance(t, (int, float))
        and isinstance(ticks, int)
        and abs(t - ticks * sim.dt) > 1e-6 * max(1.0, abs(t))
    ):
        raise ValueError(
            f"snapshot: the clock t = {t!r} s is not _ticks ({ticks}) times dt ({sim.dt:g} s)"
        )


def _number(x: Any) -> bool:
    return _kind(x) in ("int", "float") and math.isfinite(x)


def _queue(sim: Simulator, st: dict[str, Any], path: str, clock: float) -> None:
    """The twin's data in flight: (arrival, observation time, edges, densities) records, the
    observations of the past, in order of arrival."""
    last = -math.inf
    for k, entry in enumerate(st.get("_queue") or ()):
        where = f"snapshot: {path}._queue[{k}]"
        if not (isinstance(entry, tuple) and len(entry) == 4):
            raise ValueError(
                f"{where} must be a tuple (arrival_s, observed_s, edges, k_obs), got {shown(entry)}"
            )
        due, t_obs, edges, k_obs = entry
        if not (_number(due) and _number(t_obs) and 0.0 <= t_obs <= due):
            raise ValueError(
                f"{where}: its times must be numbers with 0 <= observed_s <= arrival_s, got"
                f" {shown(t_obs)} and {shown(due)}"
            )
        if t_obs > clock + _slack(clock):
            raise ValueError(f"{where} was observed at {t_obs!r} s, after the clock t = {clock!r}")
        if due < last:
            raise ValueError(f"{where} arrives at {due!r} s, before the record ahead of it")
        last = due
        if not (
            isinstance(edges, np.ndarray)
            and isinstance(k_obs, np.ndarray)
            and edges.ndim == k_obs.ndim == 1
            and edges.dtype.kind in "iu"
            and k_obs.dtype.kind == "f"
            and len(edges) == len(k_obs)
        ):
            raise ValueError(f"{where} must hold an int array of edges and a float array beside it")
        if len(edges) and (edges.min() < 0 or edges.max() >= sim.net.num_edges):
            raise ValueError(
                f"snapshot: {path}._queue holds an edge id outside [0, {sim.net.num_edges})"
            )
        if not (np.isfinite(k_obs).all() and (k_obs >= 0).all()):
            raise ValueError(f"{where} holds a density that is negative or not finite")


#: a task log row: (cav, pickup node, drop-off node, start, pickup and drop-off times, phase)
_TASK_ROW = ("cav", "pickup_node", "dropoff_node", "start_s", "pickup_s", "dropoff_s", "phase")


def _task_log(sim: Simulator, st: dict[str, Any], path: str, clock: float) -> None:
    """Completed tasks: rows of :data:`_TASK_ROW`, ids in range, times in order, of the past."""
    ids = {"cav": sim.n_cavs, "pickup_node": sim.net.num_nodes, "dropoff_node": sim.net.num_nodes}
    ids["phase"] = len(sim.phase_names)
    for k, row in enumerate(st.get("rows") or ()):
        where = f"snapshot: {path}.rows[{k}]"
        if not (isinstance(row, tuple) and len(row) == len(_TASK_ROW)):
            raise ValueError(f"{where} must be a tuple {_TASK_ROW}, got {shown(row)}")
        rec = dict(zip(_TASK_ROW, row))
        for name, n in ids.items():
            if _kind(rec[name]) != "int" or not 0 <= rec[name] < n:
                raise ValueError(f"{where}: {name} is {shown(rec[name])}, outside [0, {n})")
        times = [rec["start_s"], rec["pickup_s"], rec["dropoff_s"]]
        if not (
            all(_number(x) for x in times)
            and 0.0 <= times[0] <= times[1] <= times[2] <= clock + _slack(clock)
        ):
            raise ValueError(
                f"{where}: its times {[shown(x) for x in times]} must be numbers with 0 <="
                f" start_s <= pickup_s <= dropoff_s <= the clock t = {clock!r}"
            )


def _scripted(sim: Simulator, st: dict[str, Any], path: str) -> None:
    """Each scripted CAV's next trip is one of its trips, or one past the last."""
    nxt = st.get("_next")
    trips = sim.tasks_source.trips
    for cav, k in (nxt or {}).items():
        n = len(trips.get(cav, ()))
        if type(k) is int and k > n:
            raise ValueError(
                f"snapshot: {path}._next[{cav!r}] is {k}, but CAV {cav} has {n} scripted trip(s)"
            )


def _schedule(sim: Simulator, st: dict[str, Any], path: str) -> None:
    """The drawn schedule's breakpoints are those of its drawn rows (the traffic applies
    each incident, surge and outage at its breakpoints only)."""
    bp = st.get("breakpoints")
    if not isinstance(bp, np.ndarray):
        return
    want = sim.disruptions.schedule_points(st)
    got = bp[np.isfinite(bp)]
    if len(got) != len(want) or not np.array_equal(got, want):
        wrong = next(
            (i for i, (a, b) in enumerate(zip(got.tolist(), want.tolist())) if a != b),
            min(len(got), len(want)),
        )
        raise ValueError(
            f"snapshot: {path}.breakpoints[{wrong}] is"
            f" {shown(bp[wrong]) if wrong < len(bp) else 'missing'}, but the drawn incidents,"
            f" surges and outages put a breakpoint"
            f" {'at ' + shown(want[wrong]) if wrong < len(want) else 'nowhere'} there"
        )


INVARIANTS: dict[
    str, Callable[[Simulator, dict[str, Any], str, dict[str, dict[str, Any]], float], None]
] = {
    "Vehicles": lambda sim, st, path, states, t: _vehicles(sim, st, path),
    "Fleet": lambda sim, st, path, states, t: _fleet(sim, st, states),
    "Metrics": lambda sim, st, path, states, t: _buffer(
        st, path, "n", [v for v in st.values() if isinstance(v, np.ndarray)]
    ),
    "RequestBook": lambda sim, st, path, states, t: _buffer(
        st, path, "n", list((st.get("_cols") or {}).values())
    ),
    "Simulator": lambda sim, st, path, states, t: _clock(sim, st),
    "DigitalTwin": lambda sim, st, path, states, t: _queue(sim, st, path, t),
    "TaskLog": lambda sim, st, path, states, t: _task_log(sim, st, path, t),
    "ScriptedTrips": lambda sim, st, path, states, t: _scripted(sim, st, path),
    "Disruptions": lambda sim, st, path, states, t: _schedule(sim, st, path),
}


def _config_range(cfg: Any, path: str) -> tuple[float, float]:
    """The ``[lo, hi]`` range field of the config at the dotted ``path``."""
    obj = cfg
    for part in path.split("."):
        obj = getattr(obj, part)
    lo, hi = obj
    return lo, hi


def _resolved(spec: ArraySpec | None, cfg: Any) -> ArraySpec | None:
    """``spec`` with a config range (:attr:`ArraySpec.within`) read into ``lo`` and ``hi``."""
    if spec is None or spec.within is None:
        return spec
    lo, hi = _config_range(cfg, spec.within)
    return dataclasses.replace(spec, lo=lo, hi=hi)


def _check_attr(
    where: str,
    v: Any,
    now: Any,
    spec: ArraySpec | None,
    sizes: dict[str, float],
    state: dict[str, Any],
    prefix: str,
) -> None:
    """One attribute (or dict entry) of a subsystem's ``state``: its value, then its order."""
    rows = _rows_in_use(v, spec, state)
    check_value(where, v, now, spec, sizes, rows)
    _check_order(where, prefix, v, spec, state, rows)


def _check_keys(where: str, v: dict, now: dict) -> None:
    """A dict keeps the target's keys."""
    if set(v) == set(now):
        return
    extra = sorted(map(repr, set(v) - set(now)))
    missing = sorted(map(repr, set(now) - set(v)))
    text = f"snapshot: {where} " + " and ".join(
        [f"has unknown key(s) {', '.join(extra)}"] * bool(extra)
        + [f"lacks the key(s) {', '.join(missing)}"] * bool(missing)
    )
    raise ValueError(text if len(text) <= 200 else text[:197] + "...")


def validate(sim: Simulator, targets: dict[str, Any], states: dict[str, dict[str, Any]]) -> None:
    """Check every restored value (``states``: path → attribute → value, already copied out of
    the snapshot) against the target subsystems before anything is written into them."""
    sizes = _sizes(sim, states)
    for path, state in states.items():
        obj = targets[path]
        current = obj.__dict__
        specs = {name: _resolved(spec, sim.cfg) for name, spec in specs_of(obj).items()}
        prefix = f"{path}." if path else ""
        for name, v in state.items():
            where = f"{prefix}{name}"
            now = current.get(name)
            if isinstance(v, dict) and isinstance(now, dict):
                _check_keys(where, v, now)
                for key, x in v.items():
                    spec = _spec(specs, f"{name}.{key}")
                    _check_attr(f"{where}[{key!r}]", x, now[key], spec, sizes, state, prefix)
            else:
                _check_attr(where, v, now, specs.get(name), sizes, state, prefix)
        invariant = INVARIANTS.get(type(obj).__name__)
        if invariant is not None:
            invariant(sim, state, path or "simulator", states, sizes["T"])
