"""Sensing into the twin, compiled (numba): :meth:`DigitalTwin.sense
<carshare_env.core.twin.DigitalTwin.sense>` without detection misses or delay, bit-identical
to it (the numpy reference is :mod:`~carshare_env.core.twin`; ``tests/test_kernels.py``
compares the two).
"""

from __future__ import annotations

import numpy as np

from carshare_env.core.jit import jit


@jit
def _segment_distance(x, y, ax, ay, bx, by):
    abx, aby = bx - ax, by - ay
    apx, apy = x - ax, y - ay
    denom = max(abx * abx + aby * aby, 1e-12)
    t = min(max((apx * abx + apy * aby) / denom, 0.0), 1.0)
    dx = x - (ax + t * abx)
    dy = y - (ay + t * aby)
    return np.sqrt(dx * dx + dy * dy)


#: the sensing's static inputs, one tuple that the twin builds once
#: (``DigitalTwin.sensing_inputs``): the candidate edges per CAV edge (a CAV sees its own edge
#: at radius 0), ``sensing.cav_radius_m``, the map's node positions, edge ends, lengths, lanes
SENSING_INPUTS = ("candidates", "radius", "node_xy", "edge_src", "edge_dst", "length", "lanes")
#: the twin's state, one tuple built per call (:meth:`DigitalTwin.loop_state`): the working
#: RSUs' edges and coverage, the newest observation per edge, ``k_hat``, ``u'``, and the edges
#: the spatial mean AoI averages over
STATE = ("rsu_edges", "rsu_covered", "u_obs", "k_hat", "u_prime", "aoi_edges")


@jit
def sense(t, counts, cav_edge, cav_xy, sensing_inputs, state, gain, n_sensors):
    """:meth:`DigitalTwin.sense` without misses or delay, on ``sensing_inputs``
    (:data:`SENSING_INPUTS`) and the twin's ``state`` (:data:`STATE`); ``gain`` (C,) is
    overwritten, ``n_sensors`` (E,) is scratch that must be zero (left zero)."""
    candidates, radius, node_xy, edge_src, edge_dst, length, lanes = sensing_inputs
    rsu_edges, _, u_obs, k_hat, u_prime, _ = state
    c = len(cav_edge)
    n_cand = candidates.shape[1]
    pair_cav = np.empty(c * n_cand, np.int64)
    pair_edge = np.empty(c * n_cand, np.int64)
    n_pairs = 0
    for i in range(c):
        e = cav_edge[i]
        x, y = cav_xy[i, 0], cav_xy[i, 1]
        for w in range(n_cand):
            m = candidates[e, w]
            if m < 0:
                continue
            if m != e:
                dist = _segment_distance(
                    x,
                    y,
                    node_xy[edge_src[m], 0],
                    node_xy[edge_src[m], 1],
                    node_xy[edge_dst[m], 0],
                    node_xy[edge_dst[m], 1],
                )
                if not dist <= radius:
                    continue
            pair_cav[n_pairs] = i
            pair_edge[n_pairs] = m
            n_pairs += 1
            n_sensors[m] += 1
    for m in rsu_edges:
        n_sensors[m] += 1
    for i in range(c):
        gain[i] = 0.0
    for p in range(n_pairs):
        m = pair_edge[p]
        gain[pair_cav[p]] += max(0.0, t - u_obs[m]) / n_sensors[m]
    for p in range(n_pairs):
        m = pair_edge[p]
        if n_sensors[m] > 0:
            _observe(m, t, counts, length, lanes, u_obs, k_hat, u_prime)
            n_sensors[m] = 0
    for m in rsu_edges:
        if n_sensors[m] > 0:
            _observe(m, t, counts, length, lanes, u_obs, k_hat, u_prime)
            n_sensors[m] = 0


@jit
def _observe(m, t, counts, length, lanes, u_obs, k_hat, u_prime):
    u_obs[m] = max(u_obs[m], t)
    k_hat[m] = counts[m] / (length[m] * lanes[m])
    u_prime[m] = t
