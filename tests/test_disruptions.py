"""Disruptions drawn per episode (config ``disruptions``): incidents, volume surges, RSU outages."""

from __future__ import annotations

import pickle
import warnings

import networkx as nx
import numpy as np
import pytest
from conftest import random_masked_actions

import carshare_env
from carshare_env.config import ConfigError, load_config
from carshare_env.core.disruptions import demand_edge_usage
from carshare_env.core.simulator import SUBSYSTEMS, Simulator

ALL = {
    "incidents": {"count": [1, 3]},
    "surges": {"count": [1, 2]},
    "rsu_outages": {"count": [1, 2]},
}


def campus(**drawn) -> Simulator:
    return Simulator(load_config("paper_campus", {"disruptions": drawn or ALL}))


def drawn_arrays(sim: Simulator) -> dict:
    d = sim.disruptions
    return {
        k: getattr(d, k).copy() for k in d.state_fields if isinstance(getattr(d, k), np.ndarray)
    }


# ---------------------------------------------------------------------- config


@pytest.mark.parametrize(
    ("over", "message"),
    [
        ({"incidents": {"count": [3, 1]}}, "low end is above the high end"),
        ({"incidents": {"count": [1, 2], "typo": 1}}, "unknown key 'disruptions.incidents.typo'"),
        ({"incidents": {"count": [1, 2], "jam_fraction": [0.5, 1.0]}}, "jam_fraction"),
        (
            {"incidents": {"count": [1, 2], "phase": "rush_hour"}},
            "'rush_hour' is not a traffic phase",
        ),
        ({"rsu_outages": {"count": [1, 4]}}, "there are 3 RSUs"),
        ({"surges": {"count": [1, 1], "duration_s": [0, 10]}}, "duration_s"),
    ],
)
def test_config_rejects_bad_ranges_and_names(over, message):
    with pytest.raises(ConfigError, match=message):
        load_config("paper_campus", {"disruptions": over})


@pytest.mark.parametrize(
    ("over", "message"),
    [
        # the case: every incident squeezed into the window's last tick
        (
            {
                "horizon_s": 900,
                "disruptions": {"incidents": {"count": [1, 3], "start_s": [1e6, 2e6]}},
            },
            r"disruptions.incidents.start_s = \[1e\+06, 2e\+06\] s .* below 600 s, the length of"
            r" the window of phase 'congestion', \[300, 900\) s \(600 s long; horizon_s = 900\)",
        ),
        (
            {"disruptions": {"surges": {"count": [1, 1], "phase": None, "start_s": [0, 1500]}}},
            r"disruptions.surges.start_s = \[0, 1500\] s .* below 1500 s, the length of the whole"
            r" episode",
        ),
        (
            {"disruptions": {"rsu_outages": {"count": [1, 1], "start_s": [500, 550]}}},
            r"disruptions.rsu_outages.start_s = \[500, 550\] s with duration_s = \[120, 300\] s:"
            r" .* \(620 s\) runs past the end of the window of phase 'congestion', \[300, 900\)",
        ),
        (
            {"disruptions": {"incidents": {"count": [1, 1], "duration_s": [700, 800]}}},
            r"disruptions.incidents.duration_s = \[700, 800\] s: even the shortest is longer than"
            r" the window of phase 'congestion', \[300, 900\) s",
        ),
        (
            {"horizon_s": 240, "disruptions": {"incidents": {"count": [1, 3]}}},
            r"disruptions.incidents.phase 'congestion' starts at 300 s, at or after the episode's"
            r" end \(horizon_s = 240\): none of disruptions.incidents.count = \[1, 3\]",
        ),
        (
            {"disruptions": {"surges": {"count": [1, 1], "phase": "rush_hour"}}},
            "disruptions.surges.phase 'rush_hour' is not a traffic phase",
        ),
        (
            {"disruptions": {"rsu_outages": {"count": [0, 1], "phase": "rush_hour"}}},
            "disruptions.rsu_outages.phase 'rush_hour' is not a traffic phase",
        ),
        (
            {"disruptions": {"surges": {"count": [1, 1], "respawn_s": 0.5}}},
            r"disruptions.surges.respawn_s = 0.5 s is shorter than a tick \(traffic.dt_s = 1 s\)",
        ),
    ],
)
def test_windows_that_cannot_fit_the_horizon_or_phase_are_refused(over, message):
    with pytest.raises(ConfigError, match=message) as err:
        load_config("paper_campus", over)
    assert len(str(err.value).splitlines()) == 2  # the header and one line


def test_windows_that_fit_are_accepted():
    """A start inside the window whose event runs past the horizon is fine (the episode ends
    first), and so is the longest duration above the window: it is cut at the window's end."""
    load_config(
        "paper_campus",
        {
            "horizon_s": 60,
            "disruptions": {"incidents": {"count": [1, 1], "phase": None, "start_s": [20, 20]}},
        },
    )
    load_config(
        "paper_campus", {"disruptions": {"surges": {"count": [1, 1], "duration_s": [100, 900]}}}
    )
    load_config(  # a kind drawing nothing needs no window
        "paper_campus", {"horizon_s": 240, "disruptions": {"surges": {"start_s": [1e6, 2e6]}}}
    )


def test_surges_need_the_mesoscopic_backend():
    with pytest.raises(ConfigError, match="meso"):
        load_config(
            "paper_campus",
            {"traffic": {"backend": "micro"}, "disruptions": {"surges": {"count": [1, 1]}}},
        )


# ---------------------------------------------------------------------- seeding


def test_existing_draws_are_untouched():
    """The disruptions' generator is an extra SeedSequence child appended after the others:
    the subsystems' generators are those of spawn(4), so their draws are what they were."""
    five, four = np.random.SeedSequence(7).spawn(5), np.random.SeedSequence(7).spawn(4)
    assert [c.spawn_key for c in five[:4]] == [c.spawn_key for c in four]
    plain, drawn = Simulator(load_config("paper_campus")), campus()
    plain.reset(7)
    drawn.reset(7)  # nothing drawn is active before the congestion phase
    for name in SUBSYSTEMS:
        assert plain.rngs[name].bit_generator.state == drawn.rngs[name].bit_generator.state, name
    c = plain.n_cavs + plain.traffic.schedule.max_vehicles
    np.testing.assert_array_equal(plain.traffic.veh.edge[:c], drawn.traffic.veh.edge[:c])
    np.testing.assert_array_equal(plain.traffic.veh.pos_m[:c], drawn.traffic.veh.pos_m[:c])
    assert plain.disruptions_table() == [] and plain.traffic.schedule.drawn is None


def test_draws_repeat_per_seed_and_differ_across_seeds():
    a, b = campus(), campus()
    a.reset(11)
    b.reset(3)
    b.reset(11)
    assert a.disruptions_table() == b.disruptions_table() and a.disruptions_table()
    for k, v in drawn_arrays(a).items():
        np.testing.assert_array_equal(v, getattr(b.disruptions, k), err_msg=k)
    tables = set()
    for seed in range(6):
        a.reset(seed)
        tables.add(repr(a.disruptions_table()))
    assert len(tables) == 6


def test_each_kind_has_its_own_generator():
    """Turning surges and outages on leaves a seed's incidents as they were."""
    only, every = campus(incidents={"count": [1, 3]}), campus()
    only.reset(4)
    every.reset(4)
    pick = [r for r in every.disruptions_table() if r["kind"] == "incident"]
    assert only.disruptions_table() == pick


def test_every_policy_meets_the_same_disruptions():
    tables = []
    for beta in (0.0, 0.05):
        sim = Simulator(
            load_config("paper_campus", {"routing": {"beta": beta}, "disruptions": ALL})
        )
        sim.reset(2)
        first = sim.disruptions_table()
        sim.run(700.0)
        assert sim.disruptions_table() == first  # drawn once, at reset
        tables.append(first)
    assert tables[0] == tables[1]


# ---------------------------------------------------------------------- what is drawn


def test_draws_stay_inside_their_ranges_and_phase_window():
    over = {
        "incidents": {
            "count": [2, 4],
            "edges": [2, 3],
            "duration_s": [60, 200],
            "jam_fraction": [0.5, 0.7],
            "speed_factor": [0.5, 0.9],
            "capacity_factor": [0.6, 0.8],
        },
        "surges": {
            "count": [1, 2],
            "vehicles": [5, 9],
            "radius_m": [100, 150],
            "phase": "post_congestion",
        },
        "rsu_outages": {"count": [2, 3], "phase": None, "duration_s": [30, 60]},
    }
    sim = campus(**over)
    net = sim.net
    for seed in range(25):
        sim.reset(seed)
        d = sim.disruptions
        assert 2 <= d.n_incidents <= 4 and 1 <= d.n_surges <= 2 and 2 <= d.n_outages <= 3
        for start, end, edges, sf, cf, jam in d.incidents():
            assert 300 <= start < end <= 900 and end - start <= 200
            assert 0.5 <= jam <= 0.7 and 0.5 <= sf <= 0.9 and 0.6 <= cf <= 0.8
            assert 1 <= len(edges) <= 6 and len(set(edges.tolist())) == len(edges)
        for j in range(d.n_surges):
            assert 900 <= d.surge_start_s[j] < d.surge_end_s[j] <= 1500
            assert 5 <= d.surge_vehicles[j] <= 9 and 100 <= d.surge_radius_m[j] <= 150
            assert d.surge_area[j].any()
        rsus = d.outage_rsu[: d.n_outages]
        assert len(set(rsus.tolist())) == len(rsus)  # a different RSU each
        assert (d.outage_start_s[: d.n_outages] >= 0).all() and (
            d.outage_end_s[: d.n_outages] <= 1500
        ).all()
        # sized for the maxima, whatever this seed drew
        assert (
            d.inc_edges.shape == (4, 6)
            and d.surge_area.shape == (2, net.num_edges)
            and d.outage_rsu.shape == (3,)
        )


def test_an_incident_is_a_connected_stretch():
    sim = campus(incidents={"count": [3, 3], "edges": [3, 3], "both_directions": 0.0})
    net = sim.net
    for seed in range(10):
        sim.reset(seed)
        for *_, edges, _sf, _cf, _jam in sim.disruptions.incidents():
            assert (net.edge_dst[edges[:-1]] == net.edge_src[edges[1:]]).all()


def test_both_directions_adds_the_opposite_edges():
    sim = campus(incidents={"count": [2, 2], "edges": [2, 2], "both_directions": 1.0})
    net = sim.net
    sim.reset(0)
    for *_, edges, _sf, _cf, _jam in sim.disruptions.incidents():
        assert set(net.reverse_edge[edges].tolist()) <= set(edges.tolist())


def test_demand_placement_follows_the_fleets_paths():
    """On the campus the fleet drives west <-> east: demand-weighted incidents start only on
    edges that some free-flow fastest path between pickups and drop-offs uses."""
    sim = campus(incidents={"count": [3, 3], "edges": [1, 1], "both_directions": 0.0})
    used = sim.disruptions.edge_weight > 0
    assert 0 < used.sum() < sim.net.num_edges
    uniform = campus(
        incidents={"count": [3, 3], "edges": [1, 1], "both_directions": 0.0, "placement": "uniform"}
    )
    hit_unused = False
    for seed in range(30):
        sim.reset(seed)
        uniform.reset(seed)
        assert used[[e[0] for *_, e, _a, _b, _c in sim.disruptions.incidents()]].all()
        hit_unused |= not used[
            [e[0] for *_, e, _a, _b, _c in uniform.disruptions.incidents()]
        ].all()
    assert hit_unused


def test_demand_usage_counts_the_fastest_paths():
    """A chain a -> b -> c with a slow shortcut a -> c: paths a -> c go by b."""
    from carshare_env.core.network import from_networkx

    g = nx.DiGraph()
    for n, x in (("a", 0.0), ("b", 100.0), ("c", 200.0)):
        g.add_node(n, x=x, y=0.0)
    g.add_edge("a", "b", length=100.0, speed_mps=10.0)
    g.add_edge("b", "c", length=100.0, speed_mps=10.0)
    g.add_edge("a", "c", length=200.0, speed_mps=5.0)
    g.add_edge("c", "a", length=200.0, speed_mps=10.0)
    net = from_networkx(g)
    use = demand_edge_usage(
        net,
        np.array([net.node_index("a")]),
        np.ones(1),
        np.array([net.node_index("c")]),
        np.ones(1),
    )
    assert use[net.edge_index("a", "b")] == use[net.edge_index("b", "c")] == 1.0
    assert use[net.edge_index("a", "c")] == 0.0 and use[net.edge_index("c", "a")] == 0.0


# ---------------------------------------------------------------------- effects


def _first(sim: Simulator, kind: str) -> dict:
    return next(r for r in sim.disruptions_table() if r["kind"] == kind)


def test_drawn_incident_holds_a_queue_sensors_see():
    """Default severities are standing queues: the density on the stretch rises to about the
    jam fraction of k_max, which is what the twin measures."""
    sim = campus(incidents={"count": [1, 1], "edges": [2, 2]})
    sim.reset(1)
    inc = _first(sim, "incident")
    edges = np.array([sim.net.edge_index(u, v) for u, v in inc["edges"]])
    sim.run(inc["start_s"] + 1)
    k = sim.traffic.density()[edges] / sim.net.k_max_vpm[edges]
    assert (k >= inc["jam_fraction"] - 0.2).all()
    # a CAV on the first edge measures it
    e0 = edges[:1]
    xy = sim.net.node_xy[sim.net.edge_src[e0]]
    sim.twin.sense(sim.t, sim.sensor_counts(), e0, xy)
    assert sim.twin.k_hat[e0[0]] == sim.traffic.density()[e0[0]]
    assert sim.twin.k_hat[e0[0]] / sim.net.k_max_vpm[e0[0]] >= inc["jam_fraction"] - 0.2
    sim.run(inc["end_s"] + 1)
    assert not sim.traffic.veh.active[sim.traffic._stalled].any()


def test_a_speed_drop_alone_is_invisible_to_the_twin():
    """Without traffic, a speed factor changes no count: every sensor reads what it would read
    without the incident (so the README's defaults use jam_fraction, which sensors count)."""
    over = {
        "incidents": {
            "count": [2, 2],
            "jam_fraction": [0.0, 0.0],
            "speed_factor": [0.2, 0.2],
            "phase": None,
            "start_s": [0, 0],
            "duration_s": [900, 900],
        }
    }
    k_hat = []
    for drawn in ({}, over):
        sim = Simulator(
            load_config(
                "paper_campus",
                {
                    "traffic": {"n_vehicles": 0, "volume": [], "incidents": []},
                    "fleet": {"n_cavs": 1},
                    "horizon_s": 900,
                    "disruptions": drawn,
                },
            )
        )
        sim.reset(0)
        sim.run(60.0)
        k_hat.append(sim.twin.k_hat.copy())
        if drawn:
            slow = sim.traffic.speed_factor < 1
            assert slow.sum() >= 2  # the incident is there ...
            counts = sim.sensor_counts()
            assert (
                counts[slow & (np.arange(len(counts)) != sim.cav_edge[0])].sum() == 0
            )  # ... sensors count nothing on it
    # ... and the twin holds one car (the CAV) at most, with or without the incident
    assert np.count_nonzero(k_hat[0]) <= 1 and np.count_nonzero(k_hat[1]) <= 1


def test_surge_adds_vehicles_in_its_area_and_removes_them_at_its_end():
    sim = campus(surges={"count": [1, 1], "vehicles": [30, 30]})
    sim.reset(0)
    s = _first(sim, "surge")
    tr = sim.traffic
    rows = tr._surge_rows
    sim.run(s["start_s"] - 1)
    assert not tr.veh.active[rows].any()
    sim.run(s["start_s"] + 1)
    on = rows[tr.veh.active[rows]]
    assert 0 < len(on) <= 30
    area = sim.disruptions.surge_area[0]
    assert (
        area[tr.veh.edge[on]].mean() > 0.8
    )  # a second after the start, nearly all still in the area
    sim.run(s["end_s"] + 1)
    assert not tr.veh.active[rows].any()


def test_rsu_outage_uncovers_the_rsus_edges():
    """While an RSU is out: its edges lose the RSU flag (observation slot feature 4), age, join
    the 'uncovered' AoI edge set, and the twin's sensing skips them; all of it ends with it."""
    cfg = load_config(
        "paper_campus",
        {
            "sensing": {"aoi_edges": "uncovered"},
            "disruptions": {
                "rsu_outages": {
                    "count": [1, 1],
                    "phase": None,
                    "start_s": [100, 100],
                    "duration_s": [200, 200],
                }
            },
        },
    )
    env = carshare_env.parallel_env(config=cfg)
    env.reset(seed=0)
    sim, twin = env.sim, env.sim.twin
    out = sim.disruptions.outage_rsu[0]
    mine = twin.rsu_table[out] & ~twin.rsu_table[np.arange(len(twin.rsu_table)) != out].any(0)
    assert mine.any() and twin.rsu_covered[mine].all() and not twin.aoi_mask[mine].any()
    sim.run(250.0)
    assert twin.rsus_down[out] and not twin.rsu_covered[mine].any()
    assert twin.aoi_mask[mine].all() and np.isin(np.flatnonzero(mine), twin._aoi_edges).all()
    assert (twin.aoi(sim.t)[mine] > 0).any()  # nobody refreshes them every tick any more
    sim.run(301.0)
    assert (
        not twin.rsus_down.any() and twin.rsu_covered[mine].all() and not twin.aoi_mask[mine].any()
    )
    assert (twin.aoi(sim.t)[mine] == 0).all()


def test_rsu_outage_makes_its_edges_patrol_targets():
    cfg = load_config(
        "campus_on_demand",
        {
            "demand": {"idle_policy": "aoi_patrol"},
            "disruptions": {
                "rsu_outages": {
                    "count": [1, 1],
                    "phase": None,
                    "start_s": [0, 0],
                    "duration_s": [900, 900],
                }
            },
        },
    )
    sim = Simulator(cfg)
    sim.reset(0)
    out = sim.disruptions.outage_rsu[0]
    edges = np.flatnonzero(sim.twin.rsu_table[out])
    sim.twin.u_prime[:] = 10.0
    sim.twin.u_prime[edges[0]] = 0.0  # the stalest edge is one of the out RSU's
    sim.t = 20.0
    idle = np.array([0])
    target = sim.planner.patrol_targets(sim.t, sim.cav_edge[idle], np.full(1, -1))[0]
    assert target == sim.net.edge_dst[edges[0]]


def test_rsu_flag_in_observations_follows_outages():
    cfg = load_config(
        "paper_campus",
        {
            "observation": {"mode": "graph"},
            "disruptions": {
                "rsu_outages": {
                    "count": [3, 3],
                    "phase": None,
                    "start_s": [50, 50],
                    "duration_s": [100, 100],
                }
            },
        },
    )
    env = carshare_env.parallel_env(config=cfg)
    obs, _ = env.reset(seed=0)
    assert obs["cav_0"]["edge_features"][:, 5].any()
    while env.sim.t < 60:
        obs = env.step({})[0]
    assert not obs["cav_0"]["edge_features"][:, 5].any() and not env.sim.twin.rsu_covered.any()


# ---------------------------------------------------------------------- visible and restorable


def test_env_lists_the_drawn_disruptions():
    env = carshare_env.parallel_env("paper_campus", disruptions=ALL)
    env.reset(seed=3)
    table = env.disruptions()
    kinds = {r["kind"] for r in table}
    assert kinds == {"incident", "surge", "rsu_outage"}
    for r in table:
        assert r["start_s"] < r["end_s"]
    plain = carshare_env.parallel_env("paper_campus")
    plain.reset(seed=3)
    shape = {k: np.shape(v) for k, v in env.step({})[4]["cav_0"].items()}
    assert shape == {
        k: np.shape(v) for k, v in plain.step({})[4]["cav_0"].items()
    }  # infos keep their shape


def test_snapshot_restores_the_drawn_schedule_into_a_fresh_env():
    env = carshare_env.parallel_env("paper_campus", horizon_s=900, disruptions=ALL)
    obs, _ = env.reset(seed=5)
    rng = np.random.default_rng(0)
    while env.sim.t < 450:
        obs = env.step(random_masked_actions(obs, rng))[0]
    snap = pickle.loads(pickle.dumps(env.state_dict()))
    fresh = carshare_env.parallel_env(config=env.config)  # reset to seed 0 at build: other draws
    assert fresh.disruptions() != env.disruptions()
    fresh.load_state_dict(snap)
    assert fresh.disruptions() == env.disruptions()
    for k, v in drawn_arrays(env.sim).items():
        np.testing.assert_array_equal(v, getattr(fresh.sim.disruptions, k), err_msg=k)
    np.testing.assert_array_equal(fresh.sim.twin.rsu_covered, env.sim.twin.rsu_covered)
    np.testing.assert_array_equal(fresh.sim.traffic._surge_epoch, env.sim.traffic._surge_epoch)


def _graphml_town(path) -> str:
    """A 4 x 4 two-way grid in OSMnx conventions (every attribute a string)."""
    g = nx.MultiDiGraph()
    for i in range(4):
        for j in range(4):
            g.add_node(f"n{i}{j}", x=str(120.0 * j), y=str(120.0 * i))
    for i in range(4):
        for j in range(4):
            for di, dj in ((0, 1), (1, 0)):
                if i + di < 4 and j + dj < 4:
                    a, b = f"n{i}{j}", f"n{i + di}{j + dj}"
                    g.add_edge(a, b, length="120.0", speed_kph="36")
                    g.add_edge(b, a, length="120.0", speed_kph="36")
    nx.write_graphml(g, path)
    return str(path)


def test_generator_works_on_a_graphml_map(tmp_path):
    cfg = load_config(
        None,
        {
            "horizon_s": 600,
            "network": {
                "source": "graphml",
                "graphml_path": _graphml_town(tmp_path / "town.graphml"),
            },
            "traffic": {
                "n_vehicles": 30,
                "phases": [
                    {"name": "normal", "start_s": 0},
                    {"name": "congestion", "start_s": 200},
                ],
            },
            "sensing": {"rsus": [{"name": "corner", "node": "n00", "range_m": 130}]},
            "fleet": {"n_cavs": 2},
            "demand": {"pickup_nodes": ["n00", "n01"], "dropoff_nodes": ["n33", "n32"]},
            "disruptions": {
                "incidents": {"count": [2, 2]},
                "surges": {"count": [1, 1]},
                "rsu_outages": {"count": [1, 1]},
            },
        },
    )
    sims = [Simulator(cfg) for _ in range(2)]
    for sim in sims:
        sim.reset(9)
        assert len(sim.disruptions_table()) == 4
        for r in sim.disruptions_table():
            assert 200 <= r["start_s"] < r["end_s"] <= 600
            for u, v in r.get("edges", []):
                sim.net.edge_index(u, v)  # labels of the GraphML map
        sim.run()
    assert sims[0].summary() == sims[1].summary()


def test_evaluator_writes_what_each_seed_drew(tmp_path):
    import csv

    import carshare_baselines  # noqa: F401  fills the policy registry

    from carshare_env.evaluation.cli import main

    out = tmp_path / "eval"
    sets = [
        "--set",
        "horizon_s=420",
        "--set",
        "disruptions.incidents.count=[1,2]",
        "--set",
        "disruptions.rsu_outages.count=[1,1]",
    ]
    assert (
        main(
            [
                "--scenario",
                "paper_campus",
                "--policies",
                "aoi_shortest_path,shortest_path",
                "--seeds",
                "2",
                "--seed-offset",
                "4",
                "--out",
                str(out),
                "--workers",
                "1",
                "--no-plots",
                *sets,
            ]
        )
        == 0
    )
    rows = list(csv.DictReader(open(out / "disruptions.csv")))
    env = carshare_env.parallel_env(
        "paper_campus",
        horizon_s=420,
        disruptions={"incidents": {"count": [1, 2]}, "rsu_outages": {"count": [1, 1]}},
    )
    for seed in (4, 5):
        env.reset(seed=seed)
        mine = [r for r in rows if r["seed"] == str(seed)]  # one set per seed, whatever the policy
        assert [(r["kind"], float(r["start_s"]), float(r["end_s"])) for r in mine] == [
            (d["kind"], d["start_s"], d["end_s"]) for d in env.disruptions()
        ]


def test_frame_shows_active_disruptions():
    pytest.importorskip("matplotlib")
    over = {
        "incidents": {"count": [1, 1], "phase": None, "start_s": [0, 0], "duration_s": [300, 300]}
    }
    env = carshare_env.parallel_env("paper_campus", render_mode="rgb_array", disruptions=over)
    env.reset(seed=0)

    def magenta(frame):
        return int(((frame[..., 0] > 230) & (frame[..., 1] < 40) & (frame[..., 2] > 230)).sum())

    active = magenta(env.render())
    while env.sim.t < 320:
        env.step({})
    cleared = magenta(env.render())  # the legend's sample is left
    assert active > cleared + 1000


def test_drawn_incidents_on_the_micro_backend():
    pytest.importorskip("highway_env")
    over = {"incidents": {"count": [1, 1], "edges": [2, 2], "phase": None, "start_s": [20, 20]}}
    sim = Simulator(
        load_config(
            "paper_campus", {"horizon_s": 60, "traffic": {"backend": "micro"}, "disruptions": over}
        )
    )
    sim.reset(0)
    start, end, edges, *_ = sim.disruptions.incidents()[0]
    sim.run(start + 1)
    tr = sim.traffic
    queued = tr._stalled[tr.veh.active[tr._stalled]]
    assert len(queued) and np.isin(tr.veh.edge[queued], edges).all()


def test_a_phase_past_the_horizon_is_refused_not_drawn_empty():
    """A shortened run whose disruptions' phase never comes is refused at load (it used to
    draw nothing without a word); with the kinds' counts at 0 it runs."""
    with pytest.raises(ConfigError, match="at or after the episode's end"):
        load_config("paper_campus", {"horizon_s": 240, "disruptions": ALL})
    none = {k: {"count": [0, 0]} for k in ALL}
    sim = Simulator(load_config("paper_campus", {"horizon_s": 240, "disruptions": none}))
    sim.reset(0)
    assert sim.disruptions_table() == []


@pytest.mark.filterwarnings(
    "ignore:reset\\(options="
)  # the API test passes options the env has not
def test_pettingzoo_api_with_disruptions():
    from pettingzoo.test import parallel_api_test

    env = carshare_env.parallel_env("paper_campus", horizon_s=600, disruptions=ALL)
    parallel_api_test(env, num_cycles=200)


def test_single_agent_view_lists_the_disruptions():
    from carshare_env.envs.single_agent import CarShareSingleAgentEnv

    env = CarShareSingleAgentEnv(config=load_config("paper_campus", {"disruptions": ALL}))
    env.reset(seed=3)
    assert env.disruptions() == env.par.disruptions() and env.disruptions()


def _range(lo, hi, integer=False):
    from hypothesis import strategies as st

    num = st.integers(lo, hi) if integer else st.floats(lo, hi, allow_nan=False)
    return st.tuples(num, num).map(sorted)


def test_draws_respect_any_ranges():
    """Property: whatever the ranges, every drawn value lies inside them, and the schedule's
    windows lie inside the phase (or the episode)."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    @settings(deadline=None, max_examples=25)
    @given(
        count=_range(0, 4, True),
        edges=_range(1, 4, True),
        jam=_range(0.0, 0.9),
        speed=_range(0.1, 1.0),
        dur=_range(1.0, 900.0),
        phase=st.sampled_from([None, "normal", "congestion", "post_congestion"]),
        placement=st.sampled_from(["demand", "uniform"]),
        seed=st.integers(0, 2**32 - 1),
    )
    def check(count, edges, jam, speed, dur, phase, placement, seed):
        over = {
            "incidents": {
                "count": count,
                "edges": edges,
                "jam_fraction": jam,
                "speed_factor": speed,
                "duration_s": dur,
                "phase": phase,
                "placement": placement,
            }
        }
        ws, we = load_config("paper_campus").phase_windows()[phase]
        squeezed = count[1] > 0 and dur[0] > we - ws  # no duration fits the window
        horizon = load_config("paper_campus").horizon_s
        if squeezed and we < horizon:  # a phase that ends before the horizon: refused at load
            with pytest.raises(ConfigError, match="even the shortest is longer"):
                campus(**over)
            return
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            sim = campus(**over)
        said = [str(w.message) for w in caught if "shortened run" in str(w.message)]
        assert bool(said) == squeezed, said  # warned only for a squeezed window at the horizon
        sim.reset(seed)
        d = sim.disruptions
        assert d.windows[phase] == (ws, we)
        assert count[0] <= d.n_incidents <= count[1]
        for start, end, e, sf, _cf, jf in d.incidents():
            assert ws <= start < end <= we and end - start <= max(dur[1], 1.0) + 1.0
            assert jam[0] <= jf <= jam[1] and speed[0] <= sf <= speed[1]
            assert 1 <= len(e) <= 2 * edges[1]
        assert (d.breakpoints[:-1] <= d.breakpoints[1:]).all()

    check()


def test_replay_on_a_graphml_map_is_bit_exact(tmp_path):
    """Snapshot mid-episode (surges, outages and incidents active), restore into a fresh env,
    replay the same actions: every output and the final state are the same bytes."""
    cfg = load_config(
        None,
        {
            "horizon_s": 400,
            "network": {
                "source": "graphml",
                "graphml_path": _graphml_town(tmp_path / "town.graphml"),
            },
            "traffic": {
                "n_vehicles": 30,
                "phases": [
                    {"name": "normal", "start_s": 0},
                    {"name": "congestion", "start_s": 100},
                ],
            },
            "sensing": {
                "rsus": [
                    {"name": "a", "node": "n00", "range_m": 130},
                    {"name": "b", "node": "n33", "range_m": 130},
                ]
            },
            "fleet": {"n_cavs": 2},
            "disruptions": {
                "incidents": {"count": [1, 2], "speed_factor": [0.5, 1.0]},
                "surges": {"count": [1, 1]},
                "rsu_outages": {"count": [1, 2]},
            },
        },
    )
    env = carshare_env.parallel_env(config=cfg)
    obs, _ = env.reset(seed=8)
    rng = np.random.default_rng(0)
    while env.sim.t < 180:
        obs = env.step(random_masked_actions(obs, rng))[0]
    snap = pickle.dumps(env.state_dict())
    actions, outs = [], []
    while env.agents:
        actions.append(random_masked_actions(obs, rng))
        res = env.step(actions[-1])
        obs = res[0]
        outs.append(pickle.dumps(res))
    fresh = carshare_env.parallel_env(config=cfg)
    fresh.load_state_dict(pickle.loads(snap))
    assert [pickle.dumps(fresh.step(a)) for a in actions] == outs

    def final(sim):
        veh = sim.traffic.veh
        arrays = {
            **sim.metrics.as_dict(),
            **{f"task_{k}": v for k, v in sim.task_log.table().items()},
            "edge": veh.edge,
            "pos_m": veh.pos_m,
            "active": veh.active,
            "u_prime": sim.twin.u_prime,
            "k_hat": sim.twin.k_hat,
            "rsu_covered": sim.twin.rsu_covered,
        }
        return {k: np.ascontiguousarray(v).tobytes() for k, v in arrays.items()}

    assert final(fresh.sim) == final(env.sim)


def test_breakpoints_have_room_for_the_longest_surges():
    """Surges at their longest duration, a whole multiple of respawn_s: every start, respawn
    and end fits the breakpoint array sized for the maxima."""
    sim = campus(surges={"count": [3, 3], "duration_s": [300, 300], "respawn_s": 60, "phase": None})
    for seed in range(20):
        sim.reset(seed)
        d = sim.disruptions
        for j in range(3):
            a, b = d.surge_start_s[j], d.surge_end_s[j]
            assert np.isin(
                np.append(a + 60 * np.arange(int(np.ceil((b - a) / 60))), b), d.breakpoints
            ).all()


def test_demand_usage_samples_many_weighted_origins():
    """More origins than MAX_SOURCES, some of weight 0: a fixed sample of the weighted ones."""
    from carshare_env.core.disruptions import MAX_SOURCES

    sim = Simulator(load_config("grid_small"))
    net = sim.net
    n = net.num_nodes
    assert n > MAX_SOURCES // 2
    for copies, zeros in (
        (2, 20),
        (3, 10),
    ):  # 52 weighted of 72 (no sample needed); 98 of 108 (a sample)
        origins = np.tile(np.arange(n), copies)
        w = np.ones(len(origins))
        w[:zeros] = 0.0
        a = demand_edge_usage(net, origins, w, np.arange(n), np.ones(n))
        b = demand_edge_usage(net, origins, w, np.arange(n), np.ones(n))
        np.testing.assert_array_equal(a, b)
        assert (a > 0).sum() > net.num_edges // 2


def test_evaluated_policies_meet_the_same_disruptions():
    import carshare_baselines  # noqa: F401  fills the policy registry

    from carshare_env.evaluation.runner import run_jobs

    cfg = load_config("paper_campus", {"horizon_s": 600, "disruptions": ALL})
    results = run_jobs(cfg, ["aoi_shortest_path", "shortest_path", "random"], [1, 2], workers=1)
    by_seed: dict[int, list] = {}
    for r in results:
        by_seed.setdefault(r.seed, []).append(r.disruptions)
    for seed, tables in by_seed.items():
        assert len(tables) == 3 and tables[0] and all(t == tables[0] for t in tables), seed
    assert by_seed[1] != by_seed[2]


@pytest.mark.parametrize("placement", ["demand", "uniform"])
def test_uncovered_only_keeps_incidents_away_from_rsus(placement):
    sim = campus(
        incidents={
            "count": [3, 3],
            "edges": [3, 3],
            "both_directions": 1.0,
            "uncovered_only": True,
            "placement": placement,
        }
    )
    covered = sim.twin.rsu_table.any(0)
    assert covered.any()
    for seed in range(15):
        sim.reset(seed)
        edges = np.concatenate([e for *_, e, _a, _b, _c in sim.disruptions.incidents()])
        assert len(edges) and not covered[edges].any()


def test_an_unused_kind_needs_no_phase_of_its_default_name():
    """Incidents drawn in a phase named 'disrupted'; surges and outages keep their default
    phase 'congestion', which this scenario lacks: they draw nothing and need no window."""
    over = {
        "traffic": {
            "incidents": [],
            "phases": [{"name": "normal", "start_s": 0}, {"name": "disrupted", "start_s": 120}],
        },
        "disruptions": {"incidents": {"count": [2, 2], "phase": "disrupted"}},
    }
    sim = Simulator(load_config("paper_campus", over))
    sim.reset(3)
    assert len([d for d in sim.disruptions_table() if d["kind"] == "incident"]) == 2


# ---------------------------------------------------------------------- draws that cannot happen


def _all_but(sim: Simulator, keep: int) -> list:
    """Every edge of the map but the first ``keep``, as [from, to] node labels."""
    net = sim.net
    return [
        [net.node_ids[net.edge_src[e]], net.node_ids[net.edge_dst[e]]]
        for e in range(keep, net.num_edges)
    ]


def test_incidents_where_every_edge_is_covered_are_refused_at_build():
    """One RSU covers the whole map: uncovered_only incidents have nowhere to go (they used to
    draw 0 without a warning)."""
    over = {
        "sensing": {"rsus": [{"name": "everywhere", "node": "W12", "range_m": 1e5}]},
        "disruptions": {"incidents": {"count": [3, 3], "uncovered_only": True}},
    }
    cfg = load_config("paper_campus", over)  # the config alone is fine: the map decides
    with pytest.raises(
        ConfigError,
        match=r"uncovered_only: the RSUs \(everywhere\) cover every"
        r" edge of the map, so none of disruptions.incidents.count = \[3, 3\]",
    ):
        Simulator(cfg)


def test_stretches_longer_than_the_uncovered_edges_are_refused_at_build():
    rsu = {"name": "most", "edges": _all_but(campus(), 2)}
    over = {
        "sensing": {"rsus": [rsu]},
        "disruptions": {"incidents": {"count": [1, 1], "edges": [3, 3], "uncovered_only": True}},
    }
    with pytest.raises(
        ConfigError,
        match=r"edges = \[3, 3\]: a stretch needs at least 3 edges,"
        r" but there are only 2 edges outside every RSU's range",
    ):
        Simulator(load_config("paper_campus", over))


def test_surges_of_more_vehicles_than_the_map_holds_are_refused_at_build():
    sim = campus()
    room = int(sim.net.capacity.sum())
    over = {"surges": {"count": [1, 1], "vehicles": [room + 1, room + 1]}}
    with pytest.raises(ConfigError, match=f"the whole map holds {room}"):
        campus(**over)


def test_a_stretch_cut_short_warns_once_naming_the_field():
    """uncovered_only stretches of 3 edges on the campus: some end early where the road leaves
    the uncovered part. That is said once per simulator, with the asked and drawn lengths."""
    with pytest.warns(UserWarning) as caught:  # the build resets with seed 0 already
        sim = campus(incidents={"count": [3, 3], "edges": [3, 3], "uncovered_only": True})
        for seed in range(15):
            sim.reset(seed)
    said = [str(w.message) for w in caught if "disruptions.incidents.edges" in str(w.message)]
    assert len(said) == 1, said
    assert "got a shorter stretch than drawn from [3, 3]" in said[0] and " of 3 edges)" in said[0]


def test_a_valid_task_draws_without_a_shortfall_warning():
    sim = Simulator(load_config("campus_incidents"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for seed in range(20):
            sim.reset(seed)


def test_a_surge_bigger_than_its_area_warns_with_the_counts():
    with pytest.warns(
        UserWarning,
        match=r"disruptions.surges.vehicles: surge 0 drew 500 vehicles,"
        r" but its area .* holds only \d+: at most \d+ are placed",
    ):
        campus(surges={"count": [1, 1], "vehicles": [500, 500], "radius_m": [1, 1], "phase": None})


def test_a_surge_batch_without_room_warns_with_the_counts():
    """The whole map is the area and the batch fits it, but background traffic holds part of
    it: fewer are placed, and the warning says how many."""
    room = int(campus().net.capacity.sum())
    over = {
        "traffic": {"n_vehicles": 300, "volume": []},
        "disruptions": {
            "surges": {
                "count": [1, 1],
                "vehicles": [room - 100, room - 100],
                "radius_m": [1e5, 1e5],
                "phase": None,
                "start_s": [10, 10],
            }
        },
    }
    sim = Simulator(load_config("paper_campus", over))
    sim.reset(0)
    with pytest.warns(
        UserWarning,
        match=rf"surge 0's batch at t = \d+ s placed \d+ of its"
        rf" {room - 100} vehicles",
    ):
        sim.run(30)


def test_a_shortened_run_of_a_task_warns_that_its_starts_are_squeezed():
    # campus_incidents' disrupted window [120, 150) on a 150 s horizon: every incident starts at
    # the opening and lasts to the end; the run is allowed (a smoke run), with one warning
    with pytest.warns(UserWarning, match=r"disruptions.incidents.duration_s .* shortened run"):
        cfg = load_config("campus_incidents", {"horizon_s": 150})
    assert cfg.horizon_s == 150
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        load_config("campus_incidents")  # the task itself does not warn
