"""The digital twin: RSU/CAV sensing, AoI, information gain, delay, misses, AoI edge sets."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from carshare_env.config import ConfigError, RSUConfig, SensingConfig
from carshare_env.core.network import from_networkx, planar_graph
from carshare_env.core.twin import DigitalTwin

V_MIN = 0.5
NODES = {
    "A": (0.0, 0.0),
    "B": (100.0, 0.0),
    "C": (200.0, 0.0),
    "D": (500.0, 0.0),
    "E": (900.0, 0.0),
}
NO_CAV_EDGE = np.zeros(0, dtype=np.int64)
NO_CAV_XY = np.zeros((0, 2))


def line_net(lanes_bc: int = 1):
    """A two-way line A-B-C-D-E on the x axis (A-B, B-C 100 m; C-D 300 m; D-E 400 m)."""
    g = nx.DiGraph(name="line")
    for n, (x, y) in NODES.items():
        g.add_node(n, x=x, y=y)
    for u, v in ("AB", "BC", "CD", "DE"):
        length = abs(NODES[u][0] - NODES[v][0])
        lanes = lanes_bc if (u, v) == ("B", "C") else 1
        g.add_edge(u, v, length=length, lanes=lanes)
        g.add_edge(v, u, length=length, lanes=lanes)
    return from_networkx(g)


def make_twin(net=None, **kw):
    net = net if net is not None else line_net()
    kw.setdefault("cav_radius_m", 0.0)
    return DigitalTwin(SensingConfig(**kw), net, V_MIN), net


def xy_on(net, e, frac=0.5):
    a, b = net.node_xy[net.edge_src[e]], net.node_xy[net.edge_dst[e]]
    return (a + frac * (b - a))[None, :]


def zeros(net):
    return np.zeros(net.num_edges, dtype=np.int64)


# ---------------------------------------------------------------------- RSU and aging


def test_rsu_edge_keeps_aoi_zero_when_sensed_every_tick():
    twin, net = make_twin(rsus=[RSUConfig(edges=[("A", "B")])])
    ab = net.edge_index("A", "B")
    assert twin.rsu_covered.sum() == 1 and twin.rsu_covered[ab]
    for t in range(1, 30):
        twin.sense(float(t), zeros(net), NO_CAV_EDGE, NO_CAV_XY)
        assert twin.aoi(float(t))[ab] == 0.0
        assert twin.u_prime[ab] == t


def test_rsu_range_covers_edges_near_its_node():
    twin, net = make_twin(rsus=[RSUConfig(node="A", range_m=10.0)])
    covered = {net.edge_label(e) for e in np.flatnonzero(twin.rsu_covered)}
    assert covered == {("A", "B"), ("B", "A")}


def test_unseen_edge_ages_linearly():
    twin, net = make_twin(rsus=[RSUConfig(edges=[("A", "B")])])
    de = net.edge_index("D", "E")
    for t in range(1, 40):
        twin.sense(float(t), zeros(net), NO_CAV_EDGE, NO_CAV_XY)
        assert twin.aoi(float(t))[de] == pytest.approx(t - 0.0)
    assert twin.k_hat[de] == 0.0


# ---------------------------------------------------------------------- CAV sensing


def test_cav_resets_aoi_and_copies_true_density():
    net = line_net(lanes_bc=2)
    twin, _ = make_twin(net)
    bc = net.edge_index("B", "C")
    counts = zeros(net)
    counts[bc] = 7
    twin.sense(25.0, counts, np.array([bc]), xy_on(net, bc))
    assert twin.aoi(25.0)[bc] == 0.0
    assert twin.k_hat[bc] == pytest.approx(7 / (100.0 * 2))
    # every other edge is untouched
    others = np.arange(net.num_edges) != bc
    assert (twin.aoi(25.0)[others] == 25.0).all()
    assert (twin.k_hat[others] == 0.0).all()


def test_cav_radius_sees_near_edges_only():
    net = line_net()
    ab = net.edge_index("A", "B")
    expected = {
        100.0: {("A", "B"), ("B", "A"), ("B", "C"), ("C", "B")},  # B-C starts 50 m away
        160.0: {
            ("A", "B"),
            ("B", "A"),
            ("B", "C"),
            ("C", "B"),
            ("C", "D"),
            ("D", "C"),
        },  # C-D 150 m
        40.0: {("A", "B"), ("B", "A")},
    }
    for radius, want in expected.items():
        twin, _ = make_twin(net, cav_radius_m=radius)
        twin.sense(10.0, zeros(net), np.array([ab]), xy_on(net, ab, 0.5))  # CAV at (50, 0)
        seen = {net.edge_label(e) for e in np.flatnonzero(twin.aoi(10.0) == 0.0)}
        assert seen == want, radius


def test_cav_just_outside_radius_does_not_see():
    net = line_net()
    cd = net.edge_index("C", "D")
    twin, _ = make_twin(net, cav_radius_m=49.0)
    # CAV at x = 250 on C->D: B-C is 50 m away, D-E 250 m away
    twin.sense(5.0, zeros(net), np.array([cd]), xy_on(net, cd, 50.0 / 300.0))
    seen = {net.edge_label(e) for e in np.flatnonzero(twin.aoi(5.0) == 0.0)}
    assert seen == {("C", "D"), ("D", "C")}


# ---------------------------------------------------------------------- information gain


def test_info_gain_is_the_aoi_reset():
    twin, net = make_twin()
    bc, de = net.edge_index("B", "C"), net.edge_index("D", "E")
    twin.sense(4.0, zeros(net), np.array([bc]), xy_on(net, bc))
    gain = twin.sense(
        10.0, zeros(net), np.array([bc, de]), np.vstack([xy_on(net, bc), xy_on(net, de)])
    )
    np.testing.assert_allclose(gain, [10.0 - 4.0, 10.0])
    # sensing again at once: nothing new
    gain = twin.sense(
        10.0, zeros(net), np.array([bc, de]), np.vstack([xy_on(net, bc), xy_on(net, de)])
    )
    np.testing.assert_allclose(gain, [0.0, 0.0])


def test_info_gain_sums_over_every_edge_seen():
    twin, net = make_twin(cav_radius_m=40.0)
    ab = net.edge_index("A", "B")
    gain = twin.sense(12.0, zeros(net), np.array([ab]), xy_on(net, ab))
    np.testing.assert_allclose(gain, [2 * 12.0])  # A->B and B->A


def test_info_gain_split_between_two_cavs_on_one_edge():
    twin, net = make_twin()
    bc = net.edge_index("B", "C")
    gain = twin.sense(
        10.0, zeros(net), np.array([bc, bc]), np.vstack([xy_on(net, bc, 0.2), xy_on(net, bc, 0.8)])
    )
    np.testing.assert_allclose(gain, [5.0, 5.0])
    assert twin.aoi(10.0)[bc] == 0.0


def test_info_gain_split_between_cav_and_rsu():
    twin, net = make_twin(rsus=[RSUConfig(edges=[("B", "C")])])
    bc = net.edge_index("B", "C")
    # first reading of both at t = 8: AoI 8, shared
    gain = twin.sense(8.0, zeros(net), np.array([bc]), xy_on(net, bc))
    np.testing.assert_allclose(gain, [4.0])
    # from now on the RSU keeps it fresh: the CAV gains nothing there
    gain = twin.sense(9.0, zeros(net), np.array([bc]), xy_on(net, bc))
    np.testing.assert_allclose(gain, [0.5])  # AoI 1 split with the RSU


def test_info_gain_split_with_overlapping_radii():
    twin, net = make_twin(cav_radius_m=60.0)
    ab, ba = net.edge_index("A", "B"), net.edge_index("B", "A")
    bc = net.edge_index("B", "C")
    # CAV 0 at (50,0) on A->B sees A->B, B->A (and B->C / C->B, 50 m away); CAV 1 at (150,0) on
    # B->C sees B->C, C->B, A->B, B->A (50 m). All four edges are shared.
    gain = twin.sense(
        6.0, zeros(net), np.array([ab, bc]), np.vstack([xy_on(net, ab), xy_on(net, bc)])
    )
    np.testing.assert_allclose(gain, [4 * 6.0 / 2, 4 * 6.0 / 2 + 2 * 6.0])
    assert twin.aoi(6.0)[[ab, ba]].max() == 0.0


# ---------------------------------------------------------------------- delay and misses


def test_delay_data_arrives_late_and_aoi_after_arrival_is_delay():
    d = 3.0
    twin, net = make_twin(delay_s=d)
    bc = net.edge_index("B", "C")
    counts = zeros(net)
    counts[bc] = 5
    twin.sense(10.0, counts, np.array([bc]), xy_on(net, bc))
    # not there yet
    assert twin.aoi(10.0)[bc] == 10.0 and twin.k_hat[bc] == 0.0
    far = np.array([net.edge_index("D", "E")])
    for t in (11.0, 12.0):
        twin.sense(t, zeros(net), far, xy_on(net, far[0]))
        assert twin.aoi(t)[bc] == t and twin.k_hat[bc] == 0.0
    twin.sense(13.0, zeros(net), far, xy_on(net, far[0]))
    assert twin.aoi(13.0)[bc] == pytest.approx(d)
    assert twin.k_hat[bc] == pytest.approx(5 / 100.0)
    assert twin.u_prime[bc] == 10.0


def test_delay_rsu_edge_settles_at_aoi_equal_to_delay():
    d = 4.0
    twin, net = make_twin(delay_s=d, rsus=[RSUConfig(edges=[("A", "B")])])
    ab = net.edge_index("A", "B")
    for t in range(1, 20):
        twin.sense(float(t), zeros(net), NO_CAV_EDGE, NO_CAV_XY)
        assert twin.aoi(float(t))[ab] == (t if t < d else d)


def test_delay_info_gain_counts_each_second_of_aoi_once():
    """A CAV that stays on an edge resets, per tick, only the age since the last observation,
    whether or not that observation has reached the cloud yet."""
    twin, net = make_twin(delay_s=5.0)
    bc = net.edge_index("B", "C")
    gains = [
        twin.sense(float(t), zeros(net), np.array([bc]), xy_on(net, bc))[0] for t in range(1, 21)
    ]
    assert gains[0] == pytest.approx(1.0)
    np.testing.assert_allclose(gains, 1.0)
    assert sum(gains) == pytest.approx(20.0)  # the same as without delay


def test_delay_info_gain_zero_on_rsu_edges_kept_fresh():
    twin, net = make_twin(delay_s=5.0, rsus=[RSUConfig(edges=[("B", "C")])])
    bc = net.edge_index("B", "C")
    for t in range(1, 10):
        twin.sense(float(t), zeros(net), NO_CAV_EDGE, NO_CAV_XY)
    gain = twin.sense(10.0, zeros(net), np.array([bc]), xy_on(net, bc))
    np.testing.assert_allclose(gain, [0.5])  # 1 s since the RSU's last reading, split with it


def test_reset_clears_in_flight_data():
    twin, net = make_twin(delay_s=5.0)
    bc = net.edge_index("B", "C")
    twin.sense(10.0, zeros(net), np.array([bc]), xy_on(net, bc))
    twin.reset(np.random.default_rng(0))
    twin.sense(20.0, zeros(net), NO_CAV_EDGE, NO_CAV_XY)
    assert twin.u_prime[bc] == 0.0
    gain = twin.sense(20.0, zeros(net), np.array([bc]), xy_on(net, bc))
    np.testing.assert_allclose(gain, [20.0])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_miss_prob_undercounts(seed):
    twin, net = make_twin(miss_prob=0.5, rsus=[RSUConfig(edges=[("D", "E")])])
    twin.reset(np.random.default_rng(seed))
    de = net.edge_index("D", "E")
    counts = zeros(net)
    counts[de] = 60
    twin.sense(1.0, counts, NO_CAV_EDGE, NO_CAV_XY)
    k_true = 60 / 400.0
    assert 0.0 < twin.k_hat[de] < k_true
    assert twin.k_hat[de] == pytest.approx(0.5 * k_true, abs=0.25 * k_true)


def test_miss_prob_zero_is_exact():
    twin, net = make_twin(miss_prob=0.0, rsus=[RSUConfig(edges=[("D", "E")])])
    de = net.edge_index("D", "E")
    counts = zeros(net)
    counts[de] = 60
    twin.sense(1.0, counts, NO_CAV_EDGE, NO_CAV_XY)
    assert twin.k_hat[de] == 60 / 400.0


# ---------------------------------------------------------------------- AoI edge sets


def test_aoi_edges_uncovered_excludes_rsu_edges():
    rsu = [RSUConfig(edges=[("A", "B"), ("B", "A")])]
    twin_all, net = make_twin(rsus=rsu, aoi_edges="all")
    twin_unc, _ = make_twin(net, rsus=rsu, aoi_edges="uncovered")
    for tw in (twin_all, twin_unc):
        for t in range(1, 11):
            tw.sense(float(t), zeros(net), NO_CAV_EDGE, NO_CAV_XY)
    e = net.num_edges
    assert twin_unc.mean_aoi(10.0) == pytest.approx(10.0)
    assert twin_all.mean_aoi(10.0) == pytest.approx(10.0 * (e - 2) / e)
    assert not twin_unc.aoi_mask[net.edge_index("A", "B")]


def test_aoi_edges_explicit_list():
    twin, net = make_twin(aoi_edges=[("C", "D"), ("D", "E")])
    cd = net.edge_index("C", "D")
    assert twin.aoi_mask.sum() == 2
    twin.sense(10.0, zeros(net), np.array([cd]), xy_on(net, cd))
    assert twin.mean_aoi(10.0) == pytest.approx((0.0 + 10.0) / 2)


def test_aoi_edges_bad_edge_raises_config_error():
    with pytest.raises(ConfigError, match=r"sensing\.aoi_edges") as info:
        make_twin(aoi_edges=[("A", "B"), ("A", "E")])
    assert "'A'" in str(info.value) and "'E'" in str(info.value)


def test_aoi_edges_uncovered_with_every_edge_covered_raises():
    with pytest.raises(ConfigError, match=r"sensing\.aoi_edges"):
        make_twin(rsus=[RSUConfig(node="C", range_m=1e4)], aoi_edges="uncovered")


def test_rsu_bad_edge_names_the_rsu():
    with pytest.raises(ConfigError, match=r"sensing\.rsus\[1\]"):
        make_twin(rsus=[RSUConfig(edges=[("A", "B")]), RSUConfig(name="bad", edges=[("A", "C")])])


# ---------------------------------------------------------------------- travel times


def test_twin_travel_times_follow_k_hat_and_eq2():
    twin, net = make_twin()
    bc = net.edge_index("B", "C")
    np.testing.assert_allclose(twin.t_dynamic(), net.t_free_s)  # k_hat = 0 at reset
    counts = zeros(net)
    counts[bc] = 12  # k = 0.12, k_max 0.15: v = v_free * 0.2
    twin.sense(0.0, counts, np.array([bc]), xy_on(net, bc))
    t_dyn = twin.t_dynamic()
    assert t_dyn[bc] == pytest.approx(100.0 / (net.speed_mps[bc] * 0.2))
    np.testing.assert_allclose(twin.t_weighted(0.0, 0.02), t_dyn)  # AoI 0
    w = twin.t_weighted(50.0, 0.02)
    assert w[bc] == pytest.approx((t_dyn[bc] - net.t_free_s[bc]) * np.exp(-1.0) + net.t_free_s[bc])
    np.testing.assert_allclose(twin.t_weighted(50.0, 0.0), t_dyn)


def test_twin_error_is_mean_absolute_density_error():
    twin, net = make_twin()
    k_true = np.linspace(0.0, 0.1, net.num_edges)
    assert twin.error(k_true) == pytest.approx(np.abs(k_true).mean())


# ---------------------------------------------------------------------- candidate table


@settings(deadline=None, max_examples=30)
@given(
    map_seed=st.integers(0, 1000),
    radius=st.sampled_from([0.0, 30.0, 150.0, 400.0]),
    seed=st.integers(0, 2**32 - 1),
)
def test_cav_sees_exactly_the_edges_within_radius(map_seed, radius, seed):
    """The precomputed candidate table loses no edge: sensing equals a brute-force distance test."""
    net = from_networkx(planar_graph(30, 800.0, 4, 1, 13.9, map_seed))
    twin = DigitalTwin(SensingConfig(cav_radius_m=radius), net, V_MIN)
    rng = np.random.default_rng(seed)
    c = 6
    edges = rng.integers(0, net.num_edges, c)
    frac = rng.uniform(0.0, 1.0, c)
    a, b = net.node_xy[net.edge_src[edges]], net.node_xy[net.edge_dst[edges]]
    xy = a + frac[:, None] * (b - a)
    for i in range(c):
        twin.reset(np.random.default_rng(0))
        twin.sense(10.0, zeros(net), edges[i : i + 1], xy[i : i + 1])
        seen = twin.aoi(10.0) == 0.0
        want = net.segment_distance(xy[i : i + 1])[0] <= radius
        want[edges[i]] = True
        # points exactly at the radius may round either way
        d = net.segment_distance(xy[i : i + 1])[0]
        borderline = np.abs(d - radius) < 1e-6
        assert (seen[~borderline] == want[~borderline]).all()
