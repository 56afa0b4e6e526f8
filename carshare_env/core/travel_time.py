"""Travel-time model: Greenshields and the paper's AoI-weighted travel time (eq. 2).

Pure, vectorized functions over per-edge arrays; every argument broadcasts.
"""

from __future__ import annotations

import numpy as np


def greenshields_speed(v_free_mps, k_vpm, k_max_vpm, v_min_mps):
    """Greenshields speed ``v(k) = v_free·(1 − k/k_max)``, floored at ``min(v_min, v_free)`` [m/s].

    ``k`` and ``k_max`` are per lane [veh/m per lane].
    """
    # the floor never lifts a slow street above its own free speed
    return np.maximum(
        np.minimum(v_min_mps, v_free_mps), v_free_mps * (1.0 - np.asarray(k_vpm) / k_max_vpm)
    )


def t_free(length_m, v_free_mps):
    """Free-flow travel time ``T_free = l / v_free`` [s]."""
    return np.asarray(length_m) / v_free_mps


def t_dynamic(length_m, v_free_mps, k_vpm, k_max_vpm, v_min_mps):
    """Dynamic travel time ``T_dynamic = l / v(k)`` [s] on density ``k`` (the twin's ``k_hat``)."""
    return np.asarray(length_m) / greenshields_speed(v_free_mps, k_vpm, k_max_vpm, v_min_mps)


def aoi_weighted(t_dynamic_s, t_free_s, aoi_s, beta_per_s):
    """The paper's eq. 2: ``T = (T_dynamic − T_free)·exp(−β·AoI) + T_free`` [s].

    ``β = 0`` gives ``T_dynamic``; ``AoI → ∞`` (with ``β > 0``) gives ``T_free``.
    """
    if np.isscalar(beta_per_s) and beta_per_s == 0:
        return np.asarray(t_dynamic_s, dtype=np.float64).copy()
    return (np.asarray(t_dynamic_s) - t_free_s) * np.exp(-beta_per_s * np.asarray(aoi_s)) + t_free_s
