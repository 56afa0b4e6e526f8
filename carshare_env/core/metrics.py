"""The paper's metrics: the spatial mean AoI, the twin error, per-tick records, phase tables.

- :func:`spatial_mean_aoi` is the readable reference (numpy) of the spatial mean AoI
  ``max(0, t − mean u'[edges])`` [s]; :func:`spatial_mean_aoi_scalar` is its one twin for the
  compiled engine (numpy's pairwise summation, so the two agree to the last bit;
  ``tests/test_travel_time.py`` checks it).
- :class:`Metrics` holds one record per tick; :func:`record_tick` writes one record in the
  compiled loops, :meth:`Metrics.append` in the numpy code.
- :class:`StepEvents` is what the fleet did over a stretch of ticks (the env's step).
- :func:`phase_summary` is the per-phase table of :meth:`Simulator.summary`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from carshare_env.core.jit import jit, pairwise_sum


def spatial_mean_aoi(t: float, u_prime: np.ndarray, aoi_edges: np.ndarray) -> float:
    """Spatially averaged Age of Information ``max(0, t − mean(u'[aoi_edges]))`` [s]."""
    return float(max(0.0, t - u_prime[aoi_edges].mean()))


@jit
def spatial_mean_aoi_scalar(t, u_prime, aoi_edges, buf):
    """:func:`spatial_mean_aoi` for the compiled engine; ``buf`` is scratch of at least
    ``len(aoi_edges)`` floats."""
    n_a = len(aoi_edges)
    for j in range(n_a):
        buf[j] = u_prime[aoi_edges[j]]
    return max(0.0, t - (0.0 + pairwise_sum(buf, 0, n_a)) / n_a)


@dataclass
class Metrics:
    """Per-tick records, preallocated (cheap to read: slice ``[: n]``)."""

    time_s: np.ndarray
    phase: np.ndarray
    mean_aoi_s: np.ndarray
    twin_error: np.ndarray
    tasks_completed: np.ndarray
    n: int = 0

    @classmethod
    def empty(cls, n: int) -> Metrics:
        return cls(
            np.zeros(n), np.zeros(n, np.int64), np.zeros(n), np.zeros(n), np.zeros(n, np.int64)
        )

    def reserve(self, k: int) -> None:
        """Room for ``k`` more records."""
        while self.n + k > len(self.time_s):  # ticks past the horizon
            for name in ("time_s", "phase", "mean_aoi_s", "twin_error", "tasks_completed"):
                arr = getattr(self, name)
                setattr(self, name, np.concatenate([arr, np.zeros_like(arr)]))

    def loop_state(self, tasks: int) -> tuple:
        """The records for the compiled code (:data:`STATE`), with ``tasks`` completed so far:
        built per call (:meth:`reserve` puts new arrays in place of the old)."""
        return (
            self.time_s,
            self.phase,
            self.mean_aoi_s,
            self.twin_error,
            self.tasks_completed,
            self.n,
            tasks,
        )

    def append(self, t: float, phase: int, aoi: float, err: float, tasks: int) -> None:
        """One record at the end."""
        i = self.n
        self.reserve(1)
        self.time_s[i], self.phase[i], self.mean_aoi_s[i] = t, phase, aoi
        self.twin_error[i], self.tasks_completed[i] = err, tasks
        self.n = i + 1

    def as_dict(self) -> dict[str, np.ndarray]:
        n = self.n
        return {
            "time_s": self.time_s[:n],
            "phase": self.phase[:n],
            "mean_aoi_s": self.mean_aoi_s[:n],
            "twin_error": self.twin_error[:n],
            "tasks_completed": self.tasks_completed[:n],
        }


#: the records' arrays and counts for the compiled code, one tuple built per call
#: (:meth:`Metrics.loop_state`): its five arrays, the records so far, and the tasks completed
STATE = ("time_s", "phase", "mean_aoi_s", "twin_error", "tasks_completed", "n", "tasks")


@jit
def record_tick(i, t, phase_starts, twin, sensing_inputs, counts, metrics, buf):
    """Record ``i`` of :class:`Metrics` (``metrics``, :data:`STATE`) at clock ``t``: the
    compiled twin of the numpy record (the traffic phase, :func:`spatial_mean_aoi`, the twin
    error ``mean |k_hat − k|``), on the twin's state (``twin_kernels.STATE``) and the map's
    lengths and lanes in ``sensing_inputs``; ``buf`` is scratch of at least E floats."""
    _, _, _, k_hat, u_prime, aoi_edges = twin
    length, lanes = sensing_inputs[5], sensing_inputs[6]
    m_time, m_phase, m_aoi, m_err, m_tasks, _, tasks = metrics
    aoi = spatial_mean_aoi_scalar(t, u_prime, aoi_edges, buf)
    n_e = len(k_hat)
    for e in range(n_e):
        buf[e] = abs(k_hat[e] - counts[e] / (length[e] * lanes[e]))
    err = (0.0 + pairwise_sum(buf, 0, n_e)) / n_e
    ph = -1
    for s in phase_starts:
        if s <= t:
            ph += 1
    m_time[i] = t
    m_phase[i] = ph if t >= 0 else 0
    m_aoi[i] = aoi
    m_err[i] = err
    m_tasks[i] = tasks


@dataclass(frozen=True)
class StepEvents:
    """What the fleet did over a stretch of ticks (see :meth:`Simulator.take_step_events`)."""

    pickups: np.ndarray  # (C,) int64 pickups per CAV
    dropoffs: np.ndarray  # (C,) int64 drop-offs (tasks completed) per CAV
    info_gain_s: np.ndarray  # (C,) [s] AoI each CAV's sensing reset (split between sensors)
    aoi_integral_s2: float  # [s²] ∫ spatial mean AoI dt over the records since ``first_record``


def phase_summary(
    metrics: Metrics,
    task_phase: np.ndarray,
    phase_starts: np.ndarray,
    phase_names: list[str],
    horizon_s: float,
    t: float,
) -> dict[str, dict]:
    """Per traffic phase begun by ``t``: its span, tasks done (``task_phase``: each task's
    phase), tasks/min, and the peak and mean of the spatial mean AoI."""
    m = metrics.as_dict()
    out = {}
    bounds = list(phase_starts) + [horizon_s]
    for p, name in enumerate(phase_names):
        start, end = bounds[p], min(bounds[p + 1], t)
        if end <= start:
            continue
        sel = m["phase"] == p
        n_tasks = int((task_phase == p).sum())
        out[name] = {
            "start_s": float(start),
            "end_s": float(end),
            "tasks": n_tasks,
            "tasks_per_min": n_tasks / ((end - start) / 60.0),
            "peak_mean_aoi_s": float(m["mean_aoi_s"][sel].max()) if sel.any() else float("nan"),
            "mean_aoi_s": float(m["mean_aoi_s"][sel].mean()) if sel.any() else float("nan"),
        }
    return out
