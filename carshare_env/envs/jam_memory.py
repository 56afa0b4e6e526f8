"""Memory of the jams the twin has seen, per edge, from the twin's data only.

The twin keeps one estimate per edge (``k_hat`` at time ``u'``): once a CAV has left a queue,
it shows the queue as it was, however long ago. :class:`JamMemory` adds, from successive
looks at the twin (:meth:`JamMemory.update`, once per decision), when each seen jam was
**first** seen (within one look) and the last free observation before it, which is what a
jam's survival depends on: a queue of the incident generator lasts ``duration_s`` (e.g.
120-300 s), so one first seen 250 s ago is most likely gone, one seen 20 s ago most likely
not, whatever the age of its latest observation.

Per edge (arrays (E,), times in [s] of simulated time):

- ``first_seen_s``: the first jammed observation of the current jam (nan: none open), the
  middle between the previous look and the newest observation;
- ``last_jam_s``: ``u'`` of the newest jammed observation of that jam;
- ``free_before_s``: the last free observation before it (-inf: none), which bounds the
  jam's age when first seen;
- ``last_free_s``: the newest free observation (-inf: none).

An edge counts as jammed when ``k_hat >= threshold * k_max``. A free observation closes the
jam. The memory is the policy's (reset at every episode start, ``reset``), or an
observation's: :meth:`JamMemory.state_dict` / :meth:`JamMemory.load_state_dict` carry it
through a snapshot.

:func:`jam_survival` is the probability that a seen jam still stands, given the generator's
duration range.
"""

from __future__ import annotations

import numpy as np

FIELDS = ("first_seen_s", "last_jam_s", "free_before_s", "last_free_s", "_u", "_t")


class JamMemory:
    def __init__(self, threshold: float = 0.5) -> None:
        self.threshold = float(threshold)
        self.reset(0)

    def reset(self, n_edges: int) -> None:
        e = int(n_edges)
        self.first_seen_s = np.full(e, np.nan)
        self.last_jam_s = np.full(e, np.nan)
        self.free_before_s = np.full(e, -np.inf)
        self.last_free_s = np.full(e, -np.inf)
        self._u = np.zeros(e)  # u' at the previous look (the twin starts at 0)
        self._t = 0.0  # time of the previous look

    @property
    def open(self) -> np.ndarray:
        """(E,) bool: edges whose newest observation is a jam."""
        return np.isfinite(self.first_seen_s)

    def update(self, t: float, k_hat: np.ndarray, last_seen_s: np.ndarray, k_max: np.ndarray):
        """Take in what the twin observed since the previous look (``u'`` newer than then). A
        clock that went back (a new episode without :meth:`reset`) starts afresh."""
        if len(self._u) != len(k_hat) or t < self._t - 1e-9:
            self.reset(len(k_hat))
        new = last_seen_s > self._u
        jam = np.asarray(k_hat) >= self.threshold * np.asarray(k_max)
        seen_jam, seen_free = new & jam, new & ~jam
        start = seen_jam & ~self.open
        # the first jammed observation came after the previous look and by u' now: the middle
        self.first_seen_s[start] = 0.5 * (
            np.minimum(np.maximum(self._t, self._u[start]), last_seen_s[start]) + last_seen_s[start]
        )
        self.free_before_s[start] = self.last_free_s[start]
        self.last_jam_s[seen_jam] = last_seen_s[seen_jam]
        self.first_seen_s[seen_free] = np.nan
        self.last_jam_s[seen_free] = np.nan
        self.last_free_s[seen_free] = last_seen_s[seen_free]
        self._u = np.array(last_seen_s, dtype=np.float64)
        self._t = float(t)

    def state_dict(self) -> dict:
        return {
            "threshold": self.threshold,
            **{k: np.array(getattr(self, k)) for k in FIELDS if k != "_t"},
            "_t": self._t,
        }

    def load_state_dict(self, state: dict) -> None:
        self.threshold = float(state["threshold"])
        for k in FIELDS:
            v = state[k]
            setattr(self, k, float(v) if k == "_t" else np.array(v, dtype=np.float64))


def _tail_integral(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """``G(x) = ∫_x^∞ S(u) du`` for a duration ``D ~ U[lo, hi]`` (survival ``S(u) = P(D > u)``)."""
    x = np.asarray(x, dtype=np.float64)
    width = max(hi - lo, 1e-9)
    mid = np.clip(hi - x, 0.0, width) ** 2 / (2.0 * width)
    return np.where(x < lo, (lo - x) + 0.5 * width, mid)


def alive_integral(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """``H(x) = ∫_0^x S(u) du``: the expected time a queue that started uniformly in the last
    ``x`` seconds has stood by now, per unit rate (the prior of an unseen incident)."""
    x = np.maximum(np.asarray(x, dtype=np.float64), 0.0)
    return _tail_integral(0.0, lo, hi) - _tail_integral(x, lo, hi)


def jam_survival(
    t: float,
    first_seen_s: np.ndarray,
    last_jam_s: np.ndarray,
    max_age_s: np.ndarray,
    lo: float,
    hi: float,
) -> np.ndarray:
    """P(a seen jam still stands at ``t`` | it stood at ``last_jam_s``), for a queue whose
    duration is ``U[lo, hi]`` and whose age when first seen (at ``first_seen_s``) is uniform
    in ``[0, max_age_s]`` (it began after the last free observation):

    ``P = [G(t - f) - G(t - f + A)] / [G(l - f) - G(l - f + A)]`` with ``G`` the tail integral
    of the duration's survival. 1 while the jam is being observed (``t = l``)."""
    f, lj = np.asarray(first_seen_s), np.asarray(last_jam_s)
    a = np.maximum(np.asarray(max_age_s, dtype=np.float64), 1.0)
    num = _tail_integral(t - f, lo, hi) - _tail_integral(t - f + a, lo, hi)
    den = _tail_integral(lj - f, lo, hi) - _tail_integral(lj - f + a, lo, hi)
    fresh = t - lj <= 1e-9
    with np.errstate(divide="ignore", invalid="ignore"):
        p = np.where(den > 1e-12, num / np.where(den > 1e-12, den, 1.0), 0.0)
    return np.clip(np.where(fresh, 1.0, p), 0.0, 1.0)
