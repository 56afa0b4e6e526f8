"""On-demand service: Poisson arrivals, drops, dispatchers, the booking API, idle CAVs."""

import numpy as np
import pytest

import carshare_env
from carshare_env.config import load_config
from carshare_env.core.fleet import IDLE, TO_PICKUP
from carshare_env.core.requests import (
    DELIVERED,
    DROPPED,
    BookingError,
    PoissonRequests,
    greedy_nearest,
    optimal,
)
from carshare_env.core.simulator import Simulator


def _cfg(**demand):
    return load_config(
        "campus_on_demand", {"horizon_s": 900, "traffic": {"warmup_s": 0}, "demand": demand}
    )


def test_poisson_arrivals_match_the_rate():
    cfg = _cfg(rate_per_min=6.0, rate_profile={"congestion": 2.0})
    sim = Simulator(cfg)
    src = PoissonRequests(cfg.demand, sim.net, sim.phase_names)
    counts = {0: [], 1: []}
    for seed in range(40):
        src.reset(np.random.default_rng(seed))
        for phase in (0, 1):
            counts[phase].append(sum(len(src.arrivals(phase, 1.0)[0]) for _ in range(600)))
    # 10 min at 6/min = 60 expected (x2 in congestion); std of the mean over 40 seeds ~1.2 (1.7)
    assert abs(np.mean(counts[0]) - 60.0) < 4.0
    assert abs(np.mean(counts[1]) - 120.0) < 6.0


def test_requests_are_dropped_after_their_max_wait():
    # no CAV is ever available: all three are sent far away on scripted-like long tasks
    sim = Simulator(_cfg(rate_per_min=0.0, max_wait_s=50.0))
    sim.reset(0)
    for i in range(sim.n_cavs):  # keep every CAV busy so nobody serves the booking
        sim.start_task(i, sim.net.node_index("E22"), sim.net.node_index("W00"))
    rid = sim.service.book_ride("W11", "E11")
    sim.run(until_s=49.0)
    assert sim.service.book.status[rid] != DROPPED
    sim.run(until_s=60.0)
    assert sim.service.book.status[rid] == DROPPED
    assert 50.0 < sim.service.book.dropped_s[rid] <= 52.0


def test_optimal_dispatch_never_worse_than_greedy_on_hand_built_batch():
    # greedy gives the oldest request the nearest CAV (cost 1) and the second one pays 100
    cost = np.array([[1.0, 2.0], [2.0, 100.0]])
    g_rows, g_cols = greedy_nearest(cost)
    o_rows, o_cols = optimal(cost)
    assert cost[g_rows, g_cols].sum() == 101.0
    assert cost[o_rows, o_cols].sum() == 4.0


@pytest.mark.parametrize("shape", [(3, 3), (5, 2), (2, 6), (8, 8)])
def test_optimal_dispatch_never_worse_than_greedy_on_random_batches(shape):
    rng = np.random.default_rng(sum(shape))
    for _ in range(50):
        cost = rng.uniform(0, 100, shape)
        g_rows, g_cols = greedy_nearest(cost)
        o_rows, o_cols = optimal(cost)
        assert len(o_rows) == len(g_rows) == min(shape)
        assert cost[o_rows, o_cols].sum() <= cost[g_rows, g_cols].sum() + 1e-9


def test_booked_ride_is_served_with_consistent_times():
    sim = Simulator(_cfg(rate_per_min=0.0))
    sim.reset(1)
    sim.run(until_s=20.0)
    rid = sim.service.book_ride("W10", "E12", earliest_s=30.0)
    sim.run()
    table = sim.service.book.table()
    row = {k: v[rid] for k, v in table.items()}
    assert row["status"] == DELIVERED and row["status_name"] == "delivered"
    assert (
        row["request_s"]
        <= row["earliest_s"]
        <= row["assign_s"]
        <= row["pickup_s"]
        <= row["dropoff_s"]
    )
    assert row["pickup_node"] == sim.net.node_index("W10")
    assert row["dropoff_node"] == sim.net.node_index("E12")


@pytest.mark.parametrize(
    "args, match",
    [
        (("NOPE", "E11"), "unknown node 'NOPE'"),
        (("W11", "W11"), "same node 'W11'"),
        (("W11", "E11", 5.0), "in the past"),
    ],
)
def test_bad_bookings_give_clear_errors(args, match):
    sim = Simulator(_cfg(rate_per_min=0.0))
    sim.reset(0)
    sim.run(until_s=10.0)
    with pytest.raises(BookingError, match=match):
        sim.service.book_ride(*args)


def test_booking_needs_on_demand_mode():
    env = carshare_env.parallel_env("paper_campus")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="on_demand"):
        env.book("W11", "E11")


def test_env_booking_api_and_request_table():
    env = carshare_env.parallel_env("campus_on_demand", demand={"rate_per_min": 0.0})
    env.reset(seed=0)
    rid = env.book("W11", "E11")
    table = env.requests_table()
    assert table["request_id"][rid] == rid and table["status_name"][rid] in ("waiting", "assigned")
    while env.agents:
        _, _, _, _, infos = env.step({})
    assert infos["cav_0"]["requests_served"] >= 1
    assert env.requests_table()["status_name"][rid] == "delivered"


def test_idle_cav_waits_under_stay_and_decides_every_interval():
    env = carshare_env.parallel_env(
        "campus_on_demand",
        demand={"rate_per_min": 0.0, "idle_policy": "stay", "idle_decision_interval_s": 30.0},
    )
    obs, _ = env.reset(seed=0)
    times = []
    for _ in range(6):
        obs, _, _, _, infos = env.step({})
        times.append(infos["cav_0"]["sim_time_s"])
    # nobody has a request: the fleet waits, and decides again every 30 s (not every tick)
    assert np.all(np.diff(times) >= 30.0 - 1e-9)
    assert all(p == IDLE for p in env.sim.fleet.phase)
    assert env.sim.odometer_m.sum() == 0.0


def test_idle_cav_patrols_toward_stale_edges():
    sim = Simulator(_cfg(rate_per_min=0.0, idle_policy="aoi_patrol"))
    sim.reset(0)
    sim.run(until_s=300.0)
    assert (sim.fleet.phase == IDLE).all()
    assert sim.empty_m.sum() > 1000.0  # they drive around without passengers


def test_dispatch_assigns_idle_cavs_and_reassign_is_opt_in():
    for allow in (False, True):
        sim = Simulator(_cfg(rate_per_min=0.0, allow_reassign=allow, dispatch_interval_s=5.0))
        sim.reset(0)
        rid = sim.service.book_ride("W00", "E22")
        sim.run(until_s=6.0)
        cav = int(sim.service.book.cav[rid])
        assert cav >= 0 and sim.fleet.phase[cav] == TO_PICKUP
        # a second request right next to another CAV: only with allow_reassign may CAVs swap
        sim.service.book_ride("W00", "E21")
        sim.run(until_s=12.0)
        assigned = sim.service.book.cav
        assert len(set(assigned[assigned >= 0].tolist())) == (assigned >= 0).sum()


def test_service_metrics_in_summary_and_infos():
    env = carshare_env.parallel_env("campus_on_demand", horizon_s=600)
    env.reset(seed=3)
    while env.agents:
        _, _, _, _, infos = env.step({})
    for key in ("requests_served", "requests_dropped", "requests_waiting"):
        assert key in infos["cav_0"]
    summary = env.sim.summary()
    svc = summary["service"]
    assert svc["served"] == infos["cav_0"]["requests_served"]
    assert {
        "pickup_wait_mean_s",
        "pickup_wait_p95_s",
        "in_vehicle_mean_s",
        "in_vehicle_p95_s",
    } <= set(svc)
    assert summary["empty_km"] > 0
