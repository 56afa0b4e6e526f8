"""Route searches and decisions, compiled (numba): the bounded Dijkstra of
:class:`~carshare_env.core.routing.Router`, eq. 2's route weights, the slot costs, the
autopilot of the fused loop and the decision costs of :class:`~carshare_env.core.planner.Planner`,
bit-identical to their numpy reference in :mod:`~carshare_env.core.routing` and
:mod:`~carshare_env.core.planner` (``tests/test_kernels.py`` and ``tests/test_planner.py``
compare them).
"""

from __future__ import annotations

import numpy as np

from carshare_env.core.fleet import TO_PICKUP
from carshare_env.core.jit import jit
from carshare_env.core.travel_time import (
    aoi_weighted_scalar,
    t_dynamic_scalar,
)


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


#: the compiled decisions' static inputs, as tuples that :class:`~carshare_env.core.planner.Planner`
#: builds once (``Planner.compiled_inputs``, ``(auto_beta, eq2, graph)``):
#: eq. 2's inputs, for :func:`fill_route_weights`
EQ2 = ("dt", "exp_table", "t_free", "length", "v_free", "k_max", "v_min")
#: the search graph, for :func:`slot_costs_to_targets`: legal exits per arrival edge and their
#: heads, then the reversed graph in CSR form (:attr:`Router.reverse_graph`)
GRAPH = ("legal_by_edge", "legal_heads", "indptr", "indices", "perm")


@jit
def fill_route_weights(t, beta, eq2, k_hat, u_prime, out):
    """The twin's eq. 2 weights (:meth:`DigitalTwin.t_weighted`) into ``out``; False if an
    AoI is not a whole number of ticks inside ``exp_table`` (then Python computes them).

    ``exp_table[n] = np.exp(-beta * (n * dt))`` is computed by numpy, so the factors are
    numpy's own (numba's libm ``exp`` differs from numpy's SIMD one in the last bit)."""
    dt, exp_table, t_free, length, v_free_map, k_max, v_min = eq2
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
def slot_costs_to_targets(cavs, targets, w, edge, graph, out):
    """The one slot scoring of the compiled routing: ``out[b, s] = w[exit] + cost(head of the
    exit → targets[b])`` for each exit slot ``s`` of CAV ``cavs[b]`` (at the end of its edge
    ``edge[cavs[b]]``), ``inf`` where the slot is not legal; rows with ``targets[b] < 0`` are
    left as they are. One reverse search per distinct target, stopped once the heads of its
    CAVs' exits are settled (costs exact there, which is all a slot cost reads)."""
    legal_by_edge, legal_heads, indptr, indices, perm = graph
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
def autopilot_in_loop(cavs, t, plan, twin, fleet, edge, idle_next_decision, idle_interval):
    """:meth:`Simulator.autopilot` for CAVs at a node away from their target: β =
    ``auto_beta`` when empty, 0 when loaded (:func:`slot_costs_to_targets` per β); the first
    cheapest legal slot (``np.argmin``). ``plan`` is ``Planner.compiled_inputs``, ``twin``
    :meth:`DigitalTwin.loop_state` and ``fleet`` :meth:`Fleet.loop_state`. Returns False,
    deciding nothing, if the weights cannot be computed here."""
    beta, eq2, graph = plan
    _, _, _, k_hat, u_prime, _ = twin
    next_edge, phase, pickup, dropoff, _, _, _, _ = fleet
    legal_by_edge = graph[0]
    n_edges, m = len(k_hat), len(cavs)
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
    if need_empty and not fill_route_weights(t, beta, eq2, k_hat, u_prime, w_empty):
        return False
    if need_loaded:
        fill_route_weights(t, 0.0, eq2, k_hat, u_prime, w_loaded)
    cost = np.full((m, n_slots), np.inf)
    for loaded in range(2):  # one call site: the compiled code holds the scoring once
        if need_loaded if loaded else need_empty:
            slot_costs_to_targets(
                cavs,
                to_loaded if loaded else to_empty,
                w_loaded if loaded else w_empty,
                edge,
                graph,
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
def decision_costs(cavs, targets, t, plan, twin, edge, cost0, costb):
    """:meth:`Simulator.slot_costs` under β = 0 and β = ``auto_beta`` for the CAVs ``cavs``
    at a node, into ``cost0`` / ``costb`` (m, S), by :func:`slot_costs_to_targets`. Rows of a
    CAV without a target (-1) stay as they are (``inf``). False (nothing written) if the
    weights need Python."""
    beta, eq2, graph = plan
    _, _, _, k_hat, u_prime, _ = twin
    n_edges = len(k_hat)
    w0 = np.empty(n_edges)
    wb = np.empty(n_edges)
    if not fill_route_weights(t, beta, eq2, k_hat, u_prime, wb):
        return False
    fill_route_weights(t, 0.0, eq2, k_hat, u_prime, w0)
    for which in range(2):  # one call site: the compiled code holds the scoring once
        slot_costs_to_targets(
            cavs, targets, wb if which else w0, edge, graph, costb if which else cost0
        )
    return True
