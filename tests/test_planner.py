"""The planner on a hand-built state: a grid, a twin whose data the test sets, no simulator."""

from __future__ import annotations

import numpy as np
import pytest

from carshare_env.config import SensingConfig
from carshare_env.core import kernels
from carshare_env.core.fleet import IDLE, TO_DROPOFF, TO_PICKUP
from carshare_env.core.network import from_networkx, grid_graph
from carshare_env.core.planner import Planner
from carshare_env.core.routing import Router
from carshare_env.core.travel_time import aoi_weighted, t_dynamic
from carshare_env.core.twin import DigitalTwin

BETA, V_MIN, T = 0.05, 0.5, 40.0
ENGINES = [False, True] if kernels.AVAILABLE else [False]


def planner(compiled: bool = False, dt: float = 1.0, patrol: bool = False) -> Planner:
    """A 4 × 5 two-way grid; the twin saw random densities at random times before ``T``."""
    net = from_networkx(grid_graph(4, 5, 100.0, 1, 13.9, True))
    twin = DigitalTwin(SensingConfig(cav_radius_m=0.0), net, V_MIN, compiled=compiled)
    rng = np.random.default_rng(0)
    twin.k_hat[:] = rng.uniform(0.0, 0.8, net.num_edges) * net.k_max_vpm
    twin.u_prime[:] = rng.integers(0, int(T), net.num_edges)  # whole ticks of AoI
    router = Router(net, compiled=compiled)
    return Planner(
        net, router, twin, beta=BETA, dt=dt, span_s=100.0, patrol=patrol, compiled=compiled
    )


def test_route_weights_are_eq2_on_the_twin_and_cached_per_tick():
    p = planner()
    net, twin = p.net, p.twin
    want = aoi_weighted(
        t_dynamic(net.length_m, net.speed_mps, twin.k_hat, net.k_max_vpm, V_MIN),
        net.t_free_s,
        T - twin.u_prime,
        BETA,
    )
    w = p.route_weights(T, BETA)
    np.testing.assert_array_equal(w, want)
    assert p.route_weights(T, BETA) is w  # the same tick: the cached array
    twin.k_hat[:] = 0.0
    assert p.route_weights(T, BETA) is w  # a change within the tick is not seen ...
    p.clear()
    assert not np.array_equal(p.route_weights(T, BETA), w)  # ... until the cache is cleared
    assert p.route_weights(T + 1.0, BETA) is not p.route_weights(T, BETA)  # another tick


@pytest.mark.parametrize("compiled", ENGINES)
def test_autopilot_takes_the_next_hop_under_beta_when_empty_and_zero_when_loaded(compiled):
    p = planner(compiled)
    net, router = p.net, p.router
    rng = np.random.default_rng(1)
    edges = rng.integers(0, net.num_edges, 12)
    targets = rng.integers(0, net.num_nodes, 12)
    phase = np.where(np.arange(12) % 2, TO_DROPOFF, TO_PICKUP).astype(np.int8)
    hops, patrol_to = p.autopilot(T, edges, phase, targets, np.full(12, -1))
    for b, rows in ((BETA, phase == TO_PICKUP), (0.0, phase == TO_DROPOFF)):
        want = router.next_hops(
            net.edge_dst[edges[rows]], edges[rows], targets[rows], p.route_weights(T, b)
        )
        np.testing.assert_array_equal(hops[rows], want)
    assert (patrol_to == -1).all()  # nobody patrols


@pytest.mark.parametrize("compiled", ENGINES)
def test_decision_costs_are_the_slot_costs_under_both_betas(compiled):
    """The compiled one-call path and the numpy path give the slot costs, inf without a target."""
    p = planner(compiled)
    assert p.auto_beta == BETA  # dt = 1: the compiled decisions read the exp table
    rng = np.random.default_rng(2)
    edges = rng.integers(0, p.net.num_edges, 9)
    targets = rng.integers(0, p.net.num_nodes, 9)
    targets[4] = -1
    cost0, costb = p.decision_costs(T, edges, targets, n_slots=6)
    for got, b in ((cost0, 0.0), (costb, BETA)):
        want, _ = p.slot_costs(T, edges, np.maximum(targets, 0), b)
        np.testing.assert_array_equal(got[targets >= 0, : want.shape[1]], want[targets >= 0])
        assert np.isinf(got[4]).all() and np.isinf(got[:, want.shape[1] :]).all()


@pytest.mark.parametrize("compiled", ENGINES)
def test_cost_rows_are_read_only_for_one_target_or_many(compiled):
    """One array type whatever the number of targets: the compiled slot costs (numba types a
    read-only array apart from a writable one) then have one signature on every path, so a
    warm cache never compiles a second one for a path that happens to decide for one CAV."""
    from carshare_env.core import routing_kernels

    p = planner(compiled)
    rng = np.random.default_rng(2)
    for m in (1, 3):
        edges = rng.integers(0, p.net.num_edges, m)
        targets = rng.integers(0, p.net.num_nodes, m)
        assert not p.cost_rows(T, BETA, targets).flags.writeable
        cost, _ = p.slot_costs(T, edges, targets, BETA)
        assert cost.shape == (m, p.router.legal_by_edge.shape[1])
    if compiled:
        assert {sig[3].mutable for sig in routing_kernels.slot_costs_from_dist.signatures} == {
            False
        }


def test_the_exp_table_is_numpys_and_off_when_it_cannot_be_read():
    p = planner()
    n = np.arange(len(p.exp_table))
    np.testing.assert_array_equal(p.exp_table, np.exp(-BETA * (n * 1.0)))
    assert len(p.exp_table) == 100 + 2
    assert planner(dt=0.2).auto_beta == -1.0  # not a power of 2: the clock drifts off the table
    assert planner(patrol=True).auto_beta == -1.0  # patrol targets are chosen in Python


def test_patrol_targets_are_kept_until_reached_and_then_the_stalest_edge():
    p = planner(patrol=True)
    net, twin = p.net, p.twin
    stalest = 7
    twin.u_prime[:] = 30.0
    twin.u_prime[stalest] = 0.0
    edges = np.array([0, 1, 2])
    here = net.edge_dst[edges]
    kept = np.array([-1, here[1], int((here[2] + 1) % net.num_nodes)])
    got = p.patrol_targets(T, edges, kept)
    head = net.edge_dst[stalest]
    assert got[0] == head  # none yet: the stalest edge's head
    assert got[1] == head  # reached: a new one
    assert got[2] == kept[2]  # on its way: kept
    hops, patrol_to = p.autopilot(T, edges, np.full(3, IDLE, np.int8), np.full(3, -1), kept)
    np.testing.assert_array_equal(patrol_to, got)
    want = p.router.next_hops(here, edges, got, p.route_weights(T, BETA))
    np.testing.assert_array_equal(hops, want)
