"""Shortest-path routing (scipy Dijkstra) against networkx on the same weights."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from carshare_env.core.network import from_networkx, grid_graph
from carshare_env.core.routing import Router


def grid(rows=4, cols=5, two_way=True):
    return from_networkx(grid_graph(rows, cols, 100.0, 1, 13.9, two_way))


def nx_graph(net, w):
    g = nx.DiGraph()
    g.add_nodes_from(range(net.num_nodes))
    for e in range(net.num_edges):
        g.add_edge(int(net.edge_src[e]), int(net.edge_dst[e]), weight=float(w[e]), index=e)
    return g


def legal_exits_nx(net, g, node, in_edge):
    """Exits of ``node`` without the U-turn back along ``in_edge`` unless it is the only one."""
    back = int(net.edge_src[in_edge])  # the U-turn leads back to where in_edge came from
    out = [g.edges[node, v]["index"] for v in g.successors(node)]
    if len(out) > 1:
        out = [g.edges[node, v]["index"] for v in g.successors(node) if v != back]
    return out


@pytest.mark.parametrize("two_way", [True, False])
@pytest.mark.parametrize("seed", range(3))
def test_costs_to_equals_networkx_from_every_node(seed, two_way):
    net = grid(4, 5, two_way)
    rng = np.random.default_rng(seed)
    w = rng.uniform(1.0, 50.0, net.num_edges)
    router = Router(net)
    g = nx_graph(net, w)
    targets = np.arange(net.num_nodes)
    dist = router.costs_to(targets, w)
    assert dist.shape == (net.num_nodes, net.num_nodes)
    for ti, target in enumerate(targets):
        want = nx.shortest_path_length(g, target=int(target), weight="weight")
        np.testing.assert_allclose(dist[ti], [want[n] for n in range(net.num_nodes)], rtol=1e-12)


def test_costs_to_single_target_is_2d():
    net = grid(3, 3)
    out = Router(net).costs_to(np.array([4]), net.t_free_s)
    assert out.shape == (1, net.num_nodes) and out[0, 4] == 0.0


def test_costs_to_reuses_its_matrix_with_new_weights():
    net = grid(3, 3)
    router = Router(net)
    a = router.costs_to(np.array([0]), np.ones(net.num_edges))
    b = router.costs_to(np.array([0]), np.full(net.num_edges, 2.0))
    np.testing.assert_allclose(b, 2 * a)
    # the network's own matrix keeps its free-flow weights
    csr, perm = net.reverse_csr()
    np.testing.assert_allclose(csr.data, net.t_free_s[perm])


@settings(deadline=None, max_examples=40)
@given(seed=st.integers(0, 2**32 - 1), two_way=st.booleans())
def test_next_hop_lies_on_a_shortest_path(seed, two_way):
    net = grid(4, 4, two_way)
    rng = np.random.default_rng(seed)
    w = rng.uniform(1.0, 30.0, net.num_edges)
    g = nx_graph(net, w)
    router = Router(net)
    m = 20
    in_edges = rng.integers(0, net.num_edges, m)
    nodes = net.edge_dst[in_edges]
    targets = rng.integers(0, net.num_nodes, m)
    hops = router.next_hops(nodes, in_edges, targets, w)
    for node, e_in, target, hop in zip(nodes, in_edges, targets, hops, strict=True):
        node, target = int(node), int(target)
        legal = legal_exits_nx(net, g, node, e_in)
        assert hop in legal
        assert net.edge_src[hop] == node
        if node == target:
            continue
        dist = nx.shortest_path_length(g, target=target, weight="weight")
        best_legal = min(w[e] + dist[int(net.edge_dst[e])] for e in legal)
        got = w[hop] + dist[int(net.edge_dst[hop])]
        assert got == pytest.approx(best_legal, rel=1e-12)
        # when networkx's shortest path does not start with the U-turn, the hop is optimal overall
        first = nx.shortest_path(g, node, target, weight="weight")[1]
        if g.edges[node, first]["index"] in legal:
            assert got == pytest.approx(dist[node], rel=1e-12)


def test_next_hop_ties_take_the_lowest_slot():
    net = grid(3, 3)
    router = Router(net)
    w = np.ones(net.num_edges)
    # from the corner 0 (coming from 1 -> 0) to the opposite corner 8: north and east tie
    e_in = net.edge_index(1, 0)
    hop = router.next_hops(np.array([0]), np.array([e_in]), np.array([8]), w)[0]
    # the U-turn 0 -> 1 is excluded, so the only other exit 0 -> 3 (north) is taken
    assert net.edge_label(hop) == (0, 3)
    e_in = net.edge_index(3, 4)  # arriving at the centre eastbound
    hop = router.next_hops(np.array([4]), np.array([e_in]), np.array([8]), w)[0]
    # 4 -> 5 (east, slot 1) and 4 -> 7 (north, slot 0) both cost 2: the lowest slot wins
    assert net.edge_label(hop) == (4, 7)
    assert net.slot_of_edge[hop] == 0


def test_uturn_is_excluded_except_at_dead_end():
    g = nx.DiGraph()
    for n, x in zip("ABCD", (0.0, 100.0, 200.0, 300.0), strict=True):
        g.add_node(n, x=x, y=0.0)
    g.add_node("E", x=100.0, y=100.0)
    for u, v in ("AB", "BC", "CD", "BE"):
        g.add_edge(u, v, length=100.0)
        g.add_edge(v, u, length=100.0)
    net = from_networkx(g)
    router = Router(net)
    ab, ba, cd = net.edge_index("A", "B"), net.edge_index("B", "A"), net.edge_index("C", "D")
    # at B, coming from A: B->C and B->E, never B->A
    ex = router.legal_exits_at(np.array([net.node_index("B")]), np.array([ab]))[0]
    assert {net.edge_label(e) for e in ex[ex >= 0]} == {("B", "C"), ("B", "E")}
    # at the dead end D, the U-turn is the only way
    ex = router.legal_exits_at(np.array([net.node_index("D")]), np.array([cd]))[0]
    assert [net.edge_label(e) for e in ex[ex >= 0]] == [("D", "C")]
    # back to A the U-turn would be shortest, but it is not legal at B: the router leaves B
    # another way. (Its costs ban the U-turn at the first hop only: via C it prices C->B->A at
    # 3, though C->B is itself a U-turn there; via the dead end E it is truly 3.)
    w = np.ones(net.num_edges)
    hop = router.next_hops(
        np.array([net.node_index("B")]), np.array([ab]), np.array([net.node_index("A")]), w
    )[0]
    assert hop != ba
    assert net.edge_label(hop) in {("B", "C"), ("B", "E")}


def test_legal_exits_shape_and_padding():
    net = grid(3, 3)
    router = Router(net)
    nodes = net.edge_dst[np.arange(net.num_edges)]
    ex = router.legal_exits_at(nodes, np.arange(net.num_edges))
    assert ex.shape == (net.num_edges, net.out_degree().max())
    for e, row in enumerate(ex):
        legal = row[row >= 0]
        assert len(legal) == net.out_degree()[nodes[e]] - (net.reverse_edge[e] >= 0)
        assert (net.edge_src[legal] == nodes[e]).all()
        assert net.reverse_edge[e] not in legal
