"""The simulator: determinism, common random numbers, tasks, scripted trips, decisions, metrics."""

from __future__ import annotations

import numpy as np
import pytest

from carshare_env.config import ConfigError, load_config, scenario_names
from carshare_env.core.fleet import DWELL, IDLE, TO_DROPOFF, TO_PICKUP
from carshare_env.core.simulator import Simulator

VEH_FIELDS = ("edge", "pos_m", "wait_s", "active")
FLEET_FIELDS = (
    "phase",
    "pickup",
    "dropoff",
    "next_edge",
    "pending",
    "task_start_s",
    "task_pickup_s",
)


def campus(**over):
    return Simulator(load_config("paper_campus", over))


def snapshot(sim):
    veh, f = sim.traffic.veh, sim.fleet
    out = {f"veh.{k}": getattr(veh, k).copy() for k in VEH_FIELDS}
    out.update({f"fleet.{k}": getattr(f, k).copy() for k in FLEET_FIELDS})
    out.update({f"metrics.{k}": v.copy() for k, v in sim.metrics.as_dict().items()})
    out.update({f"tasks.{k}": v.copy() for k, v in sim.task_log.table().items()})
    out["twin.k_hat"], out["twin.u_prime"] = sim.twin.k_hat.copy(), sim.twin.u_prime.copy()
    out["t"] = np.array([sim.t])
    return out


def assert_same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


# ---------------------------------------------------------------------- determinism


def test_same_seed_same_run():
    runs = []
    for _ in range(2):
        sim = campus()
        sim.reset(7)
        sim.run()
        runs.append(snapshot(sim))
    assert_same(*runs)
    assert len(runs[0]["tasks.cav"]) > 0


def test_reset_on_the_same_simulator_replays_exactly():
    sim = campus(horizon_s=400)  # crosses the incident start at 300 s
    sim.reset(3)
    sim.run()
    first = snapshot(sim)
    sim.reset(11)
    sim.run(200)
    sim.reset(3)
    sim.run()
    assert_same(first, snapshot(sim))


def test_different_seeds_give_different_background_traffic():
    a, b = campus(), campus()
    a.reset(1)
    b.reset(2)
    c = a.n_cavs
    assert not np.array_equal(a.traffic.veh.edge[c:], b.traffic.veh.edge[c:])
    a.run(100)
    b.run(100)
    assert not np.array_equal(a.traffic.veh.pos_m[c:], b.traffic.veh.pos_m[c:])


def test_common_random_numbers_across_beta():
    a, b = campus(routing={"beta": 0.0}), campus(routing={"beta": 0.5})
    a.reset(5)
    b.reset(5)
    # after warm-up and CAV placement: the same background traffic, CAVs and tasks
    assert_same(snapshot(a), snapshot(b))
    # at t = 0 every AoI is 0, so both betas route alike: the first tick draws the same numbers
    a.tick()
    b.tick()
    assert_same(snapshot(a), snapshot(b))
    # each subsystem has its own generator
    assert len({id(g) for g in a.rngs.values()}) == 4


def test_beta_changes_routes_eventually():
    a, b = campus(routing={"beta": 0.0}), campus(routing={"beta": 1.0})
    a.reset(0)
    b.reset(0)
    a.run()
    b.run()
    assert not np.array_equal(a.traffic.veh.edge, b.traffic.veh.edge) or not np.array_equal(
        a.task_log.table()["dropoff_s"], b.task_log.table()["dropoff_s"]
    )


# ---------------------------------------------------------------------- tasks


def test_repeated_tasks_complete_in_order_and_in_the_configured_sets():
    sim = campus(fleet={"n_cavs": 4})
    sim.reset(0)
    sim.run()
    tab = sim.task_log.table()
    assert len(tab["cav"]) >= 10
    assert (tab["start_s"] <= tab["pickup_s"]).all()
    assert (tab["pickup_s"] + sim.cfg.fleet.dwell_s <= tab["dropoff_s"] + 1e-9).all()
    assert (tab["dropoff_s"] <= sim.horizon_s + 1e-9).all()
    pickups = {sim.net.node_index(x) for x in sim.cfg.demand.pickup_nodes}
    dropoffs = {sim.net.node_index(x) for x in sim.cfg.demand.dropoff_nodes}
    assert set(tab["pickup_node"].tolist()) <= pickups
    assert set(tab["dropoff_node"].tolist()) <= dropoffs
    assert (tab["pickup_node"] != tab["dropoff_node"]).all()
    assert set(tab["cav"].tolist()) <= set(range(4))
    m = sim.metrics.as_dict()
    assert m["tasks_completed"][-1] == len(tab["cav"])
    assert (np.diff(m["tasks_completed"]) >= 0).all()
    # per CAV, each task starts when the previous one ended
    for c in range(4):
        mine = np.flatnonzero(tab["cav"] == c)
        np.testing.assert_allclose(tab["start_s"][mine[1:]], tab["dropoff_s"][mine[:-1]])


def test_grid_small_without_pickup_sets_uses_all_nodes():
    sim = Simulator(load_config("grid_small", {"horizon_s": 300}))
    sim.reset(0)
    sim.run()
    tab = sim.task_log.table()
    assert len(tab["cav"]) > 0
    assert (tab["pickup_node"] < sim.net.num_nodes).all()


def _scripted(**extra):
    over = {
        "horizon_s": 300,
        "fleet": {"n_cavs": 2, "start_nodes": ["W00", "E22"]},
        "demand": {
            "mode": "scripted",
            "trips": [
                {"cav": 0, "pickup": "W00", "dropoff": "E11", "start_loaded": True},
                {"cav": 1, "pickup": "W10", "dropoff": "E12", "start_s": 100},
            ],
        },
    }
    over.update(extra)
    return campus(**over)


def test_scripted_start_loaded_begins_to_dropoff_at_pickup():
    sim = _scripted()
    net = sim.net
    assert sim.fleet.phase[0] == TO_DROPOFF
    assert sim.cav_node(0) == net.node_index("W00") and sim.cav_at_node()[0]
    assert sim.fleet.pickup[0] == net.node_index("W00")
    assert sim.fleet.task_pickup_s[0] == 0.0
    sim.run()
    tab = sim.task_log.table()
    mine = tab["cav"] == 0
    assert mine.sum() == 1
    assert tab["pickup_s"][mine][0] == 0.0 and tab["dropoff_node"][mine][0] == net.node_index("E11")
    assert sim.fleet.phase[0] == IDLE  # no more trips


def test_scripted_start_s_keeps_cav_idle_until_then():
    sim = _scripted()
    start_edge = int(sim.cav_edge[1])
    assert sim.fleet.phase[1] == IDLE
    while sim.t < 98.5:  # ticks up to t = 99
        sim.tick()
        assert sim.fleet.phase[1] == IDLE
        assert sim.cav_edge[1] == start_edge and sim.cav_at_node()[1]
    sim.tick()  # t = 100
    assert sim.fleet.phase[1] == TO_PICKUP
    assert sim.fleet.pickup[1] == sim.net.node_index("W10")
    assert sim.fleet.task_start_s[1] == 100.0
    while sim.fleet.phase[1] == TO_PICKUP and not sim.done:
        sim.tick()
    # it drove from E22 to W10 (about 1 km) and boards there
    assert sim.fleet.phase[1] == DWELL and sim.cav_node(1) == sim.net.node_index("W10")
    assert sim.fleet.task_pickup_s[1] == sim.t > 150.0


def test_scripted_cav_without_trips_stays_idle():
    sim = campus(
        horizon_s=60,
        fleet={"n_cavs": 2},
        demand={"mode": "scripted", "trips": [{"cav": 0, "pickup": "W00", "dropoff": "E11"}]},
    )
    e = int(sim.cav_edge[1])
    sim.run()
    assert sim.fleet.phase[1] == IDLE and sim.cav_edge[1] == e


# ---------------------------------------------------------------------- summary


def test_summary_per_phase_on_paper_campus():
    sim = campus()
    sim.reset(0)
    sim.run()
    s = sim.summary()
    assert set(s["phases"]) == {"normal", "congestion", "post_congestion"}
    total = 0
    for name, (start, end) in {
        "normal": (0, 300),
        "congestion": (300, 900),
        "post_congestion": (900, 1500),
    }.items():
        p = s["phases"][name]
        assert (p["start_s"], p["end_s"]) == (start, end)
        assert p["tasks_per_min"] == pytest.approx(p["tasks"] / ((end - start) / 60.0))
        assert np.isfinite(p["peak_mean_aoi_s"]) and p["peak_mean_aoi_s"] >= p["mean_aoi_s"] >= 0.0
        total += p["tasks"]
    assert total == s["total_tasks"] == len(sim.task_log)
    assert s["sim_time_s"] == 1500.0


def test_summary_mid_episode_only_lists_started_phases():
    sim = campus()
    sim.run(200)
    s = sim.summary()
    assert list(s["phases"]) == ["normal"] and s["phases"]["normal"]["end_s"] == 200.0


# ---------------------------------------------------------------------- decisions


def test_autopilot_decisions_are_legal_exits():
    sim = Simulator(
        load_config("paper_campus", {"horizon_s": 600}), controlled_phases=(TO_PICKUP, TO_DROPOFF)
    )
    sim.reset(0)
    n_decisions = 0
    while not sim.done:
        sim.run_until_decision()
        pend = sim.pending_decisions()
        if not len(pend):
            continue
        hops = sim.autopilot(pend)
        legal = sim.legal_exits(pend)
        assert ((legal == hops[:, None]).any(1)).all()
        assert (legal >= 0).sum(1).min() >= 2  # single-exit nodes are decided without asking
        sim.set_next_edges(pend, hops)
        assert not sim.fleet.pending.any()
        n_decisions += len(pend)
    assert n_decisions > 20
    assert len(sim.task_log) > 0


def test_next_edges_under_autopilot_are_always_legal():
    sim = campus(horizon_s=400)
    sim.reset(1)
    while not sim.done:
        sim.tick()
        has = np.flatnonzero(sim.fleet.next_edge >= 0)
        if len(has):
            legal = sim.legal_exits(has)
            assert (legal == sim.fleet.next_edge[has][:, None]).any(1).all()
            assert sim.cav_at_node()[has].all()


def test_set_next_edges_rejects_an_illegal_edge():
    sim = Simulator(load_config("paper_campus"), controlled_phases=(TO_PICKUP, TO_DROPOFF))
    sim.reset(0)
    sim.run_until_decision()
    pend = sim.pending_decisions()
    assert len(pend)
    cav = int(pend[0])
    legal = sim.legal_exits(np.array([cav]))[0]
    illegal = next(e for e in range(sim.net.num_edges) if e not in legal)
    with pytest.raises(ValueError, match=rf"CAV {cav}\b"):
        sim.set_next_edges([cav], [illegal])
    uturn = sim.net.reverse_edge[sim.cav_edge[cav]]
    if uturn >= 0 and uturn not in legal:
        with pytest.raises(ValueError, match=rf"not a legal exit for CAV {cav}"):
            sim.set_next_edges([cav], [uturn])
    with pytest.raises(ValueError, match=rf"CAV {cav}\b"):
        sim.set_next_edges([cav], [-1])
    assert sim.fleet.pending[cav]  # nothing was applied
    sim.set_next_edges([cav], [legal[legal >= 0][0]])
    assert not sim.fleet.pending[cav]


def test_undecided_pending_cavs_fall_back_to_the_autopilot():
    sim = Simulator(
        load_config("paper_campus", {"horizon_s": 300}), controlled_phases=(TO_PICKUP, TO_DROPOFF)
    )
    sim.reset(0)
    sim.run_until_decision()
    pend = sim.pending_decisions()
    want = sim.autopilot(pend)
    sim.tick()
    assert not sim.fleet.pending[pend].any()
    # they took the autopilot's edge (entered it, or still hold it while the edge is full)
    took = (sim.cav_edge[pend] == want) | (sim.fleet.next_edge[pend] == want)
    assert took.all()


# ---------------------------------------------------------------------- scenarios and metrics


@pytest.mark.parametrize("name", [n for n in scenario_names() if n != "city_large"])
def test_shipped_scenario_runs(name):
    sim = Simulator(load_config(name))
    for _ in range(20):
        sim.tick()
    assert sim.t == pytest.approx(20 * sim.dt)
    assert sim.metrics.n == 21


def test_city_large_builds_and_ticks():
    assert "city_large" in scenario_names()
    sim = Simulator(load_config("city_large"))
    assert sim.net.num_nodes == 10_000 and sim.n_cavs == 200
    for _ in range(3):
        sim.tick()
    m = sim.metrics.as_dict()
    assert len(m["time_s"]) == 4 and (m["mean_aoi_s"] >= 0).all()
    assert int(sim.traffic.veh.active.sum()) == 10_000 + 200


@pytest.mark.parametrize("name", ["paper_campus", "grid_small"])
def test_metrics_are_non_negative(name):
    sim = Simulator(load_config(name))
    sim.reset(2)
    sim.run()
    m = sim.metrics.as_dict()
    assert len(m["time_s"]) == int(round(sim.horizon_s / sim.dt)) + 1
    np.testing.assert_allclose(np.diff(m["time_s"]), sim.dt)
    assert (m["mean_aoi_s"] >= 0).all()
    assert (m["twin_error"] >= 0).all()
    assert np.isfinite(m["mean_aoi_s"]).all() and np.isfinite(m["twin_error"]).all()
    # the spatial mean AoI never exceeds the time elapsed
    assert (m["mean_aoi_s"] <= m["time_s"] + 1e-9).all()


def test_horizon_not_a_multiple_of_dt_is_rejected():
    with pytest.raises(ConfigError, match="horizon_s .* whole number of ticks"):
        campus(horizon_s=10.5, traffic={"dt_s": 2.0})


def test_horizon_is_reached_exactly():
    sim = campus(horizon_s=12.0, traffic={"dt_s": 2.0})
    sim.run()
    assert sim.done and sim.t == 12.0
    assert sim.metrics.n == 7


def test_cavs_are_counted_as_traffic():
    sim = campus()
    c = sim.n_cavs
    counts = sim.traffic.count()
    assert counts.sum() == sim.traffic.veh.active.sum() >= c + sim.cfg.traffic.n_vehicles
    assert sim.traffic.veh.active[:c].all()


def test_take_step_events_returns_and_restarts_the_event_counters():
    sim = campus()
    n0 = sim.metrics.n
    sim.run(120.0)
    before = (sim.pickups_acc.copy(), sim.dropoffs_acc.copy(), sim.info_gain_acc.copy())
    ev = sim.take_step_events(first_record=n0)
    np.testing.assert_array_equal(ev.pickups, before[0])
    np.testing.assert_array_equal(ev.dropoffs, before[1])
    np.testing.assert_array_equal(ev.info_gain_s, before[2])
    assert ev.info_gain_s.sum() > 0
    assert ev.aoi_integral_s2 == float(sim.metrics.mean_aoi_s[n0 : sim.metrics.n].sum() * sim.dt)
    assert not sim.pickups_acc.any() and not sim.dropoffs_acc.any() and not sim.info_gain_acc.any()
    again = sim.take_step_events(first_record=sim.metrics.n)
    assert not again.info_gain_s.any() and again.aoi_integral_s2 == 0.0


# ---------------------------------------------------------------- the engine (simulator.kernels)


def test_the_engine_is_chosen_once_and_recorded():
    from carshare_env.core import jit

    sim = Simulator(load_config("grid_small", {"simulator": {"kernels": "numpy"}}))
    assert (sim.kernels, sim.kernels_reason) == ("numpy", "config simulator.kernels: numpy")
    assert not sim.fused and not sim.traffic.compiled and not sim.twin.compiled
    assert not sim.router.compiled
    auto = Simulator("grid_small")
    if jit.AVAILABLE:
        assert (auto.kernels, auto.kernels_reason) == ("numba", None)
        assert auto.fused and auto.traffic.compiled and auto.router.compiled
    else:
        assert auto.kernels == "numpy" and auto.kernels_reason == jit.UNAVAILABLE_REASON


def test_asking_for_numba_without_it_is_one_config_error(monkeypatch):
    from carshare_env.core import jit

    monkeypatch.setattr(jit, "AVAILABLE", False)
    monkeypatch.setattr(jit, "UNAVAILABLE_REASON", "numba not installed")
    assert jit.choose("auto") == ("numpy", "numba not installed")
    with pytest.raises(ConfigError, match=r"simulator\.kernels: numba.*numba not installed"):
        Simulator(load_config("grid_small", {"simulator": {"kernels": "numba"}}))
    with pytest.raises(ConfigError, match="simulator.kernels"):
        load_config("grid_small", {"simulator": {"kernels": "fortran"}})
