"""Mesoscopic background traffic: spillback, teleports, incidents, turns, volume, invariants."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from carshare_env.config import TrafficConfig
from carshare_env.core.network import from_networkx, grid_graph
from carshare_env.core.traffic import LEFT, RIGHT, STRAIGHT, Traffic, turn_class

NO_CAV = np.zeros(0, dtype=np.int64)
NO_MOVE = np.zeros(0, dtype=bool)


def line_net(labels="ABC", length=100.0, lanes=1):
    """A two-way street along the x axis: A - B - C - ..., each block ``length`` m."""
    g = nx.DiGraph(name="line")
    for i, n in enumerate(labels):
        g.add_node(n, x=i * length, y=0.0)
    for u, v in zip(labels, labels[1:], strict=False):
        g.add_edge(u, v, length=length, lanes=lanes)
        g.add_edge(v, u, length=length, lanes=lanes)
    return from_networkx(g)


def grid_net(rows=4, cols=4, block_m=100.0, two_way=True):
    return from_networkx(grid_graph(rows, cols, block_m, 1, 13.9, two_way))


def make_traffic(net, seed=0, **cfg):
    cfg.setdefault("warmup_s", 0.0)
    tr = Traffic(TrafficConfig(**cfg), net, 0)
    tr.reset(np.random.default_rng(seed))
    tr.apply_schedule(0.0)
    return tr


def tick(tr, t=None):
    if t is not None:
        tr.apply_schedule(t)
    tr.tick(NO_CAV, NO_MOVE)


def place(tr, spots):
    """Put background vehicles by hand: ``spots`` = [(edge, pos_m), ...]; all others leave."""
    veh = tr.veh
    assert len(spots) <= len(veh.edge)
    veh.active[:] = False
    for r, (e, pos) in enumerate(spots):
        veh.edge[r], veh.pos_m[r], veh.wait_s[r], veh.active[r] = e, pos, 0.0, True
    tr.counts = tr.count()


def check_invariants(tr, after_tick=True):
    net, veh = tr.net, tr.veh
    act = veh.active
    e = veh.edge[act]
    assert ((e >= 0) & (e < net.num_edges)).all()
    pos = veh.pos_m[act]
    assert (pos >= 0).all() and (pos <= net.length_m[e] + 1e-9).all()
    counts = tr.count()
    assert (counts <= tr.capacity).all(), np.flatnonzero(counts > tr.capacity)
    k = tr.density(counts)
    k_cap = np.maximum(net.k_max_vpm, 1.0 / (net.length_m * net.lanes))
    assert (k >= 0).all() and (k <= k_cap + 1e-12).all()
    if after_tick:  # ``tr.counts`` is refreshed by ``tick`` (not by ``apply_schedule``)
        np.testing.assert_array_equal(tr.counts, counts)


def transitions(tr, n_ticks):
    """Run ``n_ticks`` and collect every (old_edge, new_edge) change of a vehicle."""
    out = []
    for _ in range(n_ticks):
        before = tr.veh.edge.copy()
        active = tr.veh.active.copy()
        tick(tr)
        moved = np.flatnonzero(active & (tr.veh.edge != before))
        out.extend(zip(before[moved].tolist(), tr.veh.edge[moved].tolist(), strict=True))
    return out


# ---------------------------------------------------------------------- spillback and teleport


def _spillback_setup(max_wait_s):
    net = line_net("ABC")
    ab, bc = net.edge_index("A", "B"), net.edge_index("B", "C")
    assert net.capacity[bc] == 15
    tr = make_traffic(net, n_vehicles=16, v_min_mps=0.01, max_wait_s=max_wait_s)
    # B->C full (k = k_max: it crawls at v_min), one vehicle at the end of A->B
    place(tr, [(bc, 0.0)] * 15 + [(ab, 100.0)])
    return tr, net, ab, bc


def test_spillback_vehicle_waits_at_end_of_edge():
    tr, net, ab, bc = _spillback_setup(max_wait_s=1e5)
    for k in range(1, 21):
        tick(tr)
        assert tr.veh.edge[15] == ab
        assert tr.veh.pos_m[15] == net.length_m[ab]
        assert tr.veh.wait_s[15] == pytest.approx(k * 1.0)
        check_invariants(tr)
    assert tr.teleports == 0
    # the full edge crawls at v_min
    assert tr.speed_mps[bc] == pytest.approx(0.01)
    np.testing.assert_allclose(tr.veh.pos_m[:15], 20 * 0.01)


def test_spillback_vehicle_enters_once_space_frees():
    tr, net, ab, bc = _spillback_setup(max_wait_s=1e5)
    for _ in range(3):
        tick(tr)
    tr.veh.edge[0] = net.edge_index("C", "B")  # one leaves B->C
    tick(tr)
    assert tr.veh.edge[15] == bc
    assert tr.veh.wait_s[15] == 0.0
    assert 0.0 < tr.veh.pos_m[15] <= tr.speed_mps[ab] * 1.0 + 1e-9


def test_teleport_moves_a_vehicle_stuck_longer_than_max_wait():
    tr, net, ab, bc = _spillback_setup(max_wait_s=5.0)
    for _ in range(5):
        tick(tr)
    assert tr.veh.edge[15] == ab and tr.teleports == 0
    tick(tr)  # waited 6 s > 5 s
    assert tr.teleports == 1
    assert tr.veh.edge[15] not in (ab, bc)  # to an edge with free space, not its own
    assert tr.veh.pos_m[15] == 0.0 and tr.veh.wait_s[15] == 0.0
    check_invariants(tr)


def test_incident_jam_holds_stopped_vehicles_and_speed_recovers():
    net = line_net("ABC")
    bc = net.edge_index("B", "C")
    inc = {
        "edges": [["B", "C"]],
        "start_s": 10,
        "end_s": 20,
        "speed_factor": 0.5,
        "jam_fraction": 0.8,
    }
    tr = make_traffic(net, n_vehicles=0, incidents=[inc])
    v_free = net.speed_mps[bc]
    jam_speed = 0.5 * v_free * (1 - 12 / 15)  # 12 stopped of capacity 15
    for t in range(0, 30):
        tick(tr, float(t))
        if 10 <= t < 20:
            assert tr.count()[bc] == 12
            assert tr.speed_mps[bc] == pytest.approx(jam_speed)
            stalled = tr.veh.active & (tr.veh.edge == bc)
            assert np.allclose(np.sort(tr.veh.pos_m[stalled]), 100.0 * (np.arange(12) + 0.5) / 12)
        else:
            assert tr.count()[bc] == 0
            assert tr.speed_mps[bc] == pytest.approx(v_free)
        check_invariants(tr)


def test_incident_capacity_factor_lowers_capacity_while_active():
    net = line_net("ABC")
    bc = net.edge_index("B", "C")
    inc = {
        "edges": [["B", "C"]],
        "start_s": 5,
        "end_s": 8,
        "capacity_factor": 0.5,
        "speed_factor": 0.2,
    }
    tr = make_traffic(net, n_vehicles=0, incidents=[inc])
    assert tr.capacity[bc] == 15
    tr.apply_schedule(5.0)
    assert tr.capacity[bc] == 7 and tr.lanes_eff[bc] == 0.5
    tick(tr)
    assert tr.speed_mps[bc] == pytest.approx(0.2 * net.speed_mps[bc])
    tr.apply_schedule(8.0)
    assert tr.capacity[bc] == 15 and tr.lanes_eff[bc] == 1.0


def test_stuck_vehicle_behind_jam_is_teleported_and_jam_clears():
    net = line_net("ABC")
    ab, bc = net.edge_index("A", "B"), net.edge_index("B", "C")
    # jam_fraction 0.8 stops 12 of 15; three more fill the edge; a fourth queues on A->B
    inc = {
        "edges": [["B", "C"]],
        "start_s": 1,
        "end_s": 50,
        "jam_fraction": 0.8,
        "speed_factor": 0.01,
    }
    tr = make_traffic(net, n_vehicles=4, incidents=[inc], v_min_mps=0.01, max_wait_s=10.0)
    veh = tr.veh
    for r, (e, p) in enumerate([(bc, 0.0), (bc, 0.0), (bc, 0.0), (ab, 100.0)]):
        veh.edge[r], veh.pos_m[r], veh.wait_s[r] = e, p, 0.0
    tick(tr, 1.0)  # the incident starts: 12 stopped vehicles fill B->C
    assert tr.count()[bc] == 15 and veh.edge[3] == ab and veh.wait_s[3] == 1.0
    for t in range(2, 12):
        tick(tr, float(t))
        check_invariants(tr)
    assert tr.teleports == 1 and veh.edge[3] != ab
    for t in range(50, 60):
        tick(tr, float(t))
    assert tr.count()[bc] <= 4 and tr.speed_mps[bc] > 0.7 * net.speed_mps[bc]


# ---------------------------------------------------------------------- turns


def test_dead_end_turns_back():
    net = line_net("ABC")
    bc, cb = net.edge_index("B", "C"), net.edge_index("C", "B")
    tr = make_traffic(net, n_vehicles=1)
    place(tr, [(bc, 100.0)])
    tick(tr)
    assert tr.veh.edge[0] == cb


@pytest.mark.parametrize("seed", range(5))
def test_no_uturn_at_an_intersection(seed):
    net = line_net("ABC")
    ab, bc = net.edge_index("A", "B"), net.edge_index("B", "C")
    tr = make_traffic(net, seed=seed, n_vehicles=1)
    place(tr, [(ab, 100.0)])
    tick(tr)
    assert tr.veh.edge[0] == bc


def _assert_legal(net, moves):
    deg = net.out_degree()
    for old, new in moves:
        assert net.edge_src[new] == net.edge_dst[old]  # continuous path
        if new == net.reverse_edge[old]:
            assert deg[net.edge_dst[old]] == 1, (net.edge_label(old), net.edge_label(new))


def test_no_uturn_except_at_dead_ends_over_many_ticks():
    net = line_net("ABCDE")
    tr = make_traffic(net, n_vehicles=6, max_wait_s=1e5)
    moves = transitions(tr, 400)
    assert tr.teleports == 0
    _assert_legal(net, moves)
    uturns = [(o, n) for o, n in moves if n == net.reverse_edge[o]]
    assert uturns  # the dead ends A and E were reached and turned at
    assert {net.node_ids[net.edge_dst[o]] for o, _ in uturns} <= {"A", "E"}


def test_no_uturn_on_a_grid():
    net = grid_net(4, 4)
    tr = make_traffic(net, n_vehicles=30, max_wait_s=1e5)
    moves = transitions(tr, 200)
    assert len(moves) > 100 and tr.teleports == 0
    assert all(n != net.reverse_edge[o] for o, n in moves)  # a two-way grid has no dead end


@pytest.mark.parametrize(
    "kind, weights",
    [
        (STRAIGHT, {"straight": 1.0, "left": 0.0, "right": 0.0}),
        (LEFT, {"straight": 0.0, "left": 1.0, "right": 0.0}),
        (RIGHT, {"straight": 0.0, "left": 0.0, "right": 1.0}),
    ],
)
def test_turn_weights_pick_the_weighted_turn(kind, weights):
    net = grid_net(4, 4)
    tr = make_traffic(net, n_vehicles=20, turn_weights=weights, max_wait_s=1e5)
    moves = transitions(tr, 300)
    assert len(moves) > 100
    n_kind = 0
    for old, new in moves:
        succ = tr.turns.succ[old]
        legal = succ[tr.turns.legal[old]]
        classes = turn_class(np.full(len(legal), net.bearing_deg[old]), net.bearing_deg[legal])
        taken = turn_class(np.array([net.bearing_deg[old]]), np.array([net.bearing_deg[new]]))[0]
        if (classes == kind).any():
            assert taken == kind
            n_kind += 1
        # otherwise (a border with no such turn) any legal exit is fine
        assert new in legal
    assert n_kind > 50


def test_turn_class_convention():
    # bearings: 0 north, 90 east (clockwise)
    got = turn_class(
        np.array([0.0, 0.0, 0.0, 0.0, 350.0]), np.array([10.0, 90.0, 270.0, 180.0, 80.0])
    )
    np.testing.assert_array_equal(got, [STRAIGHT, RIGHT, LEFT, 3, RIGHT])


# ---------------------------------------------------------------------- volume


def n_background(tr):
    return int(tr.veh.active[tr._bg].sum())


def test_vehicles_are_conserved_between_schedule_changes():
    net = grid_net(3, 3)
    tr = make_traffic(net, n_vehicles=50, max_wait_s=3.0)
    for t in range(200):
        tick(tr, float(t))
        assert n_background(tr) == 50
    assert tr.veh.active.sum() == 50


def test_volume_steps_insert_and_remove_to_target():
    net = grid_net(3, 3)
    volume = [
        {"time_s": 0, "n_vehicles": 30},
        {"time_s": 50, "n_vehicles": 10},
        {"time_s": 100, "n_vehicles": 45},
    ]
    tr = make_traffic(net, n_vehicles=999, volume=volume)  # a step at t = 0 wins over n_vehicles
    for t in range(150):
        tick(tr, float(t))
        want = 30 if t < 50 else (10 if t < 100 else 45)
        assert n_background(tr) == want, t
        check_invariants(tr)


def test_volume_rise_as_an_incident_clears_uses_the_freed_space():
    net = line_net("ABC")  # 4 edges x 15 = 60
    bc = net.edge_index("B", "C")
    inc = {"edges": [["B", "C"]], "start_s": 0, "end_s": 10, "jam_fraction": 0.8}
    tr = make_traffic(
        net, n_vehicles=40, incidents=[inc], volume=[{"time_s": 10, "n_vehicles": 58}]
    )
    assert tr.count().sum() > 40  # some stopped vehicles on B->C
    for t in range(15):
        tick(tr, float(t))  # at t = 10 the queue leaves, then 18 more vehicles come
        check_invariants(tr)
    assert n_background(tr) == 58 and tr.veh.active.sum() == 58
    assert not tr.veh.active[tr._stalled].any()
    assert tr.count()[bc] <= 15


def test_volume_change_during_an_incident_keeps_the_queue():
    net = line_net("ABC")
    bc = net.edge_index("B", "C")
    inc = {"edges": [["B", "C"]], "start_s": 5, "end_s": 50, "jam_fraction": 0.8}
    tr = make_traffic(net, n_vehicles=0, incidents=[inc], volume=[{"time_s": 20, "n_vehicles": 30}])
    for t in range(25):
        tick(tr, float(t))
        assert tr.veh.active[tr._stalled].sum() == (
            12 if t >= 5 else 0
        )  # the queue was there first
        assert tr.count()[bc] <= 15
    assert n_background(tr) == 30


def test_too_many_vehicles_is_an_error():
    net = line_net("ABC")  # 4 edges x 15
    with pytest.raises(ValueError, match="cannot place 61 background vehicles"):
        make_traffic(net, n_vehicles=61)
    tr = make_traffic(net, n_vehicles=60)
    assert (tr.count() == tr.capacity).all()


# ---------------------------------------------------------------------- invariants


def test_capacity_and_density_bounds_after_many_ticks():
    net = grid_net(3, 3)
    total = int(net.capacity.sum())
    tr = make_traffic(net, n_vehicles=int(0.8 * total), max_wait_s=5.0)
    for _ in range(300):
        tick(tr)
        check_invariants(tr)
    assert tr.teleports > 0  # a dense grid does jam


def test_no_vehicle_leaves_the_graph_on_one_way_grid():
    net = grid_net(4, 3, two_way=False)
    tr = make_traffic(net, n_vehicles=40, dt_s=2.5, max_wait_s=4.0)
    for _ in range(200):
        tick(tr)
        check_invariants(tr)


@settings(deadline=None, max_examples=25)
@given(
    seed=st.integers(0, 2**32 - 1),
    rows=st.integers(2, 4),
    cols=st.integers(2, 4),
    block_m=st.sampled_from([5.0, 20.0, 100.0]),
    two_way=st.booleans(),
    fill=st.floats(0.0, 1.0),
    dt=st.floats(0.1, 10.0),
    max_wait_s=st.floats(0.5, 30.0),
)
def test_property_capacity_and_graph_invariants(
    seed, rows, cols, block_m, two_way, fill, dt, max_wait_s
):
    net = grid_net(rows, cols, block_m, two_way)
    n = int(fill * net.capacity.sum())
    tr = make_traffic(net, seed=seed, n_vehicles=n, dt_s=dt, max_wait_s=max_wait_s)
    check_invariants(tr, after_tick=False)
    for _ in range(40):
        tick(tr)
        check_invariants(tr)
    assert n_background(tr) == n


# ---------------------------------------------------------------------- schedule lookups, warm-up


@pytest.mark.parametrize(
    "breakpoints",
    [[0.0, 10.0, 25.0], [0.0, 10.0, 10.0, 25.0, np.inf, np.inf], [5.0], []],
    ids=["plain", "repeated-and-inf-padded", "one", "none"],
)
def test_schedule_segment_is_searchsorted_whatever_the_hint(breakpoints):
    sched = make_traffic(line_net()).schedule
    sched.static_breakpoints = bp = np.array(breakpoints, dtype=np.float64)
    times = [-1.0, 0.0, 4.0, 5.0, 9.999, 10.0, 17.0, 25.0, 1e9, np.inf, np.nan]
    for t in times:
        want = int(np.searchsorted(bp, t, side="right"))
        for hint in range(-2, len(bp) + 3):
            assert sched.segment(t, hint=hint) == want, (t, hint)


def test_schedule_phase_index_is_searchsorted():
    cfg = TrafficConfig(
        warmup_s=0.0,
        phases=[
            {"name": "a", "start_s": 0},
            {"name": "b", "start_s": 60},
            {"name": "c", "start_s": 90.5},
        ],
    )
    sched = Traffic(cfg, line_net(), 0).schedule
    for t in [0.0, 1.0, 59.999, 60, 60.0, 90.5, 91.0, 1e9, np.inf, -3.0]:
        want = int(np.searchsorted(sched.phase_starts, t, side="right") - 1) if t >= 0 else 0
        assert sched.phase_index(t) == want, t


@pytest.mark.parametrize("compiled", [False, True], ids=["numpy", "numba"])
def test_ticks_is_a_loop_of_tick(compiled):
    """``Traffic.ticks(n)`` (the warm-up, one compiled call) leaves what ``n`` ticks leave."""
    net = grid_net()
    runs = []
    for one_call in (True, False):
        tr = Traffic(TrafficConfig(warmup_s=0.0, n_vehicles=60), net, 0, compiled=compiled)
        tr.reset(np.random.default_rng(3))
        tr.apply_schedule(0.0)
        if one_call:
            tr.ticks(40, NO_CAV, NO_MOVE)
        else:
            for _ in range(40):
                tr.tick(NO_CAV, NO_MOVE)
        runs.append(tr)
    a, b = runs
    for name in ("edge", "pos_m", "wait_s", "active"):
        np.testing.assert_array_equal(getattr(a.veh, name), getattr(b.veh, name), err_msg=name)
    np.testing.assert_array_equal(a.counts, b.counts)
    np.testing.assert_array_equal(a.speed_mps, b.speed_mps)
    assert a.teleports == b.teleports
    assert a.rng.bit_generator.state == b.rng.bit_generator.state
