"""Compiled tick loops (numba), bit-identical to the numpy reference code.

The reference implementation of every mechanic is the numpy code in :mod:`traffic`,
:mod:`twin`, :mod:`metrics` and :mod:`simulator`; the functions here do the same arithmetic
in the same order, and draw the same random numbers from the same generators (numba's
``np.random.Generator`` advances the very bit generator NumPy uses), so a run gives the same
result with or without numba — ``tests/test_kernels.py`` checks it on every scenario.

- :func:`traffic_tick`: ticks of :meth:`Traffic.tick` (movement, exit draws, admission,
  teleports) with no per-vehicle Python.
- :func:`sense`: :meth:`DigitalTwin.sense` without detection misses or delay.
- :func:`advance`: many simulator ticks in one call, until a CAV reaches a node without a
  next edge (the caller handles the event) or a tick budget ends.

numba is optional (the shim :mod:`~carshare_env.core.jit`). A simulator's engine is chosen
once, when it is built: config ``simulator.kernels``, resolved by
:func:`~carshare_env.core.jit.choose` into ``sim.kernels``. Without numba (or with
``CARSHARE_ENV_NUMBA=0`` in the environment) ``auto`` runs the numpy code: same results,
slower. Sums that numpy computes by pairwise summation use
:func:`~carshare_env.core.jit.pairwise_sum`, a port of numpy's algorithm, so that means
match to the last bit. The equations (Greenshields, eq. 2, the spatial mean AoI) are the
scalar twins in :mod:`~carshare_env.core.travel_time` and :mod:`~carshare_env.core.metrics`.
"""

from __future__ import annotations

import os

import numpy as np

from carshare_env.core.fleet import DWELL, IDLE, TO_DROPOFF, TO_PICKUP
from carshare_env.core.jit import (  # noqa: F401 - the shim's names, read as kernels.<name>
    AVAILABLE,
    CACHE_DIR,
    COMPILED_MODULES,
    choose,
    jit,
    numba,
    pairwise_sum,
    user_cache_dir,
)
from carshare_env.core.metrics import record_tick
from carshare_env.core.travel_time import (
    aoi_weighted_scalar,
    greenshields_speed_scalar,
    t_dynamic_scalar,
)

ARRIVED, BUDGET = 1, 0  # why advance() returned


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


@jit
def traffic_tick(
    n_ticks,
    edge,
    pos,
    wait,
    active,
    n_cavs,
    stalled0,
    cav_next_edge,
    cav_moving,
    capacity,
    lanes_eff,
    vfree_eff,
    length,
    k_max,
    v_min,
    dt,
    max_wait,
    succ,
    weight,
    rng,
    counts,
    speed,
    entered,
    scratch_i,
    scratch_e,
):
    """``n_ticks`` ticks of :meth:`Traffic.tick` with the same CAV inputs (one, but in the
    warm-up: :meth:`Traffic.ticks`); fills ``counts`` (after the last), ``speed`` (used in
    the last) and ``entered`` (C,, in the last); returns the number of background
    teleports."""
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


@jit
def _segment_distance(x, y, ax, ay, bx, by):
    abx, aby = bx - ax, by - ay
    apx, apy = x - ax, y - ay
    denom = max(abx * abx + aby * aby, 1e-12)
    t = min(max((apx * abx + apy * aby) / denom, 0.0), 1.0)
    dx = x - (ax + t * abx)
    dy = y - (ay + t * aby)
    return np.sqrt(dx * dx + dy * dy)


@jit
def sense(
    t,
    counts,
    cav_edge,
    cav_xy,
    candidates,
    radius,
    rsu_edges,
    rsu_covered,
    node_xy,
    edge_src,
    edge_dst,
    length,
    lanes,
    u_obs,
    k_hat,
    u_prime,
    gain,
    n_sensors,
):
    """:meth:`DigitalTwin.sense` without misses or delay; ``gain`` (C,) is overwritten,
    ``n_sensors`` (E,) is scratch that must be zero (left zero)."""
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


@jit
def advance(
    ticks0,
    dt,
    t0,
    max_after_s,
    stop_at_s,
    no_start_s,
    # traffic
    edge,
    pos,
    wait,
    active,
    n_cavs,
    stalled0,
    capacity,
    lanes_eff,
    vfree_eff,
    length,
    k_max,
    v_min,
    max_wait,
    succ,
    weight,
    rng,
    counts,
    speed,
    # fleet and simulator accumulators
    next_edge,
    phase,
    pickup,
    dropoff,
    dwell_until,
    legal_by_edge,
    odometer,
    empty_m,
    idle_next_decision,
    gain_acc,
    # twin
    candidates,
    radius,
    rsu_edges,
    rsu_covered,
    node_xy,
    edge_src,
    edge_dst,
    lanes,
    u_obs,
    k_hat,
    u_prime,
    # metrics
    phase_starts,
    aoi_edges,
    tasks,
    m_time,
    m_phase,
    m_aoi,
    m_err,
    m_tasks,
    m_n,
    # the autopilot (see autopilot_in_loop); auto_beta < 0: every autopilot decision in Python
    auto_beta,
    exp_table,
    controlled_phase,
    controlled_cavs,
    idle_interval,
    legal_heads,
    t_free,
    v_free_map,
    csr_indptr,
    csr_indices,
    csr_perm,
    # task events: pickups start boarding here; decisions left to the controller
    phase_since,
    task_pickup,
    pickups_acc,
    dwell_s,
    pending,
):
    """Simulator ticks in the order of :meth:`Simulator.tick`, at least one.

    After each tick at clock ``t`` it stops when ``t - t0 + dt > max_after_s`` or
    ``t >= stop_at_s`` (the callers' loop tests), and before a tick that would start at or
    after ``no_start_s`` (a schedule change, applied in Python). Events at nodes that need no
    Python are handled here, as :meth:`Simulator._handle_nodes` would: a boarding CAV waits;
    a CAV at its pickup starts boarding; a CAV done boarding turns loaded when its next edge
    is decided here too; a CAV away from its target with a single legal exit takes it; and
    (with ``auto_beta >= 0``) a CAV away from its target that no external controller drives
    takes the autopilot's next hop (:func:`autopilot_in_loop`); a CAV the controller drives is
    marked pending and the loop ends after that tick (recorded). Any other CAV (a drop-off, an
    idle CAV) at a node
    without a next edge stops the loop after that tick's sensing, before its metrics are
    recorded (the caller handles the node, then records). It also stops when the metrics
    arrays are full (they need room for one record at least). Returns
    ``(ticks done, ARRIVED or BUDGET, teleports)``.
    """
    c = n_cavs
    n_veh, n_edges = len(edge), len(length)
    scratch_i = np.empty(n_veh, np.int64)
    scratch_e = np.empty(n_veh)
    entered = np.zeros(c, np.bool_)
    moving = np.empty(c, np.bool_)
    empty = np.empty(c, np.bool_)
    e0 = np.empty(c, np.int64)
    p0 = np.empty(c)
    gain = np.zeros(c)
    xy = np.empty((c, 2))
    n_sensors = np.zeros(n_edges, np.int64)
    buf = np.empty(max(n_edges, 1))
    auto = np.empty(c, np.int64)
    teleports = 0
    n_slots = legal_by_edge.shape[1]
    k = 0
    while True:
        if k > 0 and ((ticks0 + k) * dt >= no_start_s or m_n + k >= len(m_time)):
            return k, BUDGET, teleports  # a schedule change, or no room for more records
        for i in range(c):
            if next_edge[i] < 0:
                wait[i] = 0.0
            e0[i] = edge[i]
            p0[i] = pos[i]
            empty[i] = phase[i] == IDLE or phase[i] == TO_PICKUP
            moving[i] = phase[i] != DWELL
        teleports += traffic_tick(
            1,
            edge,
            pos,
            wait,
            active,
            c,
            stalled0,
            next_edge,
            moving,
            capacity,
            lanes_eff,
            vfree_eff,
            length,
            k_max,
            v_min,
            dt,
            max_wait,
            succ,
            weight,
            rng,
            counts,
            speed,
            entered,
            scratch_i,
            scratch_e,
        )
        for i in range(c):
            if entered[i]:
                next_edge[i] = -1
                moved = length[e0[i]] - p0[i] + pos[i]
            else:
                moved = pos[i] - p0[i]
            odometer[i] += moved
            empty_m[i] += moved if empty[i] else 0.0
            if entered[i] and phase[i] == IDLE:
                idle_next_decision[i] = 0.0
        t = (ticks0 + k + 1) * dt
        for i in range(c):
            e = edge[i]
            frac = pos[i] / length[e]
            a, b = edge_src[e], edge_dst[e]
            for d in range(2):
                xy[i, d] = node_xy[a, d] + frac * (node_xy[b, d] - node_xy[a, d])
        sense(
            t,
            counts,
            edge[:c],
            xy,
            candidates,
            radius,
            rsu_edges,
            rsu_covered,
            node_xy,
            edge_src,
            edge_dst,
            length,
            lanes,
            u_obs,
            k_hat,
            u_prime,
            gain,
            n_sensors,
        )
        arrived = False
        n_auto = 0
        n_pending = 0
        for i in range(c):
            gain_acc[i] += gain[i]
            e = edge[i]
            if next_edge[i] >= 0 or pos[i] < length[e]:
                continue
            ph = phase[i]
            if ph == DWELL and t < dwell_until[i] - 1e-9:
                continue  # boarding
            node = edge_dst[e]
            n_legal, only = 0, -1
            for s in range(n_slots):
                if legal_by_edge[e, s] >= 0:
                    n_legal += 1
                    only = max(only, legal_by_edge[e, s])
            if ph == TO_PICKUP and node == pickup[i]:
                until = t + dwell_s
                if t < until - 1e-9:  # the pickup: boarding starts (a zero dwell: Python)
                    task_pickup[i] = t
                    dwell_until[i] = until
                    phase[i] = DWELL
                    phase_since[i] = t
                    pickups_acc[i] += 1
                    continue
            elif (
                ph == DWELL
                and node != dropoff[i]
                and (
                    n_legal == 1
                    or auto_beta >= 0.0
                    and not (controlled_phase[TO_DROPOFF] and controlled_cavs[i])
                )
            ):
                phase[i] = TO_DROPOFF  # boarding over; the next edge below, as for any loaded CAV
                phase_since[i] = t
                ph = TO_DROPOFF
            if (ph == TO_PICKUP and node != pickup[i]) or (ph == TO_DROPOFF and node != dropoff[i]):
                if n_legal == 1:
                    next_edge[i] = only
                    continue
                if controlled_phase[ph] and controlled_cavs[i]:
                    # a decision for the external controller: the loop ends after this tick
                    pending[i] = True
                    n_pending += 1
                    continue
                if auto_beta >= 0.0:
                    auto[n_auto] = i
                    n_auto += 1
                    continue
            arrived = True
        if n_auto > 0 and not autopilot_in_loop(
            auto[:n_auto],
            t,
            dt,
            auto_beta,
            exp_table,
            phase,
            pickup,
            dropoff,
            edge,
            next_edge,
            idle_next_decision,
            idle_interval,
            legal_by_edge,
            legal_heads,
            t_free,
            length,
            v_free_map,
            k_max,
            v_min,
            k_hat,
            u_prime,
            csr_indptr,
            csr_indices,
            csr_perm,
        ):
            arrived = True  # an AoI outside the table: Python decides
        k += 1
        if arrived:
            return k, ARRIVED, teleports
        record_tick(
            m_n + k - 1,
            t,
            phase_starts,
            u_prime,
            aoi_edges,
            k_hat,
            counts,
            length,
            lanes,
            tasks,
            m_time,
            m_phase,
            m_aoi,
            m_err,
            m_tasks,
            buf,
        )
        if n_pending > 0 or t - t0 + dt > max_after_s or t >= stop_at_s:
            return k, BUDGET, teleports


@jit
def dijkstra(indptr, indices, perm, weights, sources, n_nodes, out, need_ptr, need):
    """Shortest-path costs from each of ``sources`` on a CSR graph whose entry ``k`` weighs
    ``weights[perm[k]]`` (binary heap, lazy deletion); fills ``out`` (len(sources), N).

    Equal to ``scipy.sparse.csgraph.dijkstra``: with positive weights both return the unique
    fixed point ``d(v) = min_u d(u) + w(u, v)``, summed in the same order. When source ``i``
    lists nodes ``need[need_ptr[i] : need_ptr[i + 1]]``, the search stops once all of them are
    settled; nodes not settled by then are ``inf`` (like scipy's ``limit``). Returns the
    number of nodes settled.
    """
    nnz = len(indices)
    heap_d = np.empty(nnz + 1)
    heap_v = np.empty(nnz + 1, np.int64)
    wanted = np.zeros(n_nodes, np.bool_)
    settled = np.zeros(n_nodes, np.bool_)
    n_settled = 0
    for si in range(len(sources)):
        dist = out[si]
        for v in range(n_nodes):
            dist[v] = np.inf
            settled[v] = False
        n_want = 0
        for j in range(need_ptr[si], need_ptr[si + 1]):
            if not wanted[need[j]]:
                wanted[need[j]] = True
                n_want += 1
        early = n_want > 0
        s = sources[si]
        dist[s] = 0.0
        heap_d[0], heap_v[0] = 0.0, s
        size = 1
        while size > 0:
            d, u = heap_d[0], heap_v[0]
            size -= 1
            if size > 0:  # move the last entry to the root and sift it down
                ld, lv = heap_d[size], heap_v[size]
                i = 0
                while True:
                    c = 2 * i + 1
                    if c >= size:
                        break
                    if c + 1 < size and heap_d[c + 1] < heap_d[c]:
                        c += 1
                    if heap_d[c] < ld:
                        heap_d[i], heap_v[i] = heap_d[c], heap_v[c]
                        i = c
                    else:
                        break
                heap_d[i], heap_v[i] = ld, lv
            if d > dist[u] or settled[u]:
                continue
            settled[u] = True
            n_settled += 1
            if wanted[u]:
                wanted[u] = False
                n_want -= 1
                if n_want == 0:
                    break
            for k in range(indptr[u], indptr[u + 1]):
                v = indices[k]
                nd = d + weights[perm[k]]
                if nd < dist[v]:
                    dist[v] = nd
                    i = size  # push and sift up
                    size += 1
                    while i > 0:
                        p = (i - 1) // 2
                        if heap_d[p] > nd:
                            heap_d[i], heap_v[i] = heap_d[p], heap_v[p]
                            i = p
                        else:
                            break
                    heap_d[i], heap_v[i] = nd, v
        if early:
            for v in range(n_nodes):
                wanted[v] = False
                if not settled[v]:
                    dist[v] = np.inf
    return n_settled


@jit
def slot_costs_from_dist(exits, heads, weights, dist):
    """(m, S) ``weights[exit] + dist[j, head]`` per legal exit slot, ``inf`` elsewhere."""
    m, n_slots = exits.shape
    out = np.empty((m, n_slots))
    for j in range(m):
        for s in range(n_slots):
            e = exits[j, s]
            out[j, s] = weights[e] + dist[j, heads[j, s]] if e >= 0 else np.inf
    return out


@jit
def fill_route_weights(
    t, dt, beta, exp_table, t_free, length, v_free_map, k_max, v_min, k_hat, u_prime, out
):
    """The twin's eq. 2 weights (:meth:`DigitalTwin.t_weighted`) into ``out``; False if an
    AoI is not a whole number of ticks inside ``exp_table`` (then Python computes them).

    ``exp_table[n] = np.exp(-beta * (n * dt))`` is computed by numpy, so the factors are
    numpy's own (numba's libm ``exp`` differs from numpy's SIMD one in the last bit)."""
    for e in range(len(out)):
        t_dyn = t_dynamic_scalar(length[e], v_free_map[e], k_hat[e], k_max[e], v_min)
        if beta == 0.0:
            out[e] = t_dyn
            continue
        aoi = max(0.0, t - u_prime[e])
        n = int(aoi / dt + 0.5)
        if n >= len(exp_table) or n * dt != aoi:
            return False
        out[e] = aoi_weighted_scalar(t_dyn, t_free[e], exp_table[n])
    return True


@jit
def slot_costs_to_targets(
    cavs, targets, w, edge, legal_by_edge, legal_heads, indptr, indices, perm, out
):
    """The one slot scoring of the compiled routing: ``out[b, s] = w[exit] + cost(head of the
    exit → targets[b])`` for each exit slot ``s`` of CAV ``cavs[b]`` (at the end of its edge
    ``edge[cavs[b]]``), ``inf`` where the slot is not legal; rows with ``targets[b] < 0`` are
    left as they are. One reverse search per distinct target, stopped once the heads of its
    CAVs' exits are settled (costs exact there, which is all a slot cost reads)."""
    n_nodes = len(indptr) - 1
    n_slots = legal_by_edge.shape[1]
    m = len(cavs)
    done = np.zeros(m, np.bool_)
    dist = np.empty((1, n_nodes))
    src = np.empty(1, np.int64)
    need = np.empty(m * n_slots, np.int64)
    need_ptr = np.zeros(2, np.int64)
    for a in range(m):
        if done[a] or targets[a] < 0:
            continue
        g = targets[a]
        n_need = 0  # the group: every CAV with this target
        for b in range(a, m):
            if targets[b] == g:
                for s in range(n_slots):
                    if legal_heads[edge[cavs[b]], s] >= 0:
                        need[n_need] = legal_heads[edge[cavs[b]], s]
                        n_need += 1
        src[0] = g
        need_ptr[1] = n_need
        dijkstra(indptr, indices, perm, w, src, n_nodes, dist, need_ptr, need[:n_need])
        for b in range(a, m):
            if targets[b] != g:
                continue
            done[b] = True
            e = edge[cavs[b]]
            for s in range(n_slots):
                ex = legal_by_edge[e, s]
                out[b, s] = w[ex] + dist[0, legal_heads[e, s]] if ex >= 0 else np.inf


@jit
def autopilot_in_loop(
    cavs,
    t,
    dt,
    beta,
    exp_table,
    phase,
    pickup,
    dropoff,
    edge,
    next_edge,
    idle_next_decision,
    idle_interval,
    legal_by_edge,
    legal_heads,
    t_free,
    length,
    v_free_map,
    k_max,
    v_min,
    k_hat,
    u_prime,
    indptr,
    indices,
    perm,
):
    """:meth:`Simulator.autopilot` for CAVs at a node away from their target: β = ``beta``
    when empty, 0 when loaded (:func:`slot_costs_to_targets` per β); the first cheapest legal
    slot (``np.argmin``). Returns False, deciding nothing, if the weights cannot be computed
    here."""
    n_edges, m = len(t_free), len(cavs)
    n_slots = legal_by_edge.shape[1]
    w_empty = np.empty(n_edges)
    w_loaded = np.empty(n_edges)
    to_empty = np.full(m, -1, np.int64)  # the target under β (empty CAVs), else -1
    to_loaded = np.full(m, -1, np.int64)  # the target under β = 0 (loaded CAVs), else -1
    need_empty = need_loaded = False
    for a in range(m):
        i = cavs[a]
        if phase[i] == TO_PICKUP:
            need_empty = True
            to_empty[a] = pickup[i]
        else:
            need_loaded = True
            to_loaded[a] = dropoff[i]
    if need_empty and not fill_route_weights(
        t, dt, beta, exp_table, t_free, length, v_free_map, k_max, v_min, k_hat, u_prime, w_empty
    ):
        return False
    if need_loaded:
        fill_route_weights(
            t,
            dt,
            0.0,
            exp_table,
            t_free,
            length,
            v_free_map,
            k_max,
            v_min,
            k_hat,
            u_prime,
            w_loaded,
        )
    cost = np.full((m, n_slots), np.inf)
    for loaded in range(2):  # one call site: the compiled code holds the scoring once
        if need_loaded if loaded else need_empty:
            slot_costs_to_targets(
                cavs,
                to_loaded if loaded else to_empty,
                w_loaded if loaded else w_empty,
                edge,
                legal_by_edge,
                legal_heads,
                indptr,
                indices,
                perm,
                cost,
            )
    for a in range(m):
        j = cavs[a]
        best, best_cost = 0, np.inf
        for s in range(n_slots):
            if s == 0 or cost[a, s] < best_cost:
                best, best_cost = s, cost[a, s]
        next_edge[j] = legal_by_edge[edge[j], best]
        if next_edge[j] < 0:
            idle_next_decision[j] = t + idle_interval
    return True


@jit
def decision_costs(
    cavs,
    targets,
    t,
    dt,
    beta,
    exp_table,
    edge,
    legal_by_edge,
    legal_heads,
    t_free,
    length,
    v_free_map,
    k_max,
    v_min,
    k_hat,
    u_prime,
    indptr,
    indices,
    perm,
    cost0,
    costb,
):
    """:meth:`Simulator.slot_costs` under β = 0 and β for the CAVs ``cavs`` at a node, into
    ``cost0`` / ``costb`` (m, S), by :func:`slot_costs_to_targets`. Rows of a CAV without a
    target (-1) stay as they are (``inf``). False (nothing written) if the weights need
    Python."""
    n_edges = len(t_free)
    w0 = np.empty(n_edges)
    wb = np.empty(n_edges)
    if not fill_route_weights(
        t, dt, beta, exp_table, t_free, length, v_free_map, k_max, v_min, k_hat, u_prime, wb
    ):
        return False
    fill_route_weights(
        t, dt, 0.0, exp_table, t_free, length, v_free_map, k_max, v_min, k_hat, u_prime, w0
    )
    for which in range(2):  # one call site: the compiled code holds the scoring once
        slot_costs_to_targets(
            cavs,
            targets,
            wb if which else w0,
            edge,
            legal_by_edge,
            legal_heads,
            indptr,
            indices,
            perm,
            costb if which else cost0,
        )
    return True


# ---------------------------------------------------------------------- first run

#: [s] about how long compiling takes on one core, once per install (measured, see the README)
COMPILE_S = 30


def cache_is_warm() -> bool:
    """Whether numba's cache holds the compiled loops of every module (a cold cache means the
    first episode compiles them first). Unknown (False) when numba's cache layout cannot be read."""
    if not AVAILABLE or CACHE_DIR is None:
        return not AVAILABLE
    import importlib.util

    try:
        from numba.core.caching import _CacheLocator
    except ImportError:  # pragma: no cover - another numba layout
        return False
    for name in COMPILED_MODULES:
        spec = importlib.util.find_spec(name)
        if spec is None or not spec.origin:
            return False
        folder = os.path.join(CACHE_DIR, _CacheLocator.get_suitable_cache_subpath(spec.origin))
        stem = os.path.splitext(os.path.basename(spec.origin))[0]
        try:
            if not any(f.startswith(stem + ".") and f.endswith(".nbi") for f in os.listdir(folder)):
                return False
        except OSError:
            return False
    return True


def compile_notice() -> str | None:
    """One line for a first run whose loops still compile (None when the cache is warm)."""
    if cache_is_warm():
        return None
    where = CACHE_DIR or "nowhere (no writable cache folder: every run compiles)"
    return (
        f"carshare-env: compiling the simulator's loops (numba) once, about {COMPILE_S} s (longer"
        f" on a busy machine); later runs load them from the cache in {where}"
    )
