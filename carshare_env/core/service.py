"""The on-demand service: requests arrive (Poisson, or booked), expire, and are dispatched.

Each tick, in this order: new Poisson requests join the book; requests waiting longer than
their ``max_wait_s`` past their earliest time are dropped (an assigned CAV is released);
every ``dispatch_interval_s`` the dispatcher matches waiting requests to available CAVs on
the twin's travel times (β = 0). Available are idle CAVs, and with ``allow_reassign`` also
CAVs on their way to a pickup (whose requests then join the batch).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from carshare_env.config import ConfigError
from carshare_env.core.fleet import IDLE, TO_PICKUP
from carshare_env.core.requests import (
    ASSIGNED,
    DELIVERED,
    DISPATCHERS,
    DROPPED,
    PICKED_UP,
    WAITING,
    BookingError,
    PoissonRequests,
    RequestBook,
)

#: the :class:`~carshare_env.core.simulator.Simulator` that owns the service and calls it each
#: tick (not imported: the simulator imports this module, and arrows point one way)
Simulator = Any


class Service:
    #: the state a snapshot copies (:mod:`~carshare_env.core.snapshot`)
    state_fields = ("cav_request", "next_dispatch_s")
    part_fields = ("poisson", "book")
    #: ``sim``: the simulator that owns this service
    static_fields = ("sim", "cfg", "dispatch")

    def __init__(self, sim: Simulator) -> None:
        cfg = sim.cfg.demand
        self.sim, self.cfg = sim, cfg
        self.poisson = PoissonRequests(cfg, sim.net, sim.phase_names)
        self.dispatch = DISPATCHERS[cfg.dispatcher]
        self.reset(np.random.default_rng(0))

    def reset(self, rng: np.random.Generator) -> None:
        c = self.sim.n_cavs
        self.poisson.reset(rng)
        self.book = RequestBook()
        self.cav_request = np.full(c, -1, np.int64)  # request each CAV serves, -1 none
        self.next_dispatch_s = 0.0

    # ------------------------------------------------------------------ booking
    def book_ride(
        self,
        pickup: Any,
        dropoff: Any,
        earliest_s: float | None = None,
        max_wait_s: float | None = None,
    ) -> int:
        """Book a ride (node labels); returns the request id. Raises :class:`BookingError`:
        an unknown node, pickup equal to drop-off, a time that is not a number, in the past or
        at or after the episode's end, or a booking into an episode that has ended."""
        sim = self.sim
        if sim.done:
            raise BookingError(
                f"booking: the episode has ended (t = {sim.t:g} s = horizon_s); call reset() first"
            )
        try:
            p, d = sim.net.node_index(pickup), sim.net.node_index(dropoff)
        except ConfigError as exc:
            raise BookingError(f"booking: {exc}") from None
        if p == d:
            raise BookingError(f"booking: pickup and drop-off are the same node '{pickup}'")
        earliest = sim.t if earliest_s is None else _seconds("earliest_s", earliest_s)
        if earliest < sim.t - 1e-9:
            raise BookingError(
                f"booking: earliest_s = {earliest_s!r} is in the past (now t = {sim.t:g} s)"
            )
        if earliest >= sim.horizon_s - 1e-9:
            raise BookingError(
                f"booking: earliest_s = {earliest_s!r} is at or after the episode's end"
                f" (horizon_s = {sim.horizon_s:g} s); nobody could pick it up"
            )
        wait = self.cfg.max_wait_s if max_wait_s is None else _seconds("max_wait_s", max_wait_s)
        if wait <= 0:
            raise BookingError(f"booking: max_wait_s must be > 0, got {max_wait_s!r}")
        return int(
            self.book.add(np.array([p]), np.array([d]), sim.t, np.array([earliest]), wait)[0]
        )

    def table(self) -> dict[str, np.ndarray]:
        """Every request of the episode, one row each, with node labels
        (see :meth:`RequestBook.table`)."""
        return self.book.table(self.sim.net.node_ids)

    # ------------------------------------------------------------------ per tick
    def tick(self) -> None:
        sim, book = self.sim, self.book
        t = sim.t
        pickups, drops = self.poisson.arrivals(sim.traffic.schedule.phase_index(t - sim.dt), sim.dt)
        if len(pickups):
            book.add(pickups, drops, t, np.full(len(pickups), t), self.cfg.max_wait_s)
        if len(book):
            st = book.status
            late = np.flatnonzero(
                ((st == WAITING) | (st == ASSIGNED)) & (t > book.earliest_s + book.max_wait_s)
            )
            if len(late):
                for cav in book.cav[late][book.status[late] == ASSIGNED]:
                    self._release(int(cav))
                book.set("status", late, DROPPED)
                book.set("dropped_s", late, t)
        if t >= self.next_dispatch_s - 1e-9:
            self.next_dispatch_s = t + self.cfg.dispatch_interval_s
            self._dispatch()

    def _release(self, cav: int) -> None:
        """The CAV's request was dropped: it becomes idle and decides afresh."""
        sim = self.sim
        f = sim.fleet
        self.cav_request[cav] = -1
        f.pickup[cav] = f.dropoff[cav] = -1
        f.set_phase(cav, IDLE, sim.t)
        f.pending[cav] = False
        sim.idle_next_decision_s[cav] = sim.t

    def _dispatch(self) -> None:
        sim, book = self.sim, self.book
        if not len(book):
            return
        f, t = sim.fleet, sim.t
        st = book.status
        req_mask = (st == WAITING) & (book.earliest_s <= t + 1e-9)
        cav_mask = f.phase == IDLE
        if self.cfg.allow_reassign:
            req_mask |= st == ASSIGNED
            cav_mask |= f.phase == TO_PICKUP
        reqs = np.flatnonzero(req_mask)
        cavs = np.flatnonzero(cav_mask)
        if not len(reqs) or not len(cavs):
            return
        reqs = reqs[np.argsort(book.earliest_s[reqs], kind="stable")]  # oldest first
        cost = self.pickup_times(cavs, book.pickup_node[reqs])
        rows, cols = self.dispatch(cost)
        new_of_cav = dict(zip(cavs[cols].tolist(), reqs[rows].tolist()))
        # requests losing their CAV (re-assignment) go back to waiting
        for cav in cavs:
            old = int(self.cav_request[cav])
            if old >= 0 and new_of_cav.get(int(cav)) != old:
                book.set("status", old, WAITING)
                book.set("cav", old, -1)
                self.cav_request[cav] = -1
                if int(cav) not in new_of_cav:
                    self._release(int(cav))
        for cav, r in new_of_cav.items():
            if self.cav_request[cav] == r:
                continue
            self.cav_request[cav] = r
            book.set("status", r, ASSIGNED)
            book.set("cav", r, cav)
            book.set("assign_s", r, t)
            sim.start_task(cav, int(book.pickup_node[r]), int(book.dropoff_node[r]))

    def pickup_times(self, cavs: np.ndarray, pickups: np.ndarray) -> np.ndarray:
        """(R, C) twin travel time [s] (β = 0) from each CAV's position to each pickup."""
        sim = self.sim
        net, veh = sim.net, sim.traffic.veh
        e = veh.edge[cavs]
        w = sim.route_weights(0.0)
        remaining = w[e] * (1.0 - veh.pos_m[cavs] / net.length_m[e])
        dist = sim.cost_rows(0.0, pickups)  # (R, N): one reverse Dijkstra per distinct pickup
        return dist[:, net.edge_dst[e]] + remaining[None, :]

    # ------------------------------------------------------------------ events
    def on_pickup(self, cav: int) -> None:
        r = self.cav_request[cav]
        if r >= 0:
            self.book.set("status", r, PICKED_UP)
            self.book.set("pickup_s", r, self.sim.t)

    def on_dropoff(self, cav: int) -> None:
        r = self.cav_request[cav]
        if r >= 0:
            self.book.set("status", r, DELIVERED)
            self.book.set("dropoff_s", r, self.sim.t)
            self.cav_request[cav] = -1

    # ------------------------------------------------------------------ metrics
    def metrics(self) -> dict[str, float]:
        """Requests served, dropped and waiting; pickup wait and in-vehicle time (mean, p95)."""
        book = self.book
        st = book.status if len(book) else np.zeros(0, np.int64)
        done = st == DELIVERED
        picked = (st == PICKED_UP) | done
        wait = (book.pickup_s - book.earliest_s)[picked] if len(book) else np.zeros(0)
        ride = (book.dropoff_s - book.pickup_s)[done] if len(book) else np.zeros(0)

        def stat(x: np.ndarray, fn) -> float:
            return float(fn(x)) if len(x) else float("nan")

        return {
            "requests": int(len(book)),
            "served": int(done.sum()),
            "dropped": int((st == DROPPED).sum()),
            "waiting": int(((st == WAITING) | (st == ASSIGNED)).sum()),
            "in_vehicle": int((st == PICKED_UP).sum()),
            "pickup_wait_mean_s": stat(wait, np.mean),
            "pickup_wait_p95_s": stat(wait, lambda x: np.percentile(x, 95)),
            "in_vehicle_mean_s": stat(ride, np.mean),
            "in_vehicle_p95_s": stat(ride, lambda x: np.percentile(x, 95)),
        }


def _seconds(name: str, value: Any) -> float:
    """A finite time [s] given to the booking API (ints, floats, numpy numbers; not bools or
    strings)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(
        value, (int, float, np.integer, np.floating)
    ):
        raise BookingError(
            f"booking: {name} must be a number of seconds, got {type(value).__name__} {value!r}"
        )
    if not np.isfinite(value):
        raise BookingError(f"booking: {name} must be finite, got {value!r}")
    return float(value)
