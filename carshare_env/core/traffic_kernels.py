"""The traffic tick, compiled (numba): :meth:`Traffic.tick <carshare_env.core.traffic.Traffic.tick>`
(movement, exit draws, admission, teleports) with no per-vehicle Python, bit-identical to it.

The numpy reference is :mod:`~carshare_env.core.traffic`; ``tests/test_kernels.py`` compares
the two on every shipped scenario. numba's ``np.random.Generator`` advances the very bit
generator numpy uses, so both draw the same numbers.
"""

from __future__ import annotations

import numpy as np

from carshare_env.core.jit import jit, pairwise_sum
from carshare_env.core.travel_time import (
    greenshields_speed_scalar,
)


@jit
def _count(edge, active, counts):
    counts[:] = 0
    for r in range(len(edge)):
        if active[r]:
            counts[edge[r]] += 1


@jit
def _relocate(r, edge, pos, wait, active, capacity, counts, rng):
    """Teleport vehicle ``r`` to a random other edge with free space; True if it moved."""
    _count(edge, active, counts)
    n_free = 0
    for e in range(len(capacity)):
        if counts[e] < capacity[e] and e != edge[r]:
            n_free += 1
    if n_free == 0:
        return False
    k = rng.integers(0, n_free)
    for e in range(len(capacity)):
        if counts[e] < capacity[e] and e != edge[r]:
            if k == 0:
                edge[r] = e
                pos[r] = 0.0
                wait[r] = 0.0
                return True
            k -= 1
    return False


#: the tick's static inputs, one tuple that :class:`~carshare_env.core.traffic.Traffic` builds
#: once (``Traffic.tick_inputs``): the CAV count, the map's lengths and jam densities, the turn
#: table, and the config's ``v_min_mps``, ``dt_s`` and ``max_wait_s``
TICK_INPUTS = ("n_cavs", "length", "k_max", "succ", "weight", "v_min", "dt", "max_wait")
#: the traffic state it moves, one tuple built per call (:meth:`Traffic.loop_state`): the live
#: vehicle rows (edge, position, wait, active), the first stalled row, and the schedule's
#: capacities, lanes and free speeds per edge
STATE = ("edge", "pos", "wait", "active", "stalled0", "capacity", "lanes_eff", "vfree_eff")


@jit
def traffic_tick(n_ticks, tick_inputs, state, rng, cav_next_edge, cav_moving, out, scratch):
    """``n_ticks`` ticks of :meth:`Traffic.tick` with the same CAV inputs (one, but in the
    warm-up: :meth:`Traffic.ticks`), on ``tick_inputs`` (:data:`TICK_INPUTS`) and ``state``
    (:data:`STATE`); fills ``out = (counts, speed, entered)``: ``counts`` after the last,
    ``speed`` used in the last, ``entered`` (C,) in the last; ``scratch`` is (V,) int and
    float space. Returns the number of background teleports."""
    n_cavs, length, k_max, succ, weight, v_min, dt, max_wait = tick_inputs
    edge, pos, wait, active, stalled0, capacity, lanes_eff, vfree_eff = state
    counts, speed, entered = out
    scratch_i, scratch_e = scratch
    n_veh, n_edges, n_slots = len(edge), len(length), succ.shape[1]
    c = n_cavs
    teleports = 0
    for _ in range(n_ticks):
        _count(edge, active, counts)
        for e in range(n_edges):
            vf = vfree_eff[e]
            k = counts[e] / (length[e] * lanes_eff[e])
            speed[e] = greenshields_speed_scalar(vf, k, k_max[e], v_min)
        # movement; rows that reach the end of their edge, in row order
        rows = scratch_i  # (V,) rows at the end
        excess = scratch_e  # (V,) [m] overshoot per row
        n_end = 0
        n_bg_end = 0
        for r in range(n_veh):
            mv = active[r] and r < stalled0 and (r >= c or cav_moving[r])
            le = length[edge[r]]
            raw = pos[r] + (speed[edge[r]] * dt if mv else 0.0)
            p = min(raw, le)
            pos[r] = p
            excess[r] = raw - p
            if mv and p >= le:
                rows[n_end] = r
                n_end += 1
                if r >= c:
                    n_bg_end += 1
        for i in range(c):
            entered[i] = False
        if n_end == 0:
            _count(edge, active, counts)
            continue
        # free space at the start of the tick
        want = np.empty(n_end, np.int64)
        u = rng.random(n_bg_end) if n_bg_end > 0 else np.empty(0)
        w = np.empty(n_slots)
        cum = np.empty(n_slots)
        j_bg = 0
        n_ok = 0
        for j in range(n_end):
            r = rows[j]
            if r < c:
                want[j] = cav_next_edge[r]
            else:
                e = edge[r]
                for s in range(n_slots):
                    nxt = succ[e, s]
                    free_s = capacity[nxt if nxt >= 0 else 0] - counts[nxt if nxt >= 0 else 0]
                    w[s] = weight[e, s] * (1.0 if free_s > 0 else 0.0)
                total = 0.0 + pairwise_sum(w, 0, n_slots)
                acc = 0.0
                x = u[j_bg] * total
                j_bg += 1
                pick = 0
                for s in range(n_slots):
                    acc = w[s] if s == 0 else acc + w[s]
                    cum[s] = acc
                    if acc <= x:
                        pick += 1
                pick = min(pick, n_slots - 1)
                want[j] = succ[e, pick] if total > 0 else -1
            if want[j] >= 0:
                n_ok += 1
        accepted = np.zeros(n_end, np.bool_)
        if n_ok > 0:
            cand = np.empty(n_ok, np.int64)  # indices into rows
            k = 0
            for j in range(n_end):
                if want[j] >= 0:
                    cand[k] = j
                    k += 1
            order = rng.permutation(n_ok)
            taken = np.zeros(n_edges, np.int64)
            for k in range(n_ok):
                j = cand[order[k]]
                t = want[j]
                if taken[t] < capacity[t] - counts[t]:
                    accepted[j] = True
                taken[t] += 1
            for j in range(n_end):
                if accepted[j]:
                    r = rows[j]
                    dest = want[j]
                    edge[r] = dest
                    pos[r] = min(excess[r], 0.999 * length[dest])
                    wait[r] = 0.0
                    if r < c:
                        entered[r] = True
        # every stuck vehicle waits one more tick; then the late ones are teleported, in row order
        late = np.empty(n_end, np.int64)
        n_late = 0
        for j in range(n_end):
            if not accepted[j]:
                r = rows[j]
                wait[r] += dt
                if wait[r] > max_wait:
                    late[n_late] = r
                    n_late += 1
        for j in range(n_late):
            r = late[j]
            if r < c:  # a stuck CAV pushes one background vehicle off its target edge
                target = cav_next_edge[r]
                if target < 0:
                    continue
                _count(edge, active, counts)
                if counts[target] >= capacity[target]:
                    n_oth = 0
                    for q in range(c, stalled0):
                        if active[q] and edge[q] == target:
                            n_oth += 1
                    if n_oth == 0:
                        continue
                    pick = rng.integers(0, n_oth)
                    for q in range(c, stalled0):
                        if active[q] and edge[q] == target:
                            if pick == 0:
                                if _relocate(q, edge, pos, wait, active, capacity, counts, rng):
                                    teleports += 1
                                break
                            pick -= 1
                edge[r] = target
                pos[r] = 0.0
                wait[r] = 0.0
                entered[r] = True
            elif _relocate(r, edge, pos, wait, active, capacity, counts, rng):
                teleports += 1
        _count(edge, active, counts)
    return teleports
