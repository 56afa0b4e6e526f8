"""Road network: generators, slot order, GraphML loading, connectivity and validation errors."""

from __future__ import annotations

import math
import re
import warnings

import networkx as nx
import numpy as np
import pytest

from carshare_env.config import (
    ConfigError,
    EnvConfig,
    GridConfig,
    NetworkConfig,
    PlanarConfig,
    SensingConfig,
)
from carshare_env.core.graphml import load_graphml
from carshare_env.core.maps import build_network
from carshare_env.core.network import (
    CAMPUS_MAIN_MIDDLE,
    NetworkError,
    from_networkx,
)


def _quiet(cfg: NetworkConfig):
    """Build a network, failing on any warning (e.g. a silent reduction to the largest SCC)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return build_network(cfg)


def _strongly_connected(net) -> bool:
    return nx.is_strongly_connected(net.to_networkx())


def _haversine_m(lon1, lat1, lon2, lat2, r=6371008.8):
    p1, p2 = math.radians(lat1), math.radians(lat2)
    dp, dl = p2 - p1, math.radians(lon2 - lon1)
    a = math.sin(dp / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2 * r * math.asin(math.sqrt(a))


# ---------------------------------------------------------------------- grid


def test_grid_two_way_counts_degree_and_lengths():
    net = _quiet(NetworkConfig(source="grid", grid=GridConfig(rows=3, cols=4, block_m=80.0)))
    assert net.num_nodes == 12
    assert net.num_edges == 2 * (3 * 3 + 2 * 4) == 34
    assert net.out_degree().max() <= 4
    np.testing.assert_allclose(net.length_m, 80.0)


@pytest.mark.parametrize("rows, cols", [(2, 2), (3, 4), (4, 4), (5, 3), (6, 7)])
def test_grid_one_way_is_strongly_connected(rows, cols):
    net = _quiet(NetworkConfig(source="grid", grid=GridConfig(rows=rows, cols=cols, two_way=False)))
    assert net.num_nodes == rows * cols  # nothing dropped
    assert _strongly_connected(net)
    assert (net.reverse_edge == -1).any()  # really one-way streets
    assert net.out_degree().max() <= 4


# ---------------------------------------------------------------------- campus


def test_campus_size_connectivity_and_degree():
    net = _quiet(NetworkConfig())
    assert 25 <= net.num_nodes <= 40
    assert _strongly_connected(net)
    assert net.out_degree().max() <= EnvConfig().max_slots == 6


def test_campus_main_road_middle_is_out_of_sight_of_the_northern_alternative():
    net = _quiet(NetworkConfig())
    radius = SensingConfig().cav_radius_m
    assert radius == 150.0
    north_nodes = {"N1", "N2", "N3", "N4"}
    north = np.array(
        [
            e
            for e in range(net.num_edges)
            if set(net.edge_label(e)) & north_nodes
            or set(net.edge_label(e)) in ({"W22", "N1"}, {"N4", "E20"})
        ]
    )
    assert len(north) >= 10  # the chain W22-N1-..-N4-E20 both ways (plus the library spur)
    s = np.linspace(0.0, 1.0, 101)[:, None]
    for u, v in CAMPUS_MAIN_MIDDLE:
        e = net.edge_index(u, v)
        a, b = net.node_xy[net.edge_src[e]], net.node_xy[net.edge_dst[e]]
        pts = a + s * (b - a)
        assert net.segment_distance(pts, north).min() > radius, (u, v)


# ---------------------------------------------------------------------- slot order


@pytest.mark.parametrize(
    "cfg",
    [
        NetworkConfig(),
        NetworkConfig(source="grid", grid=GridConfig(rows=3, cols=4)),
        NetworkConfig(source="grid", grid=GridConfig(rows=4, cols=5, two_way=False)),
        NetworkConfig(source="planar", planar=PlanarConfig(n_nodes=30, map_seed=1)),
    ],
    ids=["campus", "grid", "grid_one_way", "planar"],
)
def test_exits_are_in_compass_order_and_slots_match(cfg):
    net = _quiet(cfg)
    for node in range(net.num_nodes):
        exits = net.exits(node)
        assert (net.edge_src[exits] == node).all()
        d = net.node_xy[net.edge_dst[exits]] - net.node_xy[node]
        bearing = np.mod(np.degrees(np.arctan2(d[:, 0], d[:, 1])), 360.0)
        assert np.all(np.diff(bearing) >= 0.0)
        np.testing.assert_array_equal(net.slot_of_edge[exits], np.arange(len(exits)))
    # every edge is an exit of exactly its source
    all_exits = np.concatenate([net.exits(n) for n in range(net.num_nodes)])
    assert sorted(all_exits) == list(range(net.num_edges))


def test_grid_exit_slots_are_north_east_south_west():
    net = _quiet(NetworkConfig(source="grid", grid=GridConfig(rows=3, cols=4)))
    node = net.node_index(5)  # row 1, column 1: neighbours 9 (north), 6, 1, 4 (west)
    heads = [net.node_ids[net.edge_dst[e]] for e in net.exits(node)]
    assert heads == [9, 6, 1, 4]


def test_reverse_edge_points_back():
    net = _quiet(NetworkConfig(source="grid", grid=GridConfig(rows=3, cols=4)))
    rev = net.reverse_edge
    assert (rev >= 0).all()
    np.testing.assert_array_equal(net.edge_src[rev], net.edge_dst)
    np.testing.assert_array_equal(net.edge_dst[rev], net.edge_src)
    np.testing.assert_array_equal(rev[rev], np.arange(net.num_edges))


def test_reverse_edge_is_minus_one_on_one_way_streets():
    net = _quiet(NetworkConfig(source="grid", grid=GridConfig(rows=4, cols=4, two_way=False)))
    pairs = set(zip(net.edge_src.tolist(), net.edge_dst.tolist(), strict=True))
    for e in np.flatnonzero(net.reverse_edge == -1):
        assert (net.edge_dst[e], net.edge_src[e]) not in pairs


# ---------------------------------------------------------------------- planar


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("max_degree", [4, 5])
def test_planar_degree_and_connectivity(seed, max_degree):
    pc = PlanarConfig(n_nodes=40, max_degree=max_degree, map_seed=seed)
    net = _quiet(NetworkConfig(source="planar", planar=pc))
    assert net.num_nodes == 40
    assert net.out_degree().max() <= max_degree
    assert _strongly_connected(net)


def test_planar_max_degree_below_four_is_rejected():
    # thinning keeps streets whose removal would disconnect the map, so only 4+ is guaranteed
    from carshare_env.config import ConfigError

    with pytest.raises(Exception, match="max_degree"):
        try:
            PlanarConfig(n_nodes=40, max_degree=2)
        except Exception as exc:  # pydantic's error, wrapped by build_config in real use
            raise ConfigError(str(exc)) from None


def test_planar_is_deterministic_per_map_seed():
    def build(seed):
        pc = PlanarConfig(n_nodes=30, map_seed=seed)
        return _quiet(NetworkConfig(source="planar", planar=pc))

    a, b, c = build(7), build(7), build(8)
    np.testing.assert_array_equal(a.node_xy, b.node_xy)
    np.testing.assert_array_equal(a.edge_src, b.edge_src)
    np.testing.assert_array_equal(a.edge_dst, b.edge_dst)
    np.testing.assert_array_equal(a.length_m, b.length_m)
    assert a.node_xy.shape == c.node_xy.shape and not np.allclose(a.node_xy, c.node_xy)


# ---------------------------------------------------------------------- GraphML


UTM33 = "+proj=utm +zone=33 +ellps=WGS84 +datum=WGS84 +units=m +no_defs"


def _osmnx_style_graph(crs: str | None = UTM33):
    """A MultiDiGraph as osmnx.save_graphml leaves it: every attribute a string."""
    g = nx.MultiDiGraph(created_with="OSMnx 1.9.0")
    if crs is not None:
        g.graph["crs"] = crs
    for n, (x, y) in {"1": (0, 0), "2": (100, 0), "3": (100, 120), "4": (0, 120)}.items():
        g.add_node(n, x=str(float(x)), y=str(float(y)), osmid=n)
    g.add_edge("1", "2", length="100.0", speed_kph="36", lanes="['2', '3']", oneway="False")
    g.add_edge("2", "1", length="100.0", maxspeed="30 mph", lanes="1")
    g.add_edge("2", "3", length="150.5", speed_kph="50", lanes="1")  # the longer parallel edge
    g.add_edge("2", "3", length="120.25", speed_kph="30", lanes="2")  # the shorter: kept
    g.add_edge("3", "2", length="120.25", maxspeed="['30', '50']")
    for u, v in (("3", "4"), ("4", "3"), ("4", "1"), ("1", "4")):
        g.add_edge(u, v, length="110.0", maxspeed="50;60")
    return g


def test_graphml_round_trip_osmnx_conventions(tmp_path):
    path = tmp_path / "tiny_town.graphml"
    nx.write_graphml(_osmnx_style_graph(), path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a UTM crs is metres: no projection warning
        net = load_graphml(path, default_lanes=3)
    assert net.name == "tiny_town"
    assert net.num_nodes == 4 and net.num_edges == 8
    np.testing.assert_allclose(net.node_xy[net.node_index("3")], [100.0, 120.0])

    def edge(u, v):
        e = net.edge_index(u, v)
        return net.length_m[e], net.speed_mps[e], net.lanes[e]

    assert edge("1", "2") == pytest.approx((100.0, 10.0, 2.0))
    assert edge("2", "1") == pytest.approx((100.0, 30 * 1.609344 / 3.6, 1.0))
    assert edge("2", "3") == pytest.approx((120.25, 30 / 3.6, 2.0))  # shorter parallel edge kept
    assert edge("3", "2") == pytest.approx((120.25, 30 / 3.6, 3.0))  # no lanes: default
    assert edge("3", "4") == pytest.approx((110.0, 50 / 3.6, 3.0))


def test_graphml_lonlat_is_projected_to_metres(tmp_path):
    lonlat = {
        "a": (13.4000, 52.5200),
        "b": (13.4030, 52.5200),
        "c": (13.4030, 52.5225),
        "d": (13.4000, 52.5225),
    }
    g = nx.MultiDiGraph(crs="epsg:4326")
    for n, (lon, lat) in lonlat.items():
        g.add_node(n, x=str(lon), y=str(lat))
    ring = ["a", "b", "c", "d", "a"]
    for u, v in zip(ring[:-1], ring[1:], strict=True):
        length = str(_haversine_m(*lonlat[u], *lonlat[v]))
        g.add_edge(u, v, length=length)
        g.add_edge(v, u, length=length)
    g.add_edge("a", "c", length=str(_haversine_m(*lonlat["a"], *lonlat["c"])))
    path = tmp_path / "berlin_block.graphml"
    nx.write_graphml(g, path)
    with pytest.warns(UserWarning, match="projected"):
        net = load_graphml(path)
    np.testing.assert_allclose(net.node_xy.mean(axis=0), 0.0, atol=1e-6)  # centred on the mean
    for e in range(net.num_edges):
        u, v = net.edge_label(e)
        planar = float(np.hypot(*(net.node_xy[net.edge_dst[e]] - net.node_xy[net.edge_src[e]])))
        assert planar == pytest.approx(_haversine_m(*lonlat[u], *lonlat[v]), rel=0.01)
    e = net.edge_index("a", "b")  # due east
    assert net.bearing_deg[e] == pytest.approx(90.0, abs=0.5)


def test_graphml_lonlat_without_crs_is_detected(tmp_path):
    g = _osmnx_style_graph(crs=None)
    for _, d in g.nodes(data=True):  # 100 m ~ 0.0009 deg
        d["x"], d["y"] = str(8.5 + float(d["x"]) / 1e5), str(47.3 + float(d["y"]) / 1e5)
    path = tmp_path / "zurich.graphml"
    nx.write_graphml(g, path)
    with pytest.warns(UserWarning, match="lon/lat"):
        net = load_graphml(path)
    expected = 120 / 1e5 * math.radians(1) * 6371008.8  # 0.0012 deg of latitude [m]
    assert np.ptp(net.node_xy[:, 1]) == pytest.approx(expected, rel=1e-6)


def test_graphml_small_metric_graph_without_crs_is_not_projected(tmp_path):
    g = _osmnx_style_graph(crs=None)
    for _, d in g.nodes(data=True):  # a 1 m x 1.2 m toy graph: coordinates fit a lon/lat box
        d["x"], d["y"] = str(float(d["x"]) / 100), str(float(d["y"]) / 100)
    for _, _, d in g.edges(data=True):
        d["length"] = str(float(d["length"]) / 100)
    path = tmp_path / "toy.graphml"
    nx.write_graphml(g, path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        net = load_graphml(path)
    np.testing.assert_allclose(net.node_xy[net.node_index("3")], [1.0, 1.2])


def test_graphml_unsupported_geographic_crs_raises(tmp_path):
    g = _osmnx_style_graph(crs="epsg:4269")  # NAD83 lon/lat
    for _, d in g.nodes(data=True):
        d["x"], d["y"] = str(-71.0 + float(d["x"]) / 1e5), str(42.3 + float(d["y"]) / 1e5)
    path = tmp_path / "boston.graphml"
    nx.write_graphml(g, path)
    with pytest.raises(NetworkError, match=r"crs 'epsg:4269' looks geographic"):
        load_graphml(path)


def test_build_network_reads_graphml(tmp_path):
    path = tmp_path / "via_config.graphml"
    nx.write_graphml(_osmnx_style_graph(), path)
    net = build_network(NetworkConfig(source="graphml", graphml_path=str(path)))
    assert net.name == "via_config" and net.num_edges == 8


def test_graphml_node_without_x_names_the_node(tmp_path):
    g = _osmnx_style_graph()
    del g.nodes["3"]["x"]
    path = tmp_path / "no_x.graphml"
    nx.write_graphml(g, path)
    with pytest.raises(NetworkError, match=r"node '3' has no 'x'"):
        load_graphml(path)


# ---------------------------------------------------------------------- from_networkx


def test_from_networkx_multidigraph_keeps_shortest_parallel_edge():
    g = nx.MultiDiGraph()
    g.add_node("a", x=0.0, y=0.0)
    g.add_node("b", x=40.0, y=0.0)
    g.add_edge("a", "b", length=55.0, speed_mps=5.0)
    g.add_edge("a", "b", length=42.0, speed_mps=7.0)
    g.add_edge("a", "b", length=60.0, speed_mps=9.0)
    g.add_edge("b", "a", length=42.0)
    net = from_networkx(g)
    assert net.num_edges == 2
    e = net.edge_index("a", "b")
    assert (net.length_m[e], net.speed_mps[e]) == (42.0, 7.0)


def _not_strongly_connected():
    g = nx.DiGraph(name="leaky")
    for i, n in enumerate("abcd"):
        g.add_node(n, x=100.0 * i, y=0.0)
    for u, v in (("a", "b"), ("b", "a"), ("b", "c"), ("c", "b"), ("c", "d")):  # d is a sink
        g.add_edge(u, v, length=100.0)
    return g


def test_disconnected_reduces_to_largest_scc_with_warning():
    with pytest.warns(UserWarning, match=r"not strongly connected.*3 of 4 nodes"):
        net = from_networkx(_not_strongly_connected(), disconnected="largest_scc")
    assert sorted(net.node_ids) == ["a", "b", "c"]
    assert net.num_edges == 4


def test_disconnected_error_raises():
    with pytest.raises(NetworkError, match=r"'leaky' is not strongly connected: 2 components"):
        from_networkx(_not_strongly_connected(), disconnected="error")


# ---------------------------------------------------------------------- validation errors


def _triangle() -> nx.DiGraph:
    g = nx.DiGraph(name="tri")
    for n, (x, y) in {"a": (0, 0), "b": (100, 0), "c": (50, 80)}.items():
        g.add_node(n, x=float(x), y=float(y))
    for u, v in (("a", "b"), ("b", "c"), ("c", "a")):
        g.add_edge(u, v, length=100.0, speed_mps=10.0)
        g.add_edge(v, u, length=100.0, speed_mps=10.0)
    return g


def _set_edge(key, value):
    def mutate(g):
        if value is None:
            del g.edges["a", "b"][key]
        else:
            g.edges["a", "b"][key] = value

    return mutate


def _set_node(node, key, value):
    def mutate(g):
        if value is None:
            del g.nodes[node][key]
        else:
            g.nodes[node][key] = value

    return mutate


def _star(g):
    g.add_node("hub", x=50.0, y=-50.0)
    g.add_node("d", x=50.0, y=-150.0)
    for n in "abcd":  # hub gets 4 exits, a/b/c 3, d 1
        g.add_edge("hub", n, length=60.0)
        g.add_edge(n, "hub", length=60.0)


@pytest.mark.parametrize(
    "mutate, kwargs, match",
    [
        (_set_edge("length", 0.0), {}, r"edge \('a', 'b'\) has length 0\.0; lengths must be > 0"),
        (_set_edge("length", -5.0), {}, r"edge \('a', 'b'\) has length -5\.0"),
        (_set_edge("length", None), {}, r"edge \('a', 'b'\) has no numeric 'length'"),
        (_set_edge("length", "long"), {}, r"edge \('a', 'b'\) has no numeric 'length'"),
        (_set_edge("speed_mps", 0.0), {}, r"edge \('a', 'b'\) has speed 0\.0 m/s"),
        (_set_node("b", "x", None), {}, r"node 'b' has no 'x' coordinate"),
        (_set_node("c", "y", "north"), {}, r"node 'c' has a non-numeric 'y': 'north'"),
        (lambda g: g.clear(), {}, r"has no nodes"),
        (lambda g: g.remove_edges_from(list(g.edges)), {}, r"network 'tri' has no edges"),
        (_star, {"max_out_degree": 3}, r"node 'hub' .*4 exits.*max_slots = 3"),
    ],
    ids=[
        "zero_length",
        "negative_length",
        "missing_length",
        "non_numeric_length",
        "zero_speed",
        "node_without_x",
        "non_numeric_y",
        "empty_graph",
        "no_edges",
        "too_many_exits",
    ],
)
def test_bad_graph_raises_a_clear_network_error(mutate, kwargs, match):
    g = _triangle()
    mutate(g)
    with pytest.raises(NetworkError, match=match):
        from_networkx(g, **kwargs)


def test_network_error_is_a_config_error():
    assert issubclass(NetworkError, ConfigError) and issubclass(NetworkError, ValueError)


def test_missing_graphml_file_raises(tmp_path):
    path = tmp_path / "nowhere.graphml"
    with pytest.raises(NetworkError, match=re.escape(str(path)) + ".*does not exist"):
        load_graphml(path)


@pytest.mark.parametrize(
    "content",
    [
        b'<?xml version="1.0"?><graphml xmlns="http://graphml.graphdrawing.org/xmlns">'
        b'<graph><node id="1"',
        b"\x00\x01\x02 not xml at all \xff",
        b"",
        b"<html><body>not a graph</body></html>",
        b'<graphml xmlns="http://graphml.graphdrawing.org/xmlns">'
        b'<key id="d0" for="node" attr.name="x" attr.type="double"/>'
        b'<graph edgedefault="directed"><node id="1"><data key="d0">abc</data></node></graph>'
        b"</graphml>",
    ],
    ids=["truncated", "binary", "empty", "not_graphml", "bad_typed_value"],
)
def test_corrupt_graphml_file_raises(tmp_path, content):
    path = tmp_path / "broken.graphml"
    path.write_bytes(content)
    with pytest.raises(NetworkError, match=re.escape(str(path)) + ".*not a valid GraphML file"):
        load_graphml(path)


def test_graphml_source_without_path_raises():
    with pytest.raises(NetworkError, match=r"network\.graphml_path is required"):
        build_network(NetworkConfig(source="graphml"))
