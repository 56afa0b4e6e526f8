"""Snapshots of the simulator: a copy of the state that each subsystem declares.

Every class of the simulator's state says which of its attributes are what, in class
attributes beside its code:

- ``state_fields``: the episode's state. A snapshot copies these values, and a restore writes
  them back. For a dataclass such as :class:`~carshare_env.core.fleet.Fleet`, its fields are
  its state, except the ones it declares otherwise.
- ``part_fields``: the subsystems it holds (the simulator's traffic, twin, fleet, ...). Each
  is copied by its own declaration, at its attribute path (``"traffic.veh"``), and written
  back into the *same* object of the target, so references that others hold (the env's
  observation builder, the renderer) stay valid.
- ``static_fields``: what is built once from the config and the network (the network, the
  configs, the router, the schedule, sensing candidates, exp tables, the engine). A restore's
  target keeps its own.
- ``cache_fields``: derived values, such as the planner's per-tick route cache. They are not
  stored, and a restore empties them; they refill with the same values.

An attribute that a class declares in none of these makes :func:`capture` raise a
``TypeError`` naming it. So a new attribute is never silently left out of a snapshot, and
never silently captured either: its owner declares it.

**Values** are copied deeply: numpy arrays (views stay views of their copied base), numpy
``Generator`` s by ``bit_generator.state``, numbers and strings, and lists, tuples, dicts,
deques and sets of them. Shared references stay shared: the demand generator is one object
for the task source (or the on-demand service) and :attr:`Simulator.rngs`, and it is one
object again after a restore. A value that is a static object of some subsystem (the twin's
RSU coverage before any outage is the disruptions' table) is stored by that attribute path.
Any other object in a state field raises a ``TypeError`` naming the field.

A snapshot is a plain ``dict`` (arrays, numbers, small token objects) that pickles. It
carries the config (and its fingerprint) and a fingerprint of the network; :func:`restore`
rejects a snapshot of another config or network with a ``ValueError`` naming the
differences. Before it writes anything, :func:`restore` checks every value against the
per-array schema of :mod:`~carshare_env.core.snapshot_schema` (dtype, shape, range,
finiteness), so a failed restore leaves the simulator as it was. It builds no object from a
class that the snapshot names: the subsystems are the target's own, and the only objects made
are numpy arrays and generators (by the bit generator's name, one of numpy's own).

**Trust.** A *pickled* snapshot runs code while it unpickles, before any of these checks, as
``pickle`` itself warns: load pickles only from a source you trust.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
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
from carshare_env.core.snapshot_schema import Simulator

FORMAT = "carshare_env.simulator_snapshot"
#: the snapshot format version, written into every snapshot (the simulator's, the env's, the
#: single-agent view's) and required on load: a change to what a snapshot holds bumps it, so
#: a file saved by another version is refused with one clear line instead of restoring wrong
VERSION = 4


def check_version(kind: str, got: Any) -> None:
    """``ValueError`` unless a ``kind`` snapshot's ``version`` entry is :data:`VERSION`."""
    if type(got) is int and got == VERSION:
        return
    shown = "none" if got is None else repr(got)
    raise ValueError(
        f"{kind} snapshot format version {shown} does not match the version this carshare-env"
        f" reads ({VERSION}): take the snapshot again with this version"
    )


_IMMUTABLE = (type(None), bool, int, float, complex, str, bytes, np.generic, range, type(Ellipsis))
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


@dataclass(frozen=True, eq=False)
class StaticRef:
    """A static object of the target, by attribute path from the simulator."""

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


class RetiredToken:
    """What a token class of an older format unpickles as (format 2's ``ContainerRef`` and
    ``ObjectState``, see :data:`RETIRED_TOKENS`): an old pickle then loads, and the version
    check refuses it with its one line, instead of ``pickle`` failing on a missing class. It
    is never restored from."""


#: token classes that older snapshot formats pickled and this one no longer has
RETIRED_TOKENS = ("ContainerRef", "ObjectState")


def __getattr__(name: str) -> type:
    if name in RETIRED_TOKENS:  # pickle looks old tokens up here (module __getattr__)
        return RetiredToken
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# ---------------------------------------------------------------------- declarations


@dataclass(frozen=True)
class Fields:
    """What a class declares of its attributes (see the module docstring)."""

    state: tuple[str, ...]
    parts: tuple[str, ...]
    static: tuple[str, ...]
    cache: tuple[str, ...]


_declared: dict[type, Fields] = {}


def fields_of(cls: type) -> Fields:
    """The declared fields of ``cls``; ``TypeError`` if it declares none (it has no snapshot)."""
    got = _declared.get(cls)
    if got is not None:
        return got
    parts = tuple(getattr(cls, "part_fields", ()))
    static = tuple(getattr(cls, "static_fields", ()))
    cache = tuple(getattr(cls, "cache_fields", ()))
    state = getattr(cls, "state_fields", None)
    if state is None and dataclasses.is_dataclass(cls):
        other = set(parts) | set(static) | set(cache)
        state = tuple(f.name for f in dataclasses.fields(cls) if f.name not in other)
    if state is None:
        raise TypeError(
            f"snapshot: {cls.__module__}.{cls.__qualname__} declares no state_fields, so it has"
            " no snapshot"
        )
    got = Fields(tuple(state), parts, static, cache)
    names = [*got.state, *got.parts, *got.static, *got.cache]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise TypeError(f"snapshot: {cls.__qualname__} declares {twice} more than once")
    _declared[cls] = got
    return got


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def parts(sim: Any) -> list[tuple[str, Any]]:
    """The simulator and its subsystems, by attribute path (``""`` is the simulator), in
    breadth-first order of their ``part_fields``. ``TypeError`` if one of them has an
    attribute that its class does not declare, or lacks one that it declares."""
    out: list[tuple[str, Any]] = []
    queue: deque = deque([("", sim)])
    while queue:
        path, obj = queue.popleft()
        f = fields_of(type(obj))
        undeclared = sorted(set(vars(obj)) - {*f.state, *f.parts, *f.static, *f.cache})
        if undeclared:
            raise TypeError(
                f"snapshot: {path or 'the simulator'} ({type(obj).__name__}) has attribute(s)"
                f" {undeclared} that its class declares in none of state_fields, part_fields,"
                " static_fields and cache_fields"
            )
        absent = [n for n in (*f.state, *f.parts) if n not in vars(obj)]
        if absent:
            raise TypeError(
                f"snapshot: {path or 'the simulator'} ({type(obj).__name__}) lacks the"
                f" declared field(s) {absent}"
            )
        out.append((path, obj))
        for name in f.parts:
            v = getattr(obj, name)
            if v is not None:
                queue.append((_join(path, name), v))
    return out


def _statics(found: list[tuple[str, Any]]) -> dict[int, str]:
    """Static objects (id → first attribute path), for references to them inside values."""
    out: dict[int, str] = {}
    for path, obj in found:
        for name in fields_of(type(obj)).static:
            v = getattr(obj, name, None)
            if not isinstance(v, _IMMUTABLE) and not callable(v):
                out.setdefault(id(v), _join(path, name))
    return out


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


#: the containers a state value may be built of (exact types: a subclass is refused)
_CONTAINERS = (list, tuple, dict, deque, set, frozenset)


def _map_container(v: Any, convert: Any, memo: dict[int, Any]) -> Any:
    """A copy of the container ``v`` (one of :data:`_CONTAINERS`) with ``convert`` applied to
    its items (and a dict's keys), for both the export and the import. A list or dict enters
    ``memo`` before its items do, so that a reference back to it resolves to the copy."""
    kind = type(v)
    if kind is list:
        out: Any = []
        memo[id(v)] = out
        out.extend(convert(x) for x in v)
    elif kind is dict:
        out = {}
        memo[id(v)] = out
        for k, x in v.items():
            out[convert(k)] = convert(x)
    elif kind is deque:
        out = deque((convert(x) for x in v), maxlen=v.maxlen)
    else:  # tuple, set, frozenset
        out = kind(convert(x) for x in v)
    return out


# ---------------------------------------------------------------------- export


class _Exporter:
    def __init__(self, statics: dict[int, str]) -> None:
        self.statics = statics
        self.memo: dict[int, Any] = {}
        self._keep: list[Any] = []  # keeps temporaries alive so that their ids stay unique

    def __call__(self, v: Any, where: str) -> Any:
        if isinstance(v, _IMMUTABLE):
            return v
        i = id(v)
        if i in self.memo:
            return self.memo[i]
        if i in self.statics:
            out: Any = StaticRef(self.statics[i])
        elif isinstance(v, np.ndarray):
            out = self._array(v, where)
        elif isinstance(v, np.random.Generator):
            bg = v.bit_generator
            out = RngState(type(bg).__name__, copy.deepcopy(bg.state))
        elif type(v) in _CONTAINERS:
            out = _map_container(v, lambda x: self(x, where), self.memo)
        else:
            raise TypeError(
                f"snapshot: {where} holds a {type(v).__module__}.{type(v).__qualname__}; a state"
                " field holds numpy arrays and generators, numbers, strings and lists, tuples,"
                " dicts, deques and sets of them (declare a subsystem in part_fields, a"
                " build-time object in static_fields)"
            )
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
    def __init__(self, sim: Any) -> None:
        self.sim = sim
        self.memo: dict[int, Any] = {}

    def __call__(self, v: Any, where: str) -> Any:
        if isinstance(v, _IMMUTABLE):
            return v
        i = id(v)
        if i in self.memo:
            return self.memo[i]
        if isinstance(v, StaticRef):
            out: Any = _resolve(self.sim, v.path)
            if out is None:
                raise ValueError(f"snapshot: this simulator has no static object at '{v.path}'")
        elif isinstance(v, np.ndarray):
            out = (
                copy.deepcopy(v) if v.dtype.hasobject else v.copy(order="K")
            )  # never alias the snapshot
        elif isinstance(v, ArrayView):
            base = self(v.base, where)
            out = np.ndarray(v.shape, v.dtype, buffer=base, offset=v.offset, strides=v.strides)
        elif isinstance(v, RngState):
            out = np.random.Generator(bit_generator(v.bit_generator)())
            out.bit_generator.state = copy.deepcopy(v.state)
        elif type(v) in _CONTAINERS:
            out = _map_container(v, lambda x: self(x, where), self.memo)
        else:
            raise ValueError(
                f"snapshot: {where} holds a {type(v).__module__}.{type(v).__qualname__}, which"
                " a snapshot value cannot be"
            )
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
    """A snapshot of the state that ``sim`` and its subsystems declare (see the module
    docstring)."""
    found = parts(sim)
    export = _Exporter(_statics(found))
    objects: dict[str, dict[str, Any]] = {}
    for path, obj in found:
        cls = type(obj)
        state = {
            name: export(getattr(obj, name), _join(path, name)) for name in fields_of(cls).state
        }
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
            f"{k} ({snapshot_schema.shown(theirs.get(k, '<unset>'))} in the snapshot,"
            f" {snapshot_schema.shown(mine.get(k, '<unset>'))} here)"
            for k in diff[:5]
        )
        more = f" and {len(diff) - 5} more" if len(diff) > 5 else ""
        what = (
            f"differing fields {shown}{more}"
            if diff
            else "its config fingerprint differs while no field does (an edited snapshot?)"
        )
        raise ValueError(
            f"snapshot of config '{snap.get('config_name')}' does not fit this simulator's config"
            f" '{sim.cfg.name}': {what}"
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
    targets = dict(parts(sim))
    missing = sorted(set(targets) - set(objects), key=str)
    foreign = sorted(set(objects) - set(targets), key=str)
    if missing or foreign:
        raise ValueError(
            "snapshot: "
            + "; ".join(
                [f"it lacks the subsystem(s) {missing}"] * bool(missing)
                + [f"it holds subsystem(s) {foreign} that this simulator does not have"]
                * bool(foreign)
            )
        )
    for path, obj in targets.items():
        rec = objects[path]
        if (
            not isinstance(rec, dict)
            or not isinstance(rec.get("state"), dict)
            or "class" not in rec
        ):
            raise ValueError(f"snapshot: object '{path}' must be a dict with 'class' and 'state'")
        cls_name = f"{type(obj).__module__}.{type(obj).__qualname__}"
        if rec["class"] != cls_name:
            raise ValueError(
                f"snapshot: '{path}' is a {cls_name} here, a {rec['class']!r} in the snapshot"
            )
        _check_names(obj, path, rec["state"])
    load = _Importer(sim)
    states = {
        path: {name: load(v, _join(path, name)) for name, v in objects[path]["state"].items()}
        for path in targets
    }
    snapshot_schema.validate(sim, targets, states)  # nothing is written before this passes
    for path, state in states.items():
        obj = targets[path]
        for name, v in state.items():
            setattr(obj, name, v)
        for name in fields_of(type(obj)).cache:
            getattr(obj, name).clear()


def _check_names(obj: Any, path: str, state: dict[str, Any]) -> None:
    """The snapshot holds exactly the state fields that ``obj``'s class declares."""
    want = set(fields_of(type(obj)).state)
    missing, foreign = sorted(want - set(state)), sorted(set(state) - want, key=str)
    where = f"'{path}'" if path else "the simulator"
    if missing:
        raise ValueError(
            f"snapshot: {where} lacks attribute(s) {missing} (a truncated or edited snapshot?)"
        )
    if foreign:  # e.g. a name that would shadow a method, or an attribute of another version
        raise ValueError(
            f"snapshot: {where} holds attribute(s) {foreign} that this version does not have"
        )
