"""What a snapshot may hold: a per-array schema, checked before a restore writes anything.

The compiled loops index with the restored arrays unchecked, so an out-of-range edge id in a
snapshot would crash the process, and a NaN position would run on as nonsense. Every value a
snapshot restores into a subsystem is checked against the target simulator first:

- **Generic rules**, for every attribute: an array keeps the target's dtype and shape (the
  first axis of a growable buffer, :attr:`ArraySpec.grows`, may differ); a number stays a
  number of the same kind (int, float, bool); any other value keeps the target's type (a
  generator, a list, a deque, a dict; ``None`` on either side is let through); a dict of
  arrays keeps the target's keys; float arrays and numbers are finite, and arrays nested in
  lists, tuples, dicts and deques too.
- **The schema** (:data:`SCHEMA`, by class name, or a class attribute ``_snapshot_schema``)
  refines an attribute with an :class:`ArraySpec`: a value range whose ends may name a size
  of the target (``"E"`` edges, ``"N"`` nodes, ``"C"`` CAVs, ``"V"`` vehicle rows, ``"P"``
  traffic phases, ``"R"`` booked requests, ``"I"``, ``"S"`` and ``"O"`` the capacities for
  drawn incidents, surges and RSU outages, ``"U"`` RSUs), and whether NaN (an unset time)
  is allowed. A dict of arrays (the request book's columns) is checked per entry as
  ``attr.key``, or all entries as ``attr.*``.
- **Invariants** (:data:`INVARIANTS`) relate arrays: a vehicle's position lies on its edge,
  a CAV's next edge leaves the node it drives to, a record count fits its buffer.

A failed check raises ``ValueError`` naming the attribute's path and the offending value. A
later restructuring of the state extends :data:`SCHEMA` (or declares ``_snapshot_schema``)
for its new arrays; arrays it does not declare still get the generic rules.
"""

from __future__ import annotations

import math
import warnings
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


_TIME = ArraySpec(nan=True)
_COUNT = ArraySpec(0)
SCHEMA: dict[str, dict[str, ArraySpec]] = {
    "Simulator": {
        "t": _COUNT,
        "_ticks": _COUNT,
        "idle_target": ArraySpec(-1, "N"),
        "odometer_m": ArraySpec(0.0),
        "empty_m": ArraySpec(0.0),
        "pickups_acc": _COUNT,
        "dropoffs_acc": _COUNT,
        "cav_tasks": _COUNT,
        "info_gain_acc": ArraySpec(0.0),
    },
    "Vehicles": {"edge": ArraySpec(0, "E"), "pos_m": ArraySpec(0.0), "wait_s": ArraySpec(0.0)},
    "Traffic": {
        "_bg": ArraySpec(0, "V"),
        "_stalled": ArraySpec(0, "V"),
        "counts": _COUNT,
        "capacity": _COUNT,
        "_segment": ArraySpec(-1),
        "teleports": _COUNT,
        "speed_mps": ArraySpec(0.0),
        "stalled0": ArraySpec(0, "V+1"),
        "n_live": ArraySpec(0, "V+1"),
    },
    "DigitalTwin": {
        "k_hat": ArraySpec(0.0),
        # live RSU coverage and the `uncovered` AoI set change size with RSU outages
        "_rsu_edges": ArraySpec(0, "E", grows=True),
        "_aoi_edges": ArraySpec(0, "E", grows=True),
    },
    # the drawn schedule's sorted breakpoints are padded with +inf up to the ranges' maxima
    "Disruptions": {
        "breakpoints": ArraySpec(0.0, inf=True),
        "n_incidents": ArraySpec(0, "I+1"),
        "inc_edges": ArraySpec(-1, "E"),
        "n_surges": ArraySpec(0, "S+1"),
        "surge_center": ArraySpec(-1, "N"),
        "n_outages": ArraySpec(0, "O+1"),
        "outage_rsu": ArraySpec(-1, "U"),
    },
    "Fleet": {
        "phase": ArraySpec(0, 4),
        "pickup": ArraySpec(-1, "N"),
        "dropoff": ArraySpec(-1, "N"),
        "next_edge": ArraySpec(-1, "E"),
        "task_start_s": _TIME,
        "task_pickup_s": _TIME,
    },
    "Metrics": {
        "time_s": ArraySpec(grows=True),
        "phase": ArraySpec(0, "P", grows=True),
        "n": _COUNT,
        "mean_aoi_s": ArraySpec(0.0, grows=True),
        "twin_error": ArraySpec(grows=True),
        "tasks_completed": ArraySpec(0, grows=True),
    },
    "RequestBook": {
        "n": _COUNT,
        "_cols.*": ArraySpec(nan=True, grows=True),
        "_cols.pickup_node": ArraySpec(0, "N", grows=True),
        "_cols.dropoff_node": ArraySpec(0, "N", grows=True),
        "_cols.status": ArraySpec(0, 5, grows=True),
        "_cols.cav": ArraySpec(-1, "C", grows=True),
    },
    "Service": {"cav_request": ArraySpec(-1, "R")},
}


def _sizes(sim: Simulator, states: dict[str, dict[str, Any]]) -> dict[str, int]:
    book = states.get("service.book", {})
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
    }


def _bound(b: Bound, sizes: dict[str, int]) -> float | None:
    if not isinstance(b, str):
        return b
    name, _, plus = b.partition("+")
    return sizes[name] + (int(plus) if plus else 0)


def shown(x: Any) -> str:
    """A value for a message: its repr (of the Python scalar, for a numpy one), cut to 40
    characters."""
    text = repr(x.item() if isinstance(x, np.generic) else x)
    return text if len(text) <= 40 else text[:37] + "..."


def _at(i: Any) -> str:
    return "[" + ", ".join(str(int(j)) for j in i) + "]" if len(i) else ""


def _check_values(where: str, v: Any, spec: ArraySpec, sizes: dict[str, int]) -> None:
    """Finiteness and range of an array or a number (fast when it passes: the location of a
    bad value is looked for only then)."""
    lo, hi = _bound(spec.lo, sizes), _bound(spec.hi, sizes)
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
        if (lo is not None and v < lo) or (
            hi is not None and (v >= hi if isinstance(v, int) else v > hi)
        ):
            raise ValueError(
                f"snapshot: {where} is {v!r}, outside {_span(lo, hi, isinstance(v, int))}"
            )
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
        has_nan = True  # allowed NaNs (and +inf padding): the range test skips them
    if lo is None and hi is None:
        return
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN array has no min
        vmin, vmax = (np.nanmin(v), np.nanmax(v)) if has_nan else (v.min(), v.max())
        low = lo is not None and vmin < lo
        high = hi is not None and (vmax >= hi if is_int else vmax > hi)
        if not (low or high):
            return
        bad = (v < lo if lo is not None else False) | (
            (v >= hi if is_int else v > hi) if hi is not None else False
        )
    i = tuple(np.argwhere(bad)[0])
    raise ValueError(f"snapshot: {where}{_at(i)} is {shown(v[i])}, outside {_span(lo, hi, is_int)}")


def _span(lo: float | None, hi: float | None, is_int: bool) -> str:
    return f"[{lo if lo is not None else '-inf'}, {hi if hi is not None else 'inf'}" + (
        ")" if is_int and hi is not None else "]"
    )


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
    where: str, v: Any, current: Any, spec: ArraySpec | None, sizes: dict[str, int]
) -> None:
    """One attribute's value ``v`` against the target's ``current`` value and its spec."""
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
        _check_values(where, v, spec or ArraySpec(), sizes)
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
    if isinstance(current, dict) and isinstance(v, dict) and spec is None:
        return  # dicts of arrays are checked per entry by the caller
    _check_nested(where, v)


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


def _queue(sim: Simulator, st: dict[str, Any], path: str) -> None:
    for entry in st.get("_queue") or ():
        edges = entry[2] if isinstance(entry, tuple) and len(entry) == 4 else None
        if (
            isinstance(edges, np.ndarray)
            and len(edges)
            and (edges.min() < 0 or edges.max() >= sim.net.num_edges)
        ):
            raise ValueError(
                f"snapshot: {path}._queue holds an edge id outside [0, {sim.net.num_edges})"
            )


INVARIANTS: dict[
    str, Callable[[Simulator, dict[str, Any], str, dict[str, dict[str, Any]]], None]
] = {
    "Vehicles": lambda sim, st, path, states: _vehicles(sim, st, path),
    "Fleet": lambda sim, st, path, states: _fleet(sim, st, states),
    "Metrics": lambda sim, st, path, states: _buffer(
        st, path, "n", [v for v in st.values() if isinstance(v, np.ndarray)]
    ),
    "RequestBook": lambda sim, st, path, states: _buffer(
        st, path, "n", list((st.get("_cols") or {}).values())
    ),
    "Simulator": lambda sim, st, path, states: _clock(sim, st),
    "DigitalTwin": lambda sim, st, path, states: _queue(sim, st, path),
}


def validate(sim: Simulator, targets: dict[str, Any], states: dict[str, dict[str, Any]]) -> None:
    """Check every restored value (``states``: path → attribute → value, already copied out of
    the snapshot) against the target subsystems before anything is written into them."""
    sizes = _sizes(sim, states)
    for path, state in states.items():
        obj = targets[path]
        current = obj.__dict__
        specs = specs_of(obj)
        for name, v in state.items():
            where = f"{path}.{name}" if path else name
            now = current.get(name)
            if (
                isinstance(v, dict)
                and isinstance(now, dict)
                and any(isinstance(x, np.ndarray) for x in now.values())
            ):
                if set(v) != set(now):
                    raise ValueError(
                        f"snapshot: {where} has the keys {sorted(map(str, v))}; this"
                        f" simulator's are {sorted(map(str, now))}"
                    )
                for key, x in v.items():
                    check_value(
                        f"{where}[{key!r}]", x, now.get(key), _spec(specs, f"{name}.{key}"), sizes
                    )
                continue
            check_value(where, v, now, _spec(specs, name), sizes)
        check = INVARIANTS.get(type(obj).__name__)
        if check is not None:
            check(sim, state, path or "simulator", states)
