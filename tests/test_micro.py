"""The microscopic backend (traffic.backend: micro, highway-env): PettingZoo conformance,
density from detected positions, vehicles on the graph, incidents, determinism, the evaluator."""

from __future__ import annotations

import sys

import numpy as np
import pytest

pytest.importorskip("highway_env")

import carshare_baselines  # noqa: E402,F401  fills the policy registry
from conftest import random_masked_actions  # noqa: E402
from pettingzoo.test import api_test, parallel_api_test  # noqa: E402

import carshare_env  # noqa: E402
from carshare_env.config import ConfigError, load_config  # noqa: E402
from carshare_env.core.maps import build_network  # noqa: E402
from carshare_env.core.micro import MicroTraffic  # noqa: E402
from carshare_env.core.simulator import Simulator  # noqa: E402
from carshare_env.core.traffic import Traffic  # noqa: E402
from carshare_env.core.twin import DigitalTwin  # noqa: E402
from carshare_env.evaluation.runner import run_jobs  # noqa: E402

# a 4x4 grid, 20 background vehicles, 2 CAVs, one RSU, and a queue (half the capacity, half
# the speed) on one street for 30-120 s
SMALL = {
    "horizon_s": 200,
    "network": {"grid": {"rows": 4, "cols": 4}},
    "traffic": {
        "backend": "micro",
        "n_vehicles": 20,
        "warmup_s": 20,
        "incidents": [
            {
                "name": "queue",
                "edges": [[5, 6], [6, 5]],
                "start_s": 30,
                "end_s": 120,
                "speed_factor": 0.5,
                "jam_fraction": 0.5,
            }
        ],
    },
    "sensing": {"rsus": [{"node": 0, "range_m": 60}]},
    "fleet": {"n_cavs": 2},
}


def small_env(max_cycles=None, **extra):
    kw = {**SMALL, **extra}
    return carshare_env.parallel_env("grid_small", max_cycles=max_cycles, **kw)


def test_backend_is_chosen_by_one_config_line():
    assert isinstance(Simulator(load_config("grid_small", SMALL)).traffic, MicroTraffic)
    meso = {**SMALL, "traffic": {**SMALL["traffic"], "backend": "meso"}}
    assert type(Simulator(load_config("grid_small", meso)).traffic) is Traffic
    with pytest.raises(ConfigError, match="traffic.backend"):
        load_config("grid_small", {"traffic": {"backend": "sumo"}})


def test_missing_highway_env_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "carshare_env.core.micro_road", None)
    with pytest.raises(ConfigError, match=r"needs highway-env .*carshare-env\[micro\]"):
        Simulator(load_config("grid_small", SMALL))


@pytest.mark.usefixtures("quiet_checker_warnings")
def test_parallel_api_conformance():
    parallel_api_test(small_env(max_cycles=50), num_cycles=50)


@pytest.mark.usefixtures("quiet_checker_warnings")
def test_aec_api_conformance():
    api_test(carshare_env.env("grid_small", max_cycles=50, **SMALL), num_cycles=50)


# --------------------------------------------------------------------------- density from positions


def built_state():
    """Micro traffic on the campus with vehicles placed by hand (no CAVs): returns the
    traffic, the twin and the hand count per edge."""
    cfg = load_config("paper_campus", {"traffic": {"backend": "micro"}})
    net = build_network(cfg.network, cfg.env.max_slots)
    traffic = MicroTraffic(cfg.traffic, net, 0)
    twin = DigitalTwin(cfg.sensing, net, cfg.traffic.v_min_mps)
    placed = [  # (edge, position [m], lane)
        (("W11", "W12"), 20.0, 0),
        (("W11", "W12"), 55.0, 0),
        (("W12", "W11"), 50.0, 0),  # both directions
        (("M1", "M2"), 30.0, 0),
        (("M1", "M2"), 31.0, 1),
        (("M1", "M2"), 90.0, 1),  # 2 lanes, side by side
        (("M2", "M1"), 60.0, 1),
        (("N2", "L1"), 40.0, 0),
        (("L1", "N2"), 70.0, 0),
        (("M2", "P1"), 75.0, 0),  # the car park's dead end
    ]
    veh = traffic.veh
    hand = np.zeros(net.num_edges, np.int64)
    for r, ((u, v), pos, lane) in enumerate(placed):
        e = net.edge_index(u, v)
        veh.edge[r], veh.pos_m[r], veh.active[r] = e, pos, True
        traffic._lane_pref[r] = lane
        hand[e] += 1
    return traffic, twin, net, hand


def test_density_from_positions_matches_a_hand_count():
    traffic, twin, net, hand = built_state()
    xy, heading = traffic.detections()
    assert xy.shape == (int(hand.sum()), 2)
    np.testing.assert_array_equal(twin.counts_from_positions(xy, heading), hand)
    # the twin's k_hat on an edge it observes is that count over length and lanes
    m12 = net.edge_index("M1", "M2")
    twin.sense(1.0, twin.counts_from_positions(xy, heading), np.array([m12]), xy[3:4])
    assert twin.k_hat[m12] == pytest.approx(3 / (net.length_m[m12] * 2))
    # lanes lie right of the centreline: a vehicle on lane 1 of M1->M2 is 1.5 lane widths off it
    assert net.segment_distance(xy[4:5], np.array([m12]))[0, 0] == pytest.approx(1.5 * 3.5)


def test_positions_map_to_edges_by_side_and_heading():
    _, twin, net, _ = built_state()
    ab = net.edge_index("M2", "M3")
    ba = net.reverse_edge[ab]
    a, b = net.node_xy[net.edge_src[ab]], net.node_xy[net.edge_dst[ab]]
    d = (b - a) / np.linalg.norm(b - a)
    left = np.array([-d[1], d[0]])
    mid = 0.5 * (a + b)
    h = np.arctan2(d[1], d[0])
    pts = np.array([mid - 1.75 * left, mid + 1.75 * left, mid + 40.0 * left])
    np.testing.assert_array_equal(twin.edges_at(pts, np.array([h, h + np.pi, h])), [ab, ba, -1])
    # without headings, the nearest centreline wins (a tie on a two-way street: one of the two)
    assert twin.edges_at(pts[:1])[0] in (ab, ba)
    assert (
        twin.counts_from_positions(pts, np.array([h, h + np.pi, h])).sum() == 2
    )  # far one unmatched


# ---------------------------------------------------------------------------- dynamics


def test_vehicles_follow_the_road_graph_and_never_leave_it():
    sim = Simulator(load_config("grid_small", {**SMALL, "horizon_s": 150}))
    sim.reset(5)
    net, tr = sim.net, sim.traffic
    veh = tr.veh
    prev_edge, prev_act = veh.edge.copy(), veh.active.copy()
    crossings = 0
    while not sim.done:
        tele = tr.teleports
        sim.tick()
        act = veh.active
        assert (veh.pos_m[act] >= 0).all() and (veh.pos_m[act] <= net.length_m[veh.edge[act]]).all()
        for r in np.flatnonzero(act):
            hv = tr._hv[r]
            assert hv.edge == veh.edge[r] and hv.lane_index in tr.road.keys[hv.edge]
            s, lat = hv.lane.local_coordinates(hv.position)
            if r < tr._first_stalled:
                assert abs(lat) <= 3.5 / 2 + 0.1  # on its lane (up to half a lane while changing)
            else:
                assert lat == pytest.approx(-(3.5 / 2 + 1.0))  # an incident's queue, at the kerb
            assert -1e-6 <= s <= net.length_m[hv.edge] + 1e-6
        moved = act & prev_act & (veh.edge != prev_edge)
        legal = tr.turns.legal[prev_edge[moved]] & (
            tr.turns.succ[prev_edge[moved]] == veh.edge[moved][:, None]
        )
        n_illegal = int((~legal.any(1)).sum())
        assert n_illegal <= tr.teleports - tele  # only a teleport jumps
        crossings += int(moved.sum())
        prev_edge, prev_act = veh.edge.copy(), act.copy()
    assert crossings > 50


def test_incident_queue_holds_its_share_is_detected_and_slows_traffic():
    sim = Simulator(load_config("grid_small", SMALL))
    sim.reset(2)
    net, tr = sim.net, sim.traffic
    jam = np.array([net.edge_index(5, 6), net.edge_index(6, 5)])
    sim.run(until_s=80)
    queue = tr._stalled[tr.veh.active[tr._stalled]]
    n_queue = np.floor(0.5 * tr.capacity[jam]).astype(int)
    assert len(queue) == n_queue.sum()
    assert set(tr.veh.edge[queue]) == set(jam)  # the queue stays on its edges
    assert (sim.sensor_counts()[jam] >= n_queue).all()  # and sensors see it
    # Greenshields speed of the queue's density, times the speed factor, caps the others
    k_queue = n_queue / (net.length_m[jam] * net.lanes[jam])
    limit = 0.5 * net.speed_mps[jam] * (1 - k_queue / net.k_max_vpm[jam])
    np.testing.assert_allclose(tr.speed_limit_mps[jam], limit)
    assert (tr.speeds()[jam] <= limit + 1e-9).all()
    sim.run(until_s=130)  # cleared at 120 s
    assert not tr.veh.active[tr._stalled].any()
    np.testing.assert_allclose(tr.speed_limit_mps, net.speed_mps)


def rollout(seed: int, action_seed: int) -> list:
    env = small_env(horizon_s=120)
    rng = np.random.default_rng(action_seed)
    obs, infos = env.reset(seed=seed)
    out = []
    while env.agents:
        for a, o in obs.items():
            assert o in env.observation_space(a)
        obs, rew, term, trunc, infos = env.step(random_masked_actions(obs, rng))
        out.append(({a: o["observation"].tolist() for a, o in obs.items()}, rew, infos))
    veh = env.sim.traffic.veh
    out.append((veh.edge.tolist(), veh.pos_m.tolist()))
    return out


def test_whole_episode_determinism():
    a, b = rollout(11, 5), rollout(11, 5)
    assert len(a) > 3
    np.testing.assert_equal(a, b)
    assert rollout(12, 5)[-1] != a[-1]


def test_evaluator_runs_both_analytic_policies_on_micro():
    cfg = load_config(
        "paper_campus", {"horizon_s": 120, "traffic": {"backend": "micro", "warmup_s": 0}}
    )
    res = run_jobs(cfg, ["aoi_shortest_path", "shortest_path"], [0], workers=1)
    assert [r.summary["sim_time_s"] for r in res] == [120.0, 120.0]


def test_snapshots_are_refused_with_one_line_on_the_micro_backend():
    env = carshare_env.parallel_env("paper_campus", traffic={"backend": "micro"})
    env.reset(seed=0)
    words = r"state snapshots need traffic.backend 'meso' \(this simulator runs 'micro'"
    with pytest.raises(ValueError, match=words):
        env.state_dict()
    with pytest.raises(ValueError, match=words):
        env.sim.load_state_dict({})
