"""Travel-time model: Greenshields and the paper's AoI-weighted travel time (eq. 2).

Each equation is written once per engine, side by side:

- the vectorised numpy function (every argument broadcasts): the readable reference and
  the test oracle, used by the numpy code;
- its scalar twin (``*_scalar``, one edge at a time) for the compiled engine, compiled by
  the :mod:`~carshare_env.core.jit` shim (plain Python without numba). Every compiled call
  site uses it; ``tests/test_travel_time.py`` checks it equals the numpy function bit for bit.

eq. 2's ``exp(−β·AoI)`` factor is not computed in the scalar twin: it takes numpy's own
factor (tabulated by numpy), since numba's libm ``exp`` may differ in the last bit.
"""

from __future__ import annotations

import numpy as np

from carshare_env.core.jit import jit


def greenshields_speed(v_free_mps, k_vpm, k_max_vpm, v_min_mps):
    """Greenshields speed ``v(k) = v_free·(1 − k/k_max)``, floored at ``min(v_min, v_free)`` [m/s].

    ``k`` and ``k_max`` are per lane [veh/m per lane].
    """
    # the floor never lifts a slow street above its own free speed
    return np.maximum(
        np.minimum(v_min_mps, v_free_mps), v_free_mps * (1.0 - np.asarray(k_vpm) / k_max_vpm)
    )


@jit
def greenshields_speed_scalar(v_free_mps, k_vpm, k_max_vpm, v_min_mps):
    """:func:`greenshields_speed` of one edge (floats)."""
    return max(min(v_min_mps, v_free_mps), v_free_mps * (1.0 - k_vpm / k_max_vpm))


def t_free(length_m, v_free_mps):
    """Free-flow travel time ``T_free = l / v_free`` [s]."""
    return np.asarray(length_m) / v_free_mps


def t_dynamic(length_m, v_free_mps, k_vpm, k_max_vpm, v_min_mps):
    """Dynamic travel time ``T_dynamic = l / v(k)`` [s] on density ``k`` (the twin's ``k_hat``)."""
    return np.asarray(length_m) / greenshields_speed(v_free_mps, k_vpm, k_max_vpm, v_min_mps)


@jit
def t_dynamic_scalar(length_m, v_free_mps, k_vpm, k_max_vpm, v_min_mps):
    """:func:`t_dynamic` of one edge (floats)."""
    return length_m / greenshields_speed_scalar(v_free_mps, k_vpm, k_max_vpm, v_min_mps)


def aoi_weighted(t_dynamic_s, t_free_s, aoi_s, beta_per_s):
    """The paper's eq. 2: ``T = (T_dynamic − T_free)·exp(−β·AoI) + T_free`` [s].

    ``β = 0`` gives ``T_dynamic``; ``AoI → ∞`` (with ``β > 0``) gives ``T_free``.
    """
    if np.isscalar(beta_per_s) and beta_per_s == 0:
        return np.asarray(t_dynamic_s, dtype=np.float64).copy()
    return (np.asarray(t_dynamic_s) - t_free_s) * np.exp(-beta_per_s * np.asarray(aoi_s)) + t_free_s


@jit
def aoi_weighted_scalar(t_dynamic_s, t_free_s, exp_factor):
    """:func:`aoi_weighted` of one edge, given its factor ``exp(−β·AoI)`` as numpy computes it."""
    return (t_dynamic_s - t_free_s) * exp_factor + t_free_s
