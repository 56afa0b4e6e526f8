"""On-demand car-sharing: ride requests, their book, Poisson arrivals and dispatchers.

A request has a pickup node, a drop-off node, a request time, an earliest pickup time and a
maximum wait. Its status moves ``waiting → assigned → picked_up → delivered``, or ends as
``dropped`` when nobody picks it up within ``max_wait_s`` of its earliest time.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from carshare_env.config import ConfigError, DemandConfig
from carshare_env.core.demand import node_set
from carshare_env.core.network import RoadNetwork

WAITING, ASSIGNED, PICKED_UP, DELIVERED, DROPPED = 0, 1, 2, 3, 4
STATUS_NAMES = ("waiting", "assigned", "picked_up", "delivered", "dropped")


class BookingError(ValueError):
    """A booking is malformed (unknown node, pickup equals drop-off, a time in the past)."""


class RequestBook:
    """Every request of the episode, as growable numpy columns."""

    #: the state a snapshot copies (:mod:`~carshare_env.core.snapshot`)
    state_fields = ("n", "_cols")
    static_fields = ()

    COLUMNS = (
        "request_id",
        "pickup_node",
        "dropoff_node",
        "request_s",
        "earliest_s",
        "max_wait_s",
        "status",
        "cav",
        "assign_s",
        "pickup_s",
        "dropoff_s",
        "dropped_s",
    )
    _INT = ("request_id", "pickup_node", "dropoff_node", "status", "cav")

    def __init__(self, capacity: int = 64) -> None:
        self.n = 0
        self._cols = {
            c: np.zeros(capacity, np.int64 if c in self._INT else np.float64) for c in self.COLUMNS
        }

    def __len__(self) -> int:
        return self.n

    def __getattr__(self, name: str) -> np.ndarray:
        cols = self.__dict__.get("_cols")
        if cols is not None and name in cols:
            return cols[name][: self.__dict__["n"]]
        raise AttributeError(name)

    def add(
        self,
        pickup: np.ndarray,
        dropoff: np.ndarray,
        request_s: float,
        earliest_s: np.ndarray,
        max_wait_s: float,
    ) -> np.ndarray:
        k = len(pickup)
        if self.n + k > len(self._cols["status"]):
            grow = max(2 * len(self._cols["status"]), self.n + k)
            for c, arr in self._cols.items():
                new = np.zeros(grow, arr.dtype)
                new[: self.n] = arr[: self.n]
                self._cols[c] = new
        ids = np.arange(self.n, self.n + k)
        cols = self._cols
        cols["request_id"][ids] = ids
        cols["pickup_node"][ids], cols["dropoff_node"][ids] = pickup, dropoff
        cols["request_s"][ids], cols["earliest_s"][ids], cols["max_wait_s"][ids] = (
            request_s,
            earliest_s,
            max_wait_s,
        )
        cols["status"][ids], cols["cav"][ids] = WAITING, -1
        for c in ("assign_s", "pickup_s", "dropoff_s", "dropped_s"):
            cols[c][ids] = np.nan
        self.n += k
        return ids

    def set(self, name: str, ids, value) -> None:
        self._cols[name][ids] = value

    def table(self, node_ids: Sequence | None = None) -> dict[str, np.ndarray]:
        """Every request, one row each (status as names in ``status_name``). Given the
        network's ``node_ids``, ``pickup_node`` / ``dropoff_node`` hold the node labels a
        booking uses, and ``pickup_index`` / ``dropoff_index`` the node indices."""
        out = {c: self._cols[c][: self.n].copy() for c in self.COLUMNS}
        out["status_name"] = np.array([STATUS_NAMES[s] for s in out["status"]], dtype=object)
        if node_ids is not None:
            for end in ("pickup", "dropoff"):
                idx = out[f"{end}_node"]
                out[f"{end}_node"] = np.array([node_ids[i] for i in idx], dtype=object)
                out[f"{end}_index"] = idx
        return out

    def counts(self) -> dict[str, int]:
        st = self.status
        return {name: int((st == i).sum()) for i, name in enumerate(STATUS_NAMES)}


class PoissonRequests:
    """Poisson arrivals per origin node, with a per-phase rate multiplier."""

    #: the state a snapshot copies (:mod:`~carshare_env.core.snapshot`)
    state_fields = ("rng",)
    static_fields = ("origins", "rate_per_s", "dests", "d_w", "multiplier")

    def __init__(self, cfg: DemandConfig, net: RoadNetwork, phase_names: list[str]) -> None:
        if cfg.zones:
            origins, rates = [], []
            for i, zone in enumerate(cfg.zones):
                try:
                    nodes = [net.node_index(x) for x in zone.nodes]
                except ConfigError as exc:
                    raise ConfigError(f"demand.zones[{i}] ('{zone.name}'): {exc}") from None
                origins += nodes
                rates += [zone.rate_per_min / len(nodes)] * len(nodes)
            self.origins = np.array(origins, np.int64)
            self.rate_per_s = np.array(rates) / 60.0
        else:
            self.origins, w = node_set(net, cfg.pickup_nodes, cfg.pickup_weights, "pickup_nodes")
            self.rate_per_s = cfg.rate_per_min / 60.0 * w
        self.dests, self.d_w = node_set(
            net, cfg.dropoff_nodes, cfg.dropoff_weights, "dropoff_nodes"
        )
        if len(np.union1d(self.origins, self.dests)) < 2:
            raise ConfigError(
                "demand: on_demand needs at least two distinct nodes among origins and drop-offs"
            )
        self.multiplier = np.array([cfg.rate_profile.get(name, 1.0) for name in phase_names])
        self.rng = np.random.default_rng(0)

    def reset(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def arrivals(self, phase: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Pickup and drop-off nodes of the requests arriving in one tick."""
        n = self.rng.poisson(self.rate_per_s * self.multiplier[phase] * dt)
        pickups = np.repeat(self.origins, n)
        if not len(pickups):
            return pickups, pickups
        drops = self.rng.choice(self.dests, size=len(pickups), p=self.d_w)
        same = drops == pickups
        while same.any():  # redraw drop-offs equal to their pickup (rare; sets differ)
            alt = self.dests[self.dests != pickups[same][0]]
            if not len(alt):
                break
            drops[np.flatnonzero(same)[0]] = self.rng.choice(alt)
            same = drops == pickups
        return pickups, drops


# ---------------------------------------------------------------------- dispatchers


def greedy_nearest(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Requests in row order (oldest first) each take the nearest free CAV (column)."""
    rows, cols = [], []
    taken = np.zeros(cost.shape[1], bool)
    for r in range(cost.shape[0]):
        c = np.where(taken, np.inf, cost[r])
        j = int(np.argmin(c)) if len(c) else -1
        if j < 0 or not np.isfinite(c[j]):
            continue
        rows.append(r)
        cols.append(j)
        taken[j] = True
        if taken.all():
            break
    return np.array(rows, np.int64), np.array(cols, np.int64)


def optimal(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The assignment with minimal total pickup time (``linear_sum_assignment``)."""
    if cost.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    big = np.where(np.isfinite(cost), cost, 1e12)
    rows, cols = linear_sum_assignment(big)
    ok = np.isfinite(cost[rows, cols])
    return rows[ok].astype(np.int64), cols[ok].astype(np.int64)


DISPATCHERS = {"greedy_nearest": greedy_nearest, "optimal": optimal}
