"""Snapshots of the simulator: capture and restore everything that changes during an episode.

:func:`capture` walks the :class:`~carshare_env.core.simulator.Simulator` generically, with no
list of fields to keep up to date:

- **Containers** are the simulator and every object of a ``carshare_env.core`` class reachable
  from it through attributes: the traffic and its vehicles, the twin, the fleet, the task log,
  the metrics, the task source, the on-demand service with its request book and Poisson
  source, and whatever such objects a later version adds. Each container's attributes are
  copied; on restore they are written back into the *same* objects of the target simulator
  (found at the same attribute path), so references others hold (the env's observation
  builder, the renderer) stay valid.
- **Values** are copied deeply: numpy arrays (views stay views of their copied base),
  numpy ``Generator`` s by ``bit_generator.state``, lists / tuples / dicts / deques / sets
  recursively, other objects by their ``__dict__`` (else ``copy.deepcopy``). Shared
  references stay shared: the demand generator is one object for the task source and the
  on-demand service, and it is one object again after a restore.
- **Static objects** are left out, and the target keeps its own: objects of a static type
  (:data:`STATIC_TYPES`: the road network, configs, the router with its CSR matrix, the
  traffic schedule, the turn table, scipy sparse matrices), callables (functions, bound
  methods, compiled kernels) and the build-time tables named in :data:`STATIC_ATTRS` or in a
  class attribute ``_snapshot_static`` (the twin's sensing candidates and RSU coverage, the
  demand node sets, the planner's exp table, who the simulator's controller controls). A
  reference to a static object inside a value is stored by its attribute path and resolved
  in the target.
- **Caches** (:data:`DERIVED_ATTRS` or a class attribute ``_snapshot_derived``, e.g. the
  planner's per-tick route cache) are not stored; they are emptied on restore and refill
  with the same values.

A snapshot is a plain ``dict`` (arrays, numbers, small token objects) that pickles. It
carries the config (and its fingerprint) and a fingerprint of the network; :func:`restore`
rejects a snapshot of another config or network with a ``ValueError`` naming the
differences. Before it writes anything, :func:`restore` checks every value against the
per-array schema of :mod:`~carshare_env.core.snapshot_schema` (dtype, shape, range,
finiteness), so a failed restore leaves the simulator as it was. It rebuilds objects of the
package's own classes only (``carshare_env.*``), and numpy bit generators by name.

**Trust.** A *pickled* snapshot runs code while it unpickles, before any of these checks, as
``pickle`` itself warns: load pickles only from a source you trust. An attribute that can be
neither copied nor pickled raises a ``TypeError`` naming it: declare it static
(``_snapshot_static``) or make it copyable.
"""

from __future__ import annotations

import copy
import hashlib
import importlib
import json
import weakref
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import BaseModel

from carshare_env.config import ENGINE_SECTIONS, dotted_items, results_dump
from carshare_env.core import snapshot_schema
from carshare_env.core.network import RoadNetwork
from carshare_env.core.routing import Router
from carshare_env.core.snapshot_schema import Simulator
from carshare_env.core.traffic import Schedule, TurnTable

FORMAT = "carshare_env.simulator_snapshot"
#: the snapshot format version, written into every snapshot (the simulator's, the env's, the
#: single-agent view's) and required on load: a change to what a snapshot holds bumps it, so
#: a file saved by another version is refused with one clear line instead of restoring wrong
VERSION = 2


def check_version(kind: str, got: Any) -> None:
    """``ValueError`` unless a ``kind`` snapshot's ``version`` entry is :data:`VERSION`."""
    if type(got) is int and got == VERSION:
        return
    shown = "none" if got is None else repr(got)
    raise ValueError(
        f"{kind} snapshot format version {shown} does not match the version this carshare-env"
        f" reads ({VERSION}): take the snapshot again with this version"
    )


try:  # scipy sparse matrices and arrays (the router's CSR structure)
    from scipy.sparse import issparse as _issparse
except ImportError:  # pragma: no cover - scipy is a core dependency

    def _issparse(x: Any) -> bool:
        return False


# objects that a tick never changes: built from the config when the simulator is made
STATIC_TYPES: tuple[type, ...] = (RoadNetwork, BaseModel, Router, Schedule, TurnTable)
# build-time tables and controller settings, by class name (a class may also declare
# ``_snapshot_static``)
STATIC_ATTRS: dict[str, frozenset[str]] = {
    "Simulator": frozenset(
        {  # set by the env that drives it (checked); build-time lookups; scratch
            "controlled_phases",
            "controlled_cavs",
            "_controlled_phase",
            "_phase_starts",
            "_record_buf",
            "kernels",  # the engine, chosen at construction (a snapshot moves between engines)
            "kernels_reason",
            "_compiled",
        }
    ),
    "DigitalTwin": frozenset(
        # (rsu_covered, _always_seen, _rsu_edges, aoi_mask, _aoi_edges change with RSU
        # outages: stored)
        {
            "rsu_table",
            "candidates",
            "candidate_table",
            "compiled",
            "_n_sensors",  # scratch of the compiled sensing, zero between calls
        }
    ),
    "Traffic": frozenset({"_scratch", "compiled"}),  # scratch of the compiled tick; engine
    "RepeatedTasks": frozenset({"pickups", "p_w", "dropoffs", "d_w"}),
    "ScriptedTrips": frozenset({"trips"}),
    "DispatchedTasks": frozenset({"pickups"}),
    "PoissonRequests": frozenset({"origins", "rate_per_s", "dests", "d_w", "multiplier"}),
}
# caches: not stored, emptied on restore (a class may also declare ``_snapshot_derived``)
DERIVED_ATTRS: dict[str, frozenset[str]] = {}

_IMMUTABLE = (type(None), bool, int, float, complex, str, bytes, np.generic, range, type(Ellipsis))
_CORE = "carshare_env.core."
_OWN = "carshare_env."  # the only modules whose classes a restore rebuilds
# the numpy bit generators a snapshot may name
BIT_GENERATORS = {
    name: getattr(np.random, name) for name in ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64")
}
# the top-level keys of a simulator snapshot
REQUIRED_KEYS = (
    "format",
    "version",
    "config_name",
    "config",
    "config_fingerprint",
    "network_fingerprint",
    "controlled_phases",
    "controlled_cavs",
    "sim_time_s",
    "objects",
)


def bit_generator(name: Any) -> type:
    """The numpy bit-generator class a snapshot names (only numpy's own)."""
    klass = BIT_GENERATORS.get(name) if isinstance(name, str) else None
    if klass is None:
        raise ValueError(
            f"snapshot: unknown bit generator {name!r} (one of {', '.join(BIT_GENERATORS)})"
        )
    return klass


def own_class(name: Any, where: str) -> type:
    """The class ``module.Qualname`` of this package that a snapshot names; any other is refused
    (the loader never imports a module the data names outside ``carshare_env``)."""
    if not isinstance(name, str) or not name.startswith(_OWN) or "." not in name:
        raise ValueError(
            f"snapshot: {where} names class {name!r}, which is not one of carshare_env's"
        )
    module, _, qual = name.rpartition(".")
    try:
        klass = getattr(importlib.import_module(module), qual)
    except (ImportError, AttributeError):
        raise ValueError(
            f"snapshot: {where} names class {name!r}, which this version does not have"
        ) from None
    if not isinstance(klass, type):
        raise ValueError(f"snapshot: {where} names {name!r}, which is not a class")
    return klass


@dataclass(frozen=True, eq=False)
class StaticRef:
    """A static object of the target, by attribute path from the simulator."""

    path: str


@dataclass(frozen=True, eq=False)
class ContainerRef:
    """A container of the target, by attribute path from the simulator ('' is the simulator)."""

    path: str


@dataclass(frozen=True, eq=False)
class RngState:
    """A numpy ``Generator``: its bit generator's name and state."""

    bit_generator: str
    state: dict


@dataclass(frozen=True, eq=False)
class ArrayView:
    """A view into another (copied) array: rebuilt on the restored base with the same layout."""

    base: np.ndarray
    offset: int
    shape: tuple
    strides: tuple
    dtype: np.dtype


@dataclass(frozen=True, eq=False)
class ObjectState:
    """A plain object rebuilt from its ``__dict__``."""

    cls: type
    state: dict


# ---------------------------------------------------------------------- rules


def _static_type(v: Any) -> bool:
    return isinstance(v, STATIC_TYPES) or _issparse(v)


def _names(table: dict[str, frozenset[str]], attr: str, obj: Any) -> frozenset[str]:
    out = set(table.get(type(obj).__name__, ()))
    for klass in type(obj).__mro__:
        out.update(getattr(klass, attr, ()) or ())
    return frozenset(out)


def _is_container(v: Any) -> bool:
    """An object of a core class that a restore updates in place (frozen dataclasses such as a
    ``Trip`` are values: copied, never written into)."""
    return (
        type(v).__module__.startswith(_CORE)
        and hasattr(v, "__dict__")
        and not _static_type(v)
        and not isinstance(v, type)
        and not getattr(getattr(v, "__dataclass_params__", None), "frozen", False)
    )


def _skipped(v: Any) -> bool:
    """Static at attribute level: static types and code (functions, methods, compiled kernels)."""
    return _static_type(v) or (
        callable(v) and not _is_container(v) and not isinstance(v, np.ndarray)
    )


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _walk(sim: Any) -> tuple[dict[int, str], dict[int, str], list[tuple[str, Any]]]:
    """Containers (id → path, in breadth-first order) and static objects (id → first path)."""
    containers: dict[int, str] = {}
    statics: dict[int, str] = {}
    order: list[tuple[str, Any]] = []
    queue: deque = deque([("", sim)])
    while queue:
        path, obj = queue.popleft()
        if id(obj) in containers:
            continue
        containers[id(obj)] = path
        order.append((path, obj))
        static_names = _names(STATIC_ATTRS, "_snapshot_static", obj)
        for name, v in vars(obj).items():
            if name in static_names or _skipped(v):
                if not isinstance(v, _IMMUTABLE):
                    statics.setdefault(id(v), _join(path, name))
            elif _is_container(v):
                queue.append((_join(path, name), v))
    return containers, statics, order


def _resolve(sim: Any, path: str) -> Any:
    obj = sim
    if not isinstance(path, str):
        raise ValueError(f"snapshot: an object path must be a string, got {path!r}")
    for part in path.split(".") if path else ():
        if not part.isidentifier() or part.startswith("__"):
            raise ValueError(f"snapshot: malformed object path {path!r}")
        obj = getattr(obj, part, None)
        if obj is None:
            return None
    return obj


# ---------------------------------------------------------------------- export


class _Exporter:
    def __init__(self, containers: dict[int, str], statics: dict[int, str]) -> None:
        self.containers, self.statics = containers, statics
        self.memo: dict[int, Any] = {}
        self._keep: list[Any] = []  # keeps temporaries alive so that their ids stay unique

    def __call__(self, v: Any, where: str) -> Any:
        if isinstance(v, _IMMUTABLE):
            return v
        i = id(v)
        if i in self.memo:
            return self.memo[i]
        if i in self.containers:
            out: Any = ContainerRef(self.containers[i])
        elif i in self.statics:
            out = StaticRef(self.statics[i])
        elif isinstance(v, np.ndarray):
            out = self._array(v, where)
        elif isinstance(v, np.random.Generator):
            bg = v.bit_generator
            out = RngState(type(bg).__name__, copy.deepcopy(bg.state))
        elif type(v) is list:
            out = []
            self.memo[i] = out
            out.extend(self(x, where) for x in v)
        elif type(v) is tuple:
            out = tuple(self(x, where) for x in v)
        elif type(v) is dict:
            out = {}
            self.memo[i] = out
            for k, x in v.items():
                out[self(k, where)] = self(x, where)
        elif type(v) is deque:
            out = deque((self(x, where) for x in v), maxlen=v.maxlen)
        elif type(v) in (set, frozenset):
            out = type(v)(self(x, where) for x in v)
        elif _static_type(v):
            raise TypeError(
                f"snapshot: {where} holds a static {type(v).__name__} that is not an attribute of"
                " the simulator's subsystems; it cannot be referenced"
            )
        elif hasattr(v, "__dict__") and not isinstance(v, type) and not callable(v):
            out = ObjectState(type(v), {})
            self.memo[i] = out
            out.state.update({k: self(x, f"{where}.{k}") for k, x in vars(v).items()})
        else:
            try:
                out = copy.deepcopy(v)
            except Exception as exc:
                raise TypeError(
                    f"snapshot: cannot copy {where} ({type(v).__module__}.{type(v).__qualname__}):"
                    f" {exc}. Declare it static (a class attribute _snapshot_static) or make it"
                    " copyable"
                ) from None
        self.memo[i] = out
        self._keep.append(v)
        return out

    def _array(self, v: np.ndarray, where: str) -> Any:
        root = v
        while isinstance(root.base, np.ndarray):
            root = root.base
        if root is v or v.dtype.hasobject or root.dtype.hasobject:
            return (
                copy.deepcopy(v) if v.dtype.hasobject else v.copy(order="K")
            )  # "K": same strides as v
        base = self(root, where)  # the base is copied once and shared by all its views
        offset = v.__array_interface__["data"][0] - root.__array_interface__["data"][0]
        return ArrayView(base, int(offset), tuple(v.shape), tuple(v.strides), v.dtype)


# ---------------------------------------------------------------------- import


class _Importer:
    def __init__(self, containers: dict[str, Any], sim: Any) -> None:
        self.containers, self.sim = containers, sim
        self.memo: dict[int, Any] = {}

    def __call__(self, v: Any) -> Any:
        if isinstance(v, _IMMUTABLE):
            return v
        i = id(v)
        if i in self.memo:
            return self.memo[i]
        if isinstance(v, ContainerRef):
            if v.path not in self.containers:
                raise ValueError(
                    f"snapshot: a reference names the object '{v.path}', which the snapshot does"
                    " not hold"
                )
            out: Any = self.containers[v.path]
        elif isinstance(v, StaticRef):
            out = _resolve(self.sim, v.path)
            if out is None:
                raise ValueError(f"snapshot: this simulator has no static object at '{v.path}'")
        elif isinstance(v, np.ndarray):
            out = (
                copy.deepcopy(v) if v.dtype.hasobject else v.copy(order="K")
            )  # never alias the snapshot
        elif isinstance(v, ArrayView):
            base = self(v.base)
            out = np.ndarray(v.shape, v.dtype, buffer=base, offset=v.offset, strides=v.strides)
        elif isinstance(v, RngState):
            out = np.random.Generator(bit_generator(v.bit_generator)())
            out.bit_generator.state = copy.deepcopy(v.state)
        elif type(v) is list:
            out = []
            self.memo[i] = out
            out.extend(self(x) for x in v)
        elif type(v) is tuple:
            out = tuple(self(x) for x in v)
        elif type(v) is dict:
            out = {}
            self.memo[i] = out
            for k, x in v.items():
                out[self(k)] = self(x)
        elif type(v) is deque:
            out = deque((self(x) for x in v), maxlen=v.maxlen)
        elif type(v) in (set, frozenset):
            out = type(v)(self(x) for x in v)
        elif isinstance(v, ObjectState):
            if not (isinstance(v.cls, type) and v.cls.__module__.startswith(_OWN)):
                raise ValueError(
                    f"snapshot: an object of class {getattr(v.cls, '__module__', '?')}."
                    f"{getattr(v.cls, '__qualname__', v.cls)!r} is not one of carshare_env's"
                )
            out = object.__new__(v.cls)
            self.memo[i] = out
            out.__dict__.update({k: self(x) for k, x in v.state.items()})
        else:
            out = copy.deepcopy(v)
        self.memo[i] = out
        return out


# ---------------------------------------------------------------------- fingerprints

_fingerprints: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def config_fingerprint(cfg: BaseModel) -> str:
    """SHA-256 of the config's canonical JSON, engine choice left out
    (:func:`~carshare_env.config.results_dump`): a snapshot moves between engines."""
    return hashlib.sha256(json.dumps(results_dump(cfg), sort_keys=True).encode()).hexdigest()


def network_fingerprint(net: RoadNetwork) -> str:
    """SHA-256 of the network's arrays (so a changed GraphML file is noticed)."""
    h = hashlib.sha256()
    for arr in (
        net.node_xy,
        net.edge_src,
        net.edge_dst,
        net.length_m,
        net.speed_mps,
        net.lanes,
        net.k_max_vpm,
    ):
        h.update(np.ascontiguousarray(arr).tobytes())
    h.update(repr(list(net.node_ids)).encode())
    return h.hexdigest()


def _identity(sim: Simulator) -> dict[str, Any]:
    got = _fingerprints.get(sim)
    if got is None or got[0] is not sim.cfg or got[1] is not sim.net:
        got = (sim.cfg, sim.net, config_fingerprint(sim.cfg), network_fingerprint(sim.net))
        _fingerprints[sim] = got
    return {"config_fingerprint": got[2], "network_fingerprint": got[3]}


# ---------------------------------------------------------------------- API


def rng_state(gen: np.random.Generator) -> dict[str, Any]:
    """A ``Generator``'s state as plain data (its bit generator's name and state)."""
    return {
        "bit_generator": type(gen.bit_generator).__name__,
        "state": copy.deepcopy(gen.bit_generator.state),
    }


def rng_from_state(state: dict[str, Any]) -> np.random.Generator:
    """A new ``Generator`` in the state :func:`rng_state` recorded."""
    if not isinstance(state, dict) or "bit_generator" not in state or "state" not in state:
        raise ValueError(
            (
                "snapshot: a generator state must be a dict with 'bit_generator' and 'state',"
                f" got {state!r}"
            )[:200]
        )
    gen = np.random.Generator(bit_generator(state["bit_generator"])())
    try:
        gen.bit_generator.state = copy.deepcopy(state["state"])
    except (TypeError, ValueError, KeyError) as exc:
        raise ValueError(f"snapshot: a malformed {state['bit_generator']} state ({exc})") from None
    return gen


def capture(sim: Simulator) -> dict[str, Any]:
    """A snapshot of everything in ``sim`` that a tick may change (see the module docstring)."""
    containers, statics, order = _walk(sim)
    export = _Exporter(containers, statics)
    objects: dict[str, dict[str, Any]] = {}
    for path, obj in order:
        static_names = _names(STATIC_ATTRS, "_snapshot_static", obj)
        derived = _names(DERIVED_ATTRS, "_snapshot_derived", obj)
        state = {}
        for name, v in vars(obj).items():
            if name in static_names or name in derived or _skipped(v):
                continue
            state[name] = export(v, _join(path, name) or type(obj).__name__)
        cls = type(obj)
        objects[path] = {"class": f"{cls.__module__}.{cls.__qualname__}", "state": state}
    return {
        "format": FORMAT,
        "version": VERSION,
        "config_name": sim.cfg.name,
        "config": sim.cfg.model_dump(mode="json"),
        **_identity(sim),
        "controlled_phases": [int(p) for p in sim.controlled_phases],
        "controlled_cavs": np.asarray(sim.controlled_cavs, bool).tolist(),
        "sim_time_s": float(sim.t),
        "objects": objects,
    }


def check(sim: Simulator, snap: Any) -> None:
    """Raise ``ValueError`` unless ``snap`` is a snapshot that fits ``sim``."""
    if not isinstance(snap, dict) or snap.get("format") != FORMAT:
        got = (
            type(snap).__name__
            if not isinstance(snap, dict)
            else f"a dict with format {snap.get('format')!r}"
        )
        raise ValueError(
            f"not a carshare-env simulator snapshot (got {got}); make one with state_dict()"
        )
    check_version("simulator", snap.get("version"))
    missing = [k for k in REQUIRED_KEYS if k not in snap]
    if missing:
        raise ValueError(
            f"snapshot is missing key(s) {missing} (a truncated or edited snapshot?); make one with"
            " state_dict()"
        )
    if not isinstance(snap["objects"], dict) or "" not in snap["objects"]:
        raise ValueError("snapshot: 'objects' must be a dict holding the simulator ('')")
    ident = _identity(sim)
    if snap["config_fingerprint"] != ident["config_fingerprint"]:
        mine, theirs = (
            dotted_items(results_dump(sim.cfg)),
            dotted_items(
                {k: v for k, v in snap.get("config", {}).items() if k not in ENGINE_SECTIONS}
            ),
        )
        diff = sorted(
            k for k in set(mine) | set(theirs) if mine.get(k, "<unset>") != theirs.get(k, "<unset>")
        )
        shown = ", ".join(
            f"{k} ({theirs.get(k, '<unset>')!r} in the snapshot, {mine.get(k, '<unset>')!r} here)"
            for k in diff[:5]
        )
        more = f" and {len(diff) - 5} more" if len(diff) > 5 else ""
        raise ValueError(
            f"snapshot of config '{snap.get('config_name')}' does not fit this simulator's config"
            f" '{sim.cfg.name}': differing fields {shown or '(none listed)'}{more}"
        )
    if snap["network_fingerprint"] != ident["network_fingerprint"]:
        raise ValueError(
            f"snapshot of config '{snap.get('config_name')}' was taken on a different road network"
            " (same config, other graph: a changed GraphML file?)"
        )
    phases = [int(p) for p in sim.controlled_phases]
    cavs = np.asarray(sim.controlled_cavs, bool).tolist()
    if snap["controlled_phases"] != phases or snap["controlled_cavs"] != cavs:
        raise ValueError(
            "snapshot was taken with another controller setting (controlled phases"
            f" {snap['controlled_phases']}, CAVs {snap['controlled_cavs']}); this simulator"
            f" controls phases {phases}, CAVs {cavs} (restore a parallel-env snapshot into a"
            " parallel env, a single-agent one into a single-agent env)"
        )


def restore(sim: Simulator, snap: dict[str, Any]) -> None:
    """Write a snapshot of :func:`capture` back into ``sim`` (a simulator of the same config).

    Atomic: every value is read and checked (:mod:`~carshare_env.core.snapshot_schema`)
    before the first is written, so a ``ValueError`` leaves ``sim`` unchanged."""
    check(sim, snap)
    objects = snap["objects"]
    targets: dict[str, Any] = {}
    for path in sorted(objects, key=lambda p: (str(p).count(".") + bool(p), str(p))):
        rec = objects[path]
        if (
            not isinstance(rec, dict)
            or not isinstance(rec.get("state"), dict)
            or "class" not in rec
        ):
            raise ValueError(f"snapshot: object '{path}' must be a dict with 'class' and 'state'")
        obj = _resolve(sim, path)
        cls_name = f"{type(obj).__module__}.{type(obj).__qualname__}" if obj is not None else None
        if obj is None or cls_name != rec["class"]:
            if obj is not None and not _is_container(obj):
                raise ValueError(
                    f"snapshot: '{path}' is a {cls_name} here, a {rec['class']} in the snapshot"
                )
            klass = own_class(rec["class"], f"object '{path}'")
            obj = object.__new__(
                klass
            )  # a container this simulator does not have (yet): rebuilt from state
        else:
            _check_names(obj, path, rec["state"])
        targets[path] = obj
    load = _Importer(targets, sim)
    states = {
        path: {name: load(v) for name, v in rec["state"].items()} for path, rec in objects.items()
    }
    snapshot_schema.validate(sim, targets, states)  # nothing is written before this passes
    for path, state in states.items():
        obj = targets[path]
        obj.__dict__.update(state)
        for name in _names(DERIVED_ATTRS, "_snapshot_derived", obj):
            cache = obj.__dict__.get(name)
            if hasattr(cache, "clear"):
                cache.clear()


def _check_names(obj: Any, path: str, state: dict[str, Any]) -> None:
    """The snapshot holds exactly the attributes a capture of ``obj`` would (none missing,
    none foreign)."""
    static_names = _names(STATIC_ATTRS, "_snapshot_static", obj)
    derived = _names(DERIVED_ATTRS, "_snapshot_derived", obj)
    want = {
        n
        for n, v in vars(obj).items()
        if n not in static_names and n not in derived and not _skipped(v)
    }
    missing, extra = sorted(want - set(state)), sorted(set(state) - want - static_names - derived)
    where = f"'{path}'" if path else "the simulator"
    if missing:
        raise ValueError(
            f"snapshot: {where} lacks attribute(s) {missing} (a truncated or edited snapshot?)"
        )
    foreign = extra  # e.g. a name that would shadow a method, or an attribute of another version
    if foreign:
        raise ValueError(
            f"snapshot: {where} holds attribute(s) {foreign} that this version does not have"
        )
