"""Where tasks come from: the paper's repeated tasks, or a scripted trip list.

A task source answers one question, for a CAV that is free at node ``node`` at time ``t``:
which (pickup, drop-off) comes next, if any.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from carshare_env.config import ConfigError, DemandConfig
from carshare_env.core.network import RoadNetwork


@dataclass(frozen=True)
class Trip:
    pickup: int  # node index
    dropoff: int  # node index
    start_s: float = 0.0
    start_loaded: bool = False


def node_set(net: RoadNetwork, labels, weights, field: str) -> tuple[np.ndarray, np.ndarray]:
    """Node indices of ``labels`` (None: every node) and their normalised weights; a config
    error names ``demand.<field>``."""
    if labels is None:
        nodes = np.arange(net.num_nodes)
    else:
        try:
            nodes = np.array([net.node_index(x) for x in labels], dtype=np.int64)
        except ConfigError as exc:
            raise ConfigError(f"demand.{field}: {exc}") from None
    w = np.ones(len(nodes)) if weights is None else np.asarray(weights, dtype=np.float64)
    return nodes, w / w.sum()


class RepeatedTasks:
    """The paper's simulation: a CAV gets its next task as soon as it finishes one.

    Pickup and drop-off are drawn with weights from their node sets; the pickup differs from
    the CAV's node when possible and the drop-off always differs from the pickup.
    """

    #: the state a snapshot copies (:mod:`~carshare_env.core.snapshot`)
    state_fields = ("rng",)
    static_fields = ("pickups", "p_w", "dropoffs", "d_w")

    def __init__(self, cfg: DemandConfig, net: RoadNetwork) -> None:
        self.pickups, self.p_w = node_set(net, cfg.pickup_nodes, cfg.pickup_weights, "pickup_nodes")
        self.dropoffs, self.d_w = node_set(
            net, cfg.dropoff_nodes, cfg.dropoff_weights, "dropoff_nodes"
        )
        if len(np.union1d(self.pickups, self.dropoffs)) < 2:
            raise ConfigError(
                "demand: pickup_nodes and dropoff_nodes must allow two distinct nodes"
            )
        self.rng = np.random.default_rng(0)

    def reset(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def _draw(self, nodes: np.ndarray, w: np.ndarray, avoid: int) -> int:
        keep = nodes != avoid
        if not keep.any():
            return int(nodes[0])
        p = w * keep
        if p.sum() <= 0:
            p = keep.astype(np.float64)
        return int(self.rng.choice(nodes, p=p / p.sum()))

    def next_task(self, cav: int, node: int, t: float) -> Trip | None:
        pickup = self._draw(self.pickups, self.p_w, node)
        dropoff = self._draw(self.dropoffs, self.d_w, pickup)
        if dropoff == pickup:  # only possible when the drop-off set is that single node
            dropoff = self._draw(self.pickups, self.p_w, pickup)
        return Trip(pickup, dropoff, t)


class ScriptedTrips:
    """A fixed list of trips per CAV, each starting no earlier than its ``start_s``."""

    #: the state a snapshot copies (:mod:`~carshare_env.core.snapshot`): each CAV's next trip
    state_fields = ("_next",)
    static_fields = ("trips",)

    def __init__(self, cfg: DemandConfig, net: RoadNetwork) -> None:
        self.trips: dict[int, list[Trip]] = {}
        for i, tc in enumerate(cfg.trips):
            try:
                trip = Trip(
                    net.node_index(tc.pickup),
                    net.node_index(tc.dropoff),
                    tc.start_s,
                    tc.start_loaded,
                )
            except ConfigError as exc:
                raise ConfigError(f"demand.trips[{i}]: {exc}") from None
            if trip.pickup == trip.dropoff:
                raise ConfigError(
                    f"demand.trips[{i}]: pickup and dropoff are the same node '{tc.pickup}'"
                )
            self.trips.setdefault(tc.cav, []).append(trip)
        for lst in self.trips.values():
            lst.sort(key=lambda tr: tr.start_s)
        self._next: dict[int, int] = {}

    def reset(self, rng: np.random.Generator) -> None:
        self._next = {c: 0 for c in self.trips}

    def first_trip(self, cav: int) -> Trip | None:
        lst = self.trips.get(cav, [])
        return lst[0] if lst else None

    def next_task(self, cav: int, node: int, t: float) -> Trip | None:
        lst, k = self.trips.get(cav, []), self._next.get(cav, 0)
        if k < len(lst) and lst[k].start_s <= t + 1e-9:
            self._next[cav] = k + 1
            return lst[k]
        return None


class DispatchedTasks:
    """On demand: tasks come from the dispatcher (``core/service.py``), never from here."""

    #: no state of its own (:mod:`~carshare_env.core.snapshot`): the service dispatches
    state_fields = ()
    static_fields = ("pickups",)

    def __init__(self, cfg: DemandConfig, net: RoadNetwork) -> None:
        self.pickups, _ = node_set(net, cfg.pickup_nodes, cfg.pickup_weights, "pickup_nodes")

    def reset(self, rng: np.random.Generator) -> None:
        pass

    def next_task(self, cav: int, node: int, t: float) -> Trip | None:
        return None


def make_task_source(cfg: DemandConfig, net: RoadNetwork):
    if cfg.mode == "repeated":
        return RepeatedTasks(cfg, net)
    if cfg.mode == "scripted":
        return ScriptedTrips(cfg, net)
    if cfg.mode == "on_demand":
        return DispatchedTasks(cfg, net)
    raise ConfigError(f"demand.mode '{cfg.mode}' is not supported")  # pragma: no cover
