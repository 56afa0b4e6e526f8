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

**Kinds and files.** Each kind of snapshot (the simulator's, the parallel env's, the
single-agent view's: :data:`KINDS`) carries its ``format``; one loaded into the wrong kind is
named, with the call that loads it, and unknown keys are refused. :func:`write_file` saves a
snapshot as a pickle with a checksum, atomically; :func:`read_file` reads it back (or a plain
pickle of one) with one line for a missing, damaged or foreign file or another version.

**Trust.** A *pickled* snapshot runs code while it unpickles, before any of these checks, as
``pickle`` itself warns: load pickles only from a source you trust.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import os
import pickle
import secrets
import weakref
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel

from carshare_env.config import ENGINE_SECTIONS, dotted_items, results_dump
from carshare_env.core import snapshot_schema
from carshare_env.core.network import RoadNetwork
from carshare_env.core.snapshot_schema import Simulator

FORMAT = "carshare_env.simulator_snapshot"
ENV_FORMAT = "carshare_env.env_snapshot"  # CarShareParallelEnv.state_dict()
SINGLE_FORMAT = "carshare_env.single_agent_snapshot"  # CarShareSingleAgentEnv.state_dict()
#: the snapshot format version, written into every snapshot (the simulator's, the env's, the
#: single-agent view's) and required on load: a change to what a snapshot holds bumps it, so
#: a file saved by another version is refused with one clear line instead of restoring wrong
VERSION = 4


@dataclass(frozen=True)
class Kind:
    """A kind of snapshot: what it is called (in full, and in its version message), and the
    calls that take and load it."""

    name: str
    short: str
    taken_by: str
    loaded_by: str


#: every kind of snapshot, by the ``format`` entry it carries
KINDS = {
    FORMAT: Kind(
        "simulator",
        "simulator",
        "Simulator.state_dict(), or env.sim.state_dict()",
        "Simulator.load_state_dict(), or env.sim.load_state_dict()",
    ),
    ENV_FORMAT: Kind(
        "parallel env",
        "env",
        "CarShareParallelEnv.state_dict()",
        "CarShareParallelEnv.load_state_dict()",
    ),
    SINGLE_FORMAT: Kind(
        "single-agent view",
        "single-agent",
        "CarShareSingleAgentEnv.state_dict()",
        "CarShareSingleAgentEnv.load_state_dict()",
    ),
}


def described(x: Any) -> str:
    """What ``x`` is, for a message about something that should be a snapshot."""
    if isinstance(x, dict):
        return f"a dict with format {snapshot_schema.shown(x.get('format'))}"
    return f"a {type(x).__module__}.{type(x).__qualname__}".replace("a builtins.", "a ")


def check_kind(want: str, state: Any) -> None:
    """``ValueError`` unless ``state`` is a snapshot of the kind whose format is ``want``: a
    snapshot of another kind is named, with the call that loads it."""
    if isinstance(state, dict) and state.get("format") == want:
        return
    kind = KINDS[want]
    fmt = state.get("format") if isinstance(state, dict) else None
    other = KINDS.get(fmt) if isinstance(fmt, str) else None
    if other is not None:
        raise ValueError(
            f"this is a {other.name} snapshot ({other.taken_by}); load it with {other.loaded_by}"
        )
    raise ValueError(
        f"not a carshare-env snapshot (got {described(state)}); make one with {kind.taken_by}"
    )


def check_keys(kind: str, state: dict, keys: tuple[str, ...]) -> None:
    """``ValueError`` naming the keys a ``kind`` snapshot (whose keys are ``format``,
    ``version`` and ``keys``) lacks or has unknown."""
    missing = [k for k in keys if k not in state]
    if missing:
        raise ValueError(
            f"{kind} snapshot is missing key(s) {missing} (a truncated or edited snapshot?)"
        )
    extra = sorted(set(map(str, state)) - {"format", "version", *keys})
    if extra:
        raise ValueError(
            f"{kind} snapshot has unknown key(s) {extra} (an edited snapshot?); its keys are"
            f" format, version, {', '.join(keys)}"
        )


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
# the top-level keys of a simulator snapshot (after its format and version)
REQUIRED_KEYS = (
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
            out = _generator(v.bit_generator, v.state, where)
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


@dataclass(frozen=True)
class _Identity:
    """What a simulator's snapshots must carry: its config and network fingerprints, its
    config's dump (engine aside) and its engine sections' fields (dotted)."""

    cfg: Any
    net: Any
    config_fingerprint: str
    network_fingerprint: str
    results: dict[str, Any]
    engine: dict[str, Any]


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


def _fingerprints_of(sim: Simulator) -> _Identity:
    got = _fingerprints.get(sim)
    if got is None or got.cfg is not sim.cfg or got.net is not sim.net:
        dump = sim.cfg.model_dump(mode="json")
        got = _Identity(
            sim.cfg,
            sim.net,
            config_fingerprint(sim.cfg),
            network_fingerprint(sim.net),
            results_dump(sim.cfg),
            dotted_items({n: dump[n] for n in ENGINE_SECTIONS if n in dump}),
        )
        _fingerprints[sim] = got
    return got


def _identity(sim: Simulator) -> dict[str, Any]:
    got = _fingerprints_of(sim)
    return {
        "config_fingerprint": got.config_fingerprint,
        "network_fingerprint": got.network_fingerprint,
    }


# ---------------------------------------------------------------------- API


def rng_state(gen: np.random.Generator) -> dict[str, Any]:
    """A ``Generator``'s state as plain data (its bit generator's name and state)."""
    return {
        "bit_generator": type(gen.bit_generator).__name__,
        "state": copy.deepcopy(gen.bit_generator.state),
    }


def rng_from_state(state: dict[str, Any], where: str = "a generator") -> np.random.Generator:
    """A new ``Generator`` in the state :func:`rng_state` recorded (``where``: whose, for
    messages)."""
    if not isinstance(state, dict) or set(state) != {"bit_generator", "state"}:
        raise ValueError(
            (
                f"snapshot: {where}'s state must be a dict with the keys 'bit_generator' and"
                f" 'state', got {state!r}"
            )[:200]
        )
    return _generator(state["bit_generator"], state["state"], where)


def _key_paths(d: dict, prefix: str = "") -> set[str]:
    """The keys of a nested dict, as dotted paths (a generator state's layout)."""
    out: set[str] = set()
    for k, v in d.items():
        key = f"{prefix}{k}"
        out.add(key)
        if isinstance(v, dict):
            out |= _key_paths(v, f"{key}.")
    return out


_STATE_KEYS: dict[str, set[str]] = {}  # each bit generator's state layout, by name


def _generator(name: Any, state: Any, where: str) -> np.random.Generator:
    """A new ``Generator`` of numpy's bit generator ``name`` in ``state``: a state with the
    keys of that bit generator's own, none unknown (numpy would ignore those) or missing."""
    gen = np.random.Generator(bit_generator(name)())
    want = _STATE_KEYS.get(name)
    if want is None:
        want = _STATE_KEYS[name] = _key_paths(gen.bit_generator.state)
    got = _key_paths(state) if isinstance(state, dict) else set()
    if got != want:
        extra, missing = sorted(got - want), sorted(want - got)
        raise ValueError(
            f"snapshot: {where} holds a malformed {name} state ("
            + "; ".join(
                [f"unknown key(s) {extra}"] * bool(extra) + [f"no key(s) {missing}"] * bool(missing)
            )
            + ")"
        )
    try:
        gen.bit_generator.state = copy.deepcopy(state)
    except (TypeError, ValueError, KeyError, OverflowError) as exc:
        raise ValueError(f"snapshot: {where} holds a malformed {name} state ({exc})") from None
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
    check_kind(FORMAT, snap)
    check_version("simulator", snap.get("version"))
    check_keys("simulator", snap, REQUIRED_KEYS)
    if not isinstance(snap["objects"], dict) or "" not in snap["objects"]:
        raise ValueError("snapshot: 'objects' must be a dict holding the simulator ('')")
    ident = _identity(sim)
    if snap["config_fingerprint"] != ident["config_fingerprint"]:
        what = _config_diff(sim, snap)
        raise ValueError(
            f"snapshot of config '{snap.get('config_name')}' does not fit this simulator's config"
            f" '{sim.cfg.name}': "
            + (
                f"differing fields {what}"
                if what
                else "its config fingerprint differs while no field does (an edited snapshot?)"
            )
        )
    what = _config_diff(sim, snap)
    if what:  # the fingerprint fits, the config beside it does not
        raise ValueError(
            f"snapshot of config '{snap.get('config_name')}': its config does not match its config"
            f" fingerprint (an edited snapshot?): differing fields {what}"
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


def _config_diff(sim: Simulator, snap: dict[str, Any]) -> str:
    """The fields in which the config a snapshot carries differs from ``sim``'s, shown for a
    message ("" if none). The engine's sections may hold other values (a snapshot moves
    between engines), but not other fields."""
    mine, theirs = _fingerprints_of(sim), snap.get("config")
    if not isinstance(theirs, dict):
        return f"config ({described(theirs)} in the snapshot)"
    ours = {k: v for k, v in theirs.items() if k not in ENGINE_SECTIONS}
    engine = dotted_items({n: theirs[n] for n in ENGINE_SECTIONS if n in theirs})
    if ours == mine.results and engine.keys() == mine.engine.keys():
        return ""
    a, b = dotted_items(ours), dotted_items(mine.results)
    diff = sorted(k for k in a.keys() | b.keys() if a.get(k, "<unset>") != b.get(k, "<unset>"))
    diff += sorted(engine.keys() ^ mine.engine.keys())
    a.update(engine)
    b.update(mine.engine)
    shown = ", ".join(
        f"{k} ({snapshot_schema.shown(a.get(k, '<unset>'))} in the snapshot,"
        f" {snapshot_schema.shown(b.get(k, '<unset>'))} here)"
        for k in diff[:5]
    )
    return shown + (f" and {len(diff) - 5} more" if len(diff) > 5 else "")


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
        extra = sorted(set(map(str, rec)) - {"class", "state"})
        if extra:
            raise ValueError(
                f"snapshot: object '{path}' has unknown key(s) {extra} (its keys are 'class' and"
                " 'state')"
            )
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


# ---------------------------------------------------------------------- files


class SnapshotError(ValueError):
    """A snapshot file cannot be written or read as one; the message says why, in one line."""


#: what :func:`write_file` appends to the pickle: this, the pickle's SHA-256 in hex and a
#: newline. ``pickle.load`` ignores bytes past the pickle, so the file stays a plain pickle of
#: the snapshot dict; :func:`read_file` checks the digest before it unpickles anything
CHECKSUM = b"\n#carshare-env snapshot sha256:"
_TRAILER = len(CHECKSUM) + 64 + 1


def write_file(state: Any, path: str | os.PathLike) -> Path:
    """Write the snapshot dict ``state`` (of any kind, see :data:`KINDS`) to ``path`` as a
    pickle with a checksum, atomically: into a temporary file beside it, then renamed over
    it, so the file is either the old one or the whole new one. Returns the path."""
    path = Path(path)
    fmt = state.get("format") if isinstance(state, dict) else None
    if not isinstance(fmt, str) or fmt not in KINDS:
        raise SnapshotError(
            f"cannot save {described(state)} as a snapshot: save an env, a Simulator or what"
            " their state_dict() returns"
        )
    if not path.parent.is_dir():
        raise SnapshotError(f"cannot write snapshot file '{path}': no folder '{path.parent}'")
    if path.is_dir():
        raise SnapshotError(f"cannot write snapshot file '{path}': it is a folder")
    data = pickle.dumps(state, protocol=pickle.DEFAULT_PROTOCOL)
    data += CHECKSUM + hashlib.sha256(data).hexdigest().encode() + b"\n"
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise SnapshotError(f"cannot write snapshot file '{path}': {exc.strerror or exc}") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def read_file(path: str | os.PathLike) -> dict[str, Any]:
    """The snapshot dict in the file at ``path`` (written by :func:`write_file`, or a plain
    ``pickle.dump`` of a ``state_dict()``). :class:`SnapshotError`, in one line, for a file
    that is missing, damaged or truncated, not a snapshot, or of another format version.

    Unpickling runs code that the file names: read only files you trust (your own)."""
    path = Path(path)
    if not path.exists():
        raise SnapshotError(f"snapshot file '{path}' does not exist")
    if path.is_dir():
        raise SnapshotError(f"snapshot file '{path}' is a folder, not a file")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SnapshotError(f"cannot read snapshot file '{path}': {exc.strerror or exc}") from None
    if not data:
        raise SnapshotError(f"snapshot file '{path}' is empty")
    if not data.startswith(b"\x80"):  # every pickle of protocol 2 or later starts so
        raise SnapshotError(f"snapshot file '{path}' is not a carshare-env snapshot (not a pickle)")
    tail = data[-_TRAILER:]
    if len(data) > _TRAILER and tail.startswith(CHECKSUM):
        data = data[:-_TRAILER]
        if hashlib.sha256(data).hexdigest().encode() != tail[len(CHECKSUM) : -1]:
            raise SnapshotError(
                f"snapshot file '{path}' is damaged: its contents do not match the checksum it"
                " was saved with"
            )
    try:
        state = pickle.loads(data)
    except Exception as exc:  # whatever a damaged pickle raises
        text = f"{type(exc).__name__}: {exc}".splitlines()[0][:120]
        raise SnapshotError(
            f"snapshot file '{path}' does not unpickle ({text}): it is truncated or damaged,"
            " or not a snapshot"
        ) from None
    fmt = state.get("format") if isinstance(state, dict) else None
    if not isinstance(fmt, str) or fmt not in KINDS:
        raise SnapshotError(
            f"snapshot file '{path}' is not a carshare-env snapshot (it holds {described(state)})"
        )
    try:
        check_version(KINDS[fmt].short, state.get("version"))
    except ValueError as exc:
        raise SnapshotError(f"snapshot file '{path}': {exc}") from None
    return state
