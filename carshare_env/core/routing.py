"""Shortest paths on per-edge weights with ``scipy.sparse.csgraph``.

One reverse Dijkstra per distinct target gives every node's cost *to* that target; the next
hop of a vehicle at node ``u`` is then the legal exit ``e = (u, w)`` minimising
``weight[e] + cost(w → target)``. Many vehicles re-plan in one call.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse.csgraph import dijkstra

from carshare_env.core import jit, routing_kernels
from carshare_env.core.network import RoadNetwork
from carshare_env.core.traffic import exit_table


class Router:
    """Searches on ``net``; ``compiled`` (the simulator's engine, default: numba when this
    process has it) runs unbounded searches in :func:`routing_kernels.dijkstra`, bounded ones
    (``limit``) always in scipy."""

    def __init__(self, net: RoadNetwork, compiled: bool = jit.AVAILABLE) -> None:
        self.net = net
        self.compiled = bool(compiled and jit.AVAILABLE)
        csr, perm = net.reverse_csr()
        self._csr = csr.copy()
        self._perm = perm
        self._indptr, self._indices = csr.indptr.astype(np.int64), csr.indices.astype(np.int64)
        self.exits = exit_table(net)  # (N, S)
        # (E, S) legal exits after arriving along each edge (see legal_exits_at)
        every = np.arange(net.num_edges)
        self.legal_by_edge = self.legal_exits_at(net.edge_dst[every], every)
        # (E, S) head node of each of those exits (-1 padded)
        self.legal_heads_by_edge = np.where(
            self.legal_by_edge >= 0, net.edge_dst[self.legal_by_edge], -1
        )

    @property
    def reverse_graph(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The reversed graph the searches run on, in CSR form: index pointers (N + 1,),
        indices (nnz,) and the edge of each entry (nnz,), all int64."""
        return self._indptr, self._indices, self._perm

    def costs_to(
        self,
        targets: np.ndarray,
        weights: np.ndarray,
        limit: float = np.inf,
        need: list | None = None,
    ) -> np.ndarray:
        """(len(targets), N): cost [s] from every node to each target under ``weights`` (E,).

        ``need`` (one array of nodes per target) lets the search stop once those nodes'
        costs are final; other nodes may then be ``inf`` (as beyond ``limit``).
        """
        targets = np.atleast_1d(np.asarray(targets, dtype=np.int64))
        n = self.net.num_nodes
        if len(targets) and (targets.min() < 0 or targets.max() >= n):
            raise ValueError(
                f"route targets must be node indices in [0, {n}), got {targets.tolist()}"
            )
        if need is not None and any(len(x) and (np.min(x) < 0 or np.max(x) >= n) for x in need):
            raise ValueError(f"needed nodes must be node indices in [0, {n})")
        if self.compiled and limit == np.inf:
            out = np.empty((len(targets), self.net.num_nodes))
            weights = np.asarray(weights, dtype=np.float64)
            if need is None:
                ptr, flat = np.zeros(len(targets) + 1, np.int64), np.zeros(0, np.int64)
            else:
                sizes = [len(x) for x in need]
                ptr = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
                flat = (
                    np.concatenate(need).astype(np.int64) if sum(sizes) else np.zeros(0, np.int64)
                )
            routing_kernels.dijkstra(
                self._indptr,
                self._indices,
                self._perm,
                weights,
                targets,
                self.net.num_nodes,
                out,
                ptr,
                flat,
            )
            return out
        self._csr.data[:] = weights[self._perm]
        return np.atleast_2d(dijkstra(self._csr, directed=True, indices=targets, limit=limit))

    def legal_exits_at(self, nodes: np.ndarray, in_edges: np.ndarray) -> np.ndarray:
        """(m, S) exits of each node (slot order, -1 padded) without the U-turn back along
        ``in_edges``, unless it is the only exit (a dead end)."""
        ex = self.exits[nodes]
        valid = ex >= 0
        uturn = valid & (ex == self.net.reverse_edge[in_edges][:, None])
        only = valid.sum(1, keepdims=True) == 1
        return np.where(valid & (~uturn | only), ex, -1)

    def slot_costs_at(
        self,
        nodes: np.ndarray,
        in_edges: np.ndarray,
        targets: np.ndarray,
        weights: np.ndarray,
        dist: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Cost-to-target via each legal exit slot: (m, S) costs (inf where illegal) and exits."""
        targets = np.asarray(targets)
        uniq, row = np.unique(targets, return_inverse=True)
        if dist is None:
            dist = self.costs_to(uniq, weights)
        else:
            row = np.searchsorted(uniq, targets)
        ex = self.legal_exits_at(nodes, in_edges)
        safe = np.where(ex >= 0, ex, 0)
        cost = weights[safe] + dist[row[:, None], self.net.edge_dst[safe]]
        cost = np.where(ex >= 0, cost, np.inf)
        return cost, ex

    def next_hops(self, nodes, in_edges, targets, weights) -> np.ndarray:
        """(m,) the exit on a shortest path to each target (ties: lowest slot)."""
        cost, ex = self.slot_costs_at(np.asarray(nodes), np.asarray(in_edges), targets, weights)
        pick = np.argmin(cost, axis=1)
        return ex[np.arange(len(pick)), pick]
