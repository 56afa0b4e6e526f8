"""Malformed snapshots: refused with the attribute named, before anything is written."""

from __future__ import annotations

import copy
import pickle
import sys

import numpy as np
import pytest

import carshare_env
from carshare_env.config import load_config
from carshare_env.core import snapshot
from carshare_env.core.simulator import Simulator
from carshare_env.core.snapshot_schema import SCHEMA, ArraySpec, check_value
from carshare_env.envs.single_agent import CarShareSingleAgentEnv


@pytest.fixture(scope="module")
def sim_snap():
    sim = Simulator("paper_campus")
    sim.reset(0)
    sim.run(60.0)
    return sim.state_dict()


def _state(snap, path):
    return snap["objects"][path]["state"]


def _runs_like_before(sim, reference):
    """``sim`` was not touched by a failed load: it continues exactly as ``reference``."""
    sim.run(sim.t + 30.0)
    reference.run(reference.t + 30.0)
    assert sim.t == reference.t
    assert np.array_equal(sim.traffic.veh.edge, reference.traffic.veh.edge)
    assert np.array_equal(sim.twin.u_prime, reference.twin.u_prime)


def _fresh_pair():
    a, b = Simulator("paper_campus"), Simulator("paper_campus")
    for s in (a, b):
        s.reset(1)
        s.run(120.0)
    return a, b


@pytest.mark.parametrize(
    "path, name, value, words",
    [
        (
            "traffic.veh",
            "edge",
            lambda x: np.where(np.arange(len(x)) == 0, 10_000, x),
            "traffic.veh.edge[0] is 10000, outside [0, 74)",
        ),
        (
            "traffic.veh",
            "edge",
            lambda x: np.where(np.arange(len(x)) == 1, -3, x),
            "traffic.veh.edge[1] is -3",
        ),
        (
            "traffic.veh",
            "pos_m",
            lambda x: np.full_like(x, np.nan),
            "traffic.veh.pos_m[0] is nan; it must be finite",
        ),
        ("traffic.veh", "pos_m", lambda x: x + 1e5, "lies beyond the end of its edge"),
        (
            "fleet",
            "next_edge",
            lambda x: np.full_like(x, 500),
            "fleet.next_edge[0] is 500, outside [-1, 74)",
        ),
        (
            "fleet",
            "pickup",
            lambda x: np.full_like(x, 99),
            "fleet.pickup[0] is 99, outside [-1, 28)",
        ),
        ("fleet", "phase", lambda x: np.full_like(x, 9), "fleet.phase[0] is 9"),
        ("twin", "u_prime", lambda x: np.full_like(x, np.inf), "twin.u_prime[0] is inf"),
        (
            "twin",
            "k_hat",
            lambda x: x.astype(np.float32),
            "twin.k_hat has dtype float32; this simulator's is float64",
        ),
        ("traffic.veh", "edge", lambda x: x[:5], "traffic.veh.edge has shape (5,)"),
        ("metrics", "n", lambda x: 10**9, "metrics.n = 1000000000 exceeds its buffers' length"),
        ("", "t", lambda x: float("nan"), "t is nan"),
        ("", "t", lambda x: x + 0.5, "the clock t = "),
        ("", "_ticks", lambda x: True, "_ticks must be an int, got bool True"),
        ("traffic", "rng", lambda x: "x", "traffic.rng must be a Generator, got str 'x'"),
        ("twin", "_queue", lambda x: list(x), "twin._queue must be a deque, got list"),
        ("task_log", "rows", lambda x: "x", "task_log.rows must be a list, got str"),
        ("traffic", "n_live", lambda x: 10**6, "traffic.n_live"),
    ],
)
def test_bad_arrays_are_refused_and_nothing_is_written(sim_snap, path, name, value, words):
    bad = copy.deepcopy(sim_snap)
    st = _state(bad, path)
    st[name] = value(st[name])
    sim, reference = _fresh_pair()
    with pytest.raises(ValueError) as err:
        sim.load_state_dict(bad)
    assert words in str(err.value)
    _runs_like_before(sim, reference)


def test_the_snapshot_of_the_issue_no_longer_crashes_the_compiled_loop(sim_snap):
    bad = copy.deepcopy(sim_snap)
    _state(bad, "traffic.veh")["edge"][:] = 2**40
    sim = Simulator("paper_campus")
    with pytest.raises(ValueError, match="traffic.veh.edge"):
        sim.load_state_dict(bad)
    sim.run(30.0)  # still the simulator it was


def test_a_missing_key_is_named(sim_snap):
    bad = dict(sim_snap)
    del bad["objects"]
    with pytest.raises(ValueError, match=r"snapshot is missing key\(s\) \['objects'\]"):
        Simulator("paper_campus").load_state_dict(bad)
    bad = copy.deepcopy(sim_snap)
    del _state(bad, "fleet")["next_edge"]
    with pytest.raises(ValueError, match=r"'fleet' lacks attribute\(s\) \['next_edge'\]"):
        Simulator("paper_campus").load_state_dict(bad)
    bad = copy.deepcopy(sim_snap)
    _state(bad, "fleet")["autopilot"] = 1
    with pytest.raises(
        ValueError,
        match=r"'fleet' holds attribute\(s\) \['autopilot'\] that this version does not have",
    ):
        Simulator("paper_campus").load_state_dict(bad)


def test_no_class_that_a_snapshot_names_is_built(sim_snap):
    """The subsystems are the target's own: a snapshot's class names are compared, never
    imported, and a value can only be plain data."""
    bad = copy.deepcopy(sim_snap)
    bad["objects"]["newthing"] = {"class": "carshare_test_not_a_module.Evil", "state": {}}
    with pytest.raises(
        ValueError,
        match=r"holds subsystem\(s\) \['newthing'\] that this simulator does not have",
    ):
        Simulator("paper_campus").load_state_dict(bad)
    assert "carshare_test_not_a_module" not in sys.modules
    bad = copy.deepcopy(sim_snap)
    bad["objects"]["traffic"]["class"] = "subprocess.Popen"
    with pytest.raises(
        ValueError,
        match="'traffic' is a carshare_env.core.traffic.Traffic here, a 'subprocess.Popen' in the",
    ):
        Simulator("paper_campus").load_state_dict(bad)
    bad = copy.deepcopy(sim_snap)
    del bad["objects"]["twin"]
    with pytest.raises(ValueError, match=r"it lacks the subsystem\(s\) \['twin'\]"):
        Simulator("paper_campus").load_state_dict(bad)
    bad = copy.deepcopy(sim_snap)
    _state(bad, "task_log")["rows"] = [pickle.Pickler]
    with pytest.raises(
        ValueError, match="task_log.rows holds a builtins.type, which a snapshot value cannot be"
    ):
        Simulator("paper_campus").load_state_dict(bad)
    bad = copy.deepcopy(sim_snap)
    rng = _state(bad, "traffic")["rng"]
    _state(bad, "traffic")["rng"] = snapshot.RngState("RandomState", rng.state)
    with pytest.raises(ValueError, match="unknown bit generator 'RandomState'"):
        Simulator("paper_campus").load_state_dict(bad)


def test_a_failed_env_load_leaves_the_env_as_it_was():
    env = carshare_env.parallel_env("paper_campus")
    env.reset(seed=0)
    snap = env.state_dict()
    for _ in range(5):
        env.step({})
    t, steps = env.sim.t, env._steps
    bad = copy.deepcopy(snap)
    bad["sim"]["objects"]["traffic.veh"]["state"]["pos_m"][:] = np.nan
    with pytest.raises(ValueError, match="pos_m"):
        env.load_state_dict(bad)
    assert (env.sim.t, env._steps) == (t, steps)
    bad = copy.deepcopy(snap)
    bad["masks"] = bad["masks"][:, :2]
    with pytest.raises(ValueError, match="env.masks has shape"):
        env.load_state_dict(bad)
    assert (env.sim.t, env._steps) == (t, steps)
    bad = copy.deepcopy(snap)
    del bad["np_random"]
    with pytest.raises(ValueError, match=r"env snapshot is missing key\(s\) \['np_random'\]"):
        env.load_state_dict(bad)
    bad = copy.deepcopy(snap)
    bad["np_random"] = {"bit_generator": "PCG64", "state": {"nonsense": 1}}
    with pytest.raises(ValueError, match="a malformed PCG64 state"):
        env.load_state_dict(bad)
    assert (env.sim.t, env._steps) == (t, steps)
    env.load_state_dict(snap)  # the good one still loads
    assert env.sim.t == 0.0


def test_a_declared_spec_extends_the_schema():
    assert SCHEMA["Vehicles"]["edge"] == ArraySpec(0, "E")
    check_value("x", np.array([3, 4]), np.zeros(2, np.int64), ArraySpec(0, "N+1"), {"N": 4})
    with pytest.raises(ValueError, match=r"x\[1\] is 5, outside \[0, 5\)"):
        check_value("x", np.array([3, 5]), np.zeros(2, np.int64), ArraySpec(0, "N+1"), {"N": 4})


def test_inf_padding_is_allowed_only_where_declared():
    padded = np.array([1.0, 2.0, np.inf])
    check_value("x", padded, np.zeros(3), ArraySpec(0.0, inf=True), {})
    with pytest.raises(ValueError, match=r"x\[2\] is inf; it must be finite"):
        check_value("x", padded, np.zeros(3), ArraySpec(0.0), {})
    with pytest.raises(ValueError, match=r"x\[0\] is -inf"):
        check_value("x", -padded[::-1].copy(), np.zeros(3), ArraySpec(inf=True), {})


def test_every_schema_entry_names_a_declared_state_field():
    """A schema entry for an attribute that its class does not store (a static field, or one
    that was renamed) would check nothing: each names a state field of its class."""
    by_name = {
        type(obj).__name__: type(obj)
        for scenario in ("campus_on_demand_incidents", "poc_cooperative")
        for _, obj in snapshot.parts(carshare_env.parallel_env(scenario).sim)
    }
    for cls_name, specs in SCHEMA.items():
        state = snapshot.fields_of(by_name[cls_name]).state
        for attr in specs:
            assert attr.split(".", 1)[0] in state, (cls_name, attr)


def test_a_dict_of_arrays_keeps_the_targets_keys():
    """The on-demand request book's columns: a snapshot without one (or with an extra one) is
    refused before anything is written."""
    env = carshare_env.parallel_env("campus_on_demand")
    env.reset(seed=5)
    for _ in range(5):
        env.step({})
    snap = env.sim.state_dict()
    cols = _state(snap, "service.book")["_cols"]
    for bad in ({}, {k: v for k, v in cols.items() if k != "status"}, {**cols, "x": cols["cav"]}):
        _state(snap, "service.book")["_cols"] = bad
        target = carshare_env.parallel_env("campus_on_demand").sim
        target.reset(0)
        with pytest.raises(ValueError, match=r"service.book._cols (has unknown|lacks the) key"):
            target.load_state_dict(snap)
        assert target.t == 0.0


def test_a_config_mismatch_names_fields_in_short_values(sim_snap):
    """A differing config field is shown with its values cut to 40 characters (node lists run
    to thousands), and an edited fingerprint with no differing field says so."""
    bad = copy.deepcopy(sim_snap)
    bad["config_fingerprint"] = "x"
    with pytest.raises(ValueError, match="its config fingerprint differs while no field does"):
        Simulator("paper_campus").load_state_dict(bad)
    bad["config"]["demand"]["pickup_nodes"] = list(range(5000))
    with pytest.raises(ValueError) as err:
        Simulator("paper_campus").load_state_dict(bad)
    msg = str(err.value)
    assert "differing fields demand.pickup_nodes ([0, 1, 2, 3," in msg and "..." in msg
    assert len(msg) < 300


# ------------------------------------------------------------------ the documented ranges

# paper_campus with drawn disruptions: at t = 620 s on seed 5, incidents 0 (603-882 s) and 1
# (548-809 s) are active, surge 0 (431-586 s) and both RSU outages (199-439 s, 157-283 s) over
DRAWN = {
    "disruptions": {
        "incidents": {"count": [2, 3]},
        "surges": {"count": [1, 2]},
        "rsu_outages": {"count": [1, 2], "phase": None, "start_s": [150, 250]},
    }
}


@pytest.fixture(scope="module")
def drawn():
    """(config, snapshot at t = 620 s, a target simulator that the cases load into)."""
    cfg = load_config("paper_campus", DRAWN)
    sim = Simulator(cfg)
    sim.reset(5)
    sim.run(620.0)
    target = Simulator(cfg)
    target.reset(1)
    target.run(30.0)
    return cfg, sim.state_dict(), target


def _set(name, i, value):
    """An edit of a subsystem's state: entry ``i`` of array ``name`` set to ``value``."""

    def edit(st):
        st[name][i] = value

    return edit


def _put(name, value):
    def edit(st):
        st[name] = value(st[name]) if callable(value) else value

    return edit


def _refused(target, snap, words):
    """Loading ``snap`` into ``target`` raises one line holding ``words``, and writes nothing."""
    t = target.t
    with pytest.raises(ValueError) as err:
        target.load_state_dict(snap)
    msg = str(err.value)
    assert words in msg, msg
    assert "\n" not in msg and target.t == t
    return msg


def _both(i, u_prime, u_obs):
    def edit(st):
        st["u_prime"][i], st["_u_obs"][i] = u_prime, u_obs

    return edit


def _row(row):
    return _put("rows", lambda rows: [*rows, row])


def _rng_state(edit):
    """An edit of traffic.rng: its numpy state dict edited by ``edit``."""

    def go(st):
        state = copy.deepcopy(st["rng"].state)
        edit(state)
        st["rng"] = snapshot.RngState("PCG64", state)

    return go


@pytest.mark.parametrize(
    "path, edit, words",
    [
        # the issue's two: an active incident that ends before the episode begins, and a queue
        # of five times the edges' capacity (the config draws jam_fraction in [0.6, 0.8])
        (
            "disruptions",
            _set("inc_end_s", 0, -5.0),
            "snapshot: disruptions.inc_end_s[0] is -5.0, outside [0.0, 1500.0] (up to horizon_s)",
        ),
        (
            "disruptions",
            _set("inc_jam_fraction", 0, 5.0),
            "snapshot: disruptions.inc_jam_fraction[0] is 5.0, outside [0.6, 0.8] (the config's"
            " disruptions.incidents.jam_fraction)",
        ),
        # other values of the drawn rows: each in the range it was drawn from
        ("disruptions", _set("inc_jam_fraction", 1, 0.59), "inc_jam_fraction[1] is 0.59, outside"),
        ("disruptions", _set("inc_jam_fraction", 1, -0.1), "inc_jam_fraction[1] is -0.1, outside"),
        (
            "disruptions",
            _set("inc_speed_factor", 0, 0.0),
            "disruptions.inc_speed_factor[0] is 0.0, outside [1.0, 1.0] (the config's"
            " disruptions.incidents.speed_factor)",
        ),
        ("disruptions", _set("inc_capacity_factor", 1, 2.0), "inc_capacity_factor[1] is 2.0"),
        ("disruptions", _set("inc_start_s", 0, 1e9), "inc_start_s[0] is 1000000000.0, outside"),
        (
            "disruptions",
            _set("inc_end_s", 1, 500.0),
            "snapshot: disruptions.inc_end_s[1] is 500.0, below disruptions.inc_start_s[1] (548.0)",
        ),
        ("disruptions", _set("surge_end_s", 0, 400.0), "surge_end_s[0] is 400.0, below"),
        ("disruptions", _set("outage_end_s", 0, 100.0), "outage_end_s[0] is 100.0, below"),
        ("disruptions", _set("outage_start_s", 1, -1.0), "outage_start_s[1] is -1.0, outside"),
        (
            "disruptions",
            _set("surge_radius_m", 0, 0.0),
            "disruptions.surge_radius_m[0] is 0.0, outside [150.0, 250.0] (the config's"
            " disruptions.surges.radius_m)",
        ),
        (
            "disruptions",
            _set("surge_vehicles", 0, 41),
            "disruptions.surge_vehicles[0] is 41, outside [20, 40] (the config's"
            " disruptions.surges.vehicles)",
        ),
        ("disruptions", _set("surge_center", 0, -1), "disruptions.surge_center[0] is -1, outside"),
        ("disruptions", _set("outage_rsu", 0, -1), "disruptions.outage_rsu[0] is -1, outside"),
        (
            "disruptions",
            _put("outage_rsu", lambda x: np.full_like(x, x[0])),
            "as disruptions.outage_rsu[0] is; each value appears once",
        ),
        # the breakpoints: sorted, and those of the drawn rows
        (
            "disruptions",
            _put("breakpoints", lambda x: np.r_[x[0], x[2], x[1], x[3:]]),
            "disruptions.breakpoints[2] is 157.0, below disruptions.breakpoints[1] (199.0); it must"
            " be sorted",
        ),
        (
            "disruptions",
            _set("breakpoints", 1, 158.0),
            "snapshot: disruptions.breakpoints[1] is 158.0, but the drawn incidents, surges and"
            " outages put a breakpoint at 157.0 there",
        ),
        (  # an incident moved without its breakpoints
            "disruptions",
            _set("inc_end_s", 0, 870.0),
            "but the drawn incidents, surges and outages put a breakpoint at 870.0 there",
        ),
        # AoI: the twin's data and observations are of the past, the data not the newer
        (
            "twin",
            _set("u_prime", 3, 700.0),
            "snapshot: twin.u_prime[3] is 700.0, outside [0.0, 620.0] (up to the snapshot's clock"
            " t)",
        ),
        ("twin", _set("u_prime", 3, -1.0), "twin.u_prime[3] is -1.0, outside"),
        ("twin", _set("_u_obs", 3, 621.0), "twin._u_obs[3] is 621.0, outside [0.0, 620.0]"),
        (
            "twin",
            _both(0, 600.0, 599.0),
            "snapshot: twin.u_prime[0] is 600.0, above twin._u_obs[0] (599.0)",
        ),
        ("twin", _set("k_hat", 0, -0.5), "twin.k_hat[0] is -0.5, outside [0.0, inf]"),
        # the fleet's and the simulator's times, distances and ticks
        ("fleet", _set("phase_since_s", 0, 700.0), "fleet.phase_since_s[0] is 700.0, outside"),
        ("fleet", _set("task_start_s", 1, 9999.0), "fleet.task_start_s[1] is 9999.0, outside"),
        ("fleet", _set("task_pickup_s", 1, 9999.0), "fleet.task_pickup_s[1] is 9999.0, outside"),
        ("fleet", _set("dwell_until_s", 0, -1.0), "fleet.dwell_until_s[0] is -1.0, outside"),
        ("", _set("empty_m", 0, 1e7), "snapshot: empty_m[0] is 10000000.0, above odometer_m[0] ("),
        ("", _set("idle_next_decision_s", 0, -3.0), "idle_next_decision_s[0] is -3.0, outside"),
        (
            "",
            _put("_n_ticks", 1400),
            "snapshot: _n_ticks is 1400; this simulator's is 1500 (its config fixes it)",
        ),
        # the traffic's factors in force, its lanes and capacities
        ("traffic", _set("speed_factor", 0, 0.0), "traffic.speed_factor[0] is 0.0, outside (0.0"),
        (
            "traffic",
            _set("capacity_factor", 5, 1.5),
            "capacity_factor[5] is 1.5, outside (0.0, 1.0]",
        ),
        ("traffic", _set("lanes_eff", 0, 0.0), "traffic.lanes_eff[0] is 0.0, outside (0.0, inf]"),
        ("traffic", _set("vfree_eff", 0, -2.0), "traffic.vfree_eff[0] is -2.0, outside (0.0, inf]"),
        ("traffic", _set("capacity", 0, 0), "traffic.capacity[0] is 0, outside [1, inf]"),
        ("traffic", _set("_surge_rows", 0, -1), "traffic._surge_rows[0] is -1, outside"),
        # the metrics' records: of the past, in order
        (
            "metrics",
            lambda st: st["time_s"].__setitem__(st["n"] - 1, 700.0),
            "metrics.time_s[620] is 700.0, outside [0.0, 620.0]",
        ),
        (
            "metrics",
            _set("time_s", 5, 1.0),
            "metrics.time_s[5] is 1.0, below metrics.time_s[4] (4.0); it must be sorted",
        ),
        ("metrics", _set("twin_error", 0, -1.0), "metrics.twin_error[0] is -1.0, outside"),
        # the task log: records of a fixed shape, ids in range, times in order and past
        ("task_log", _row((7, 0, 1, 0.0, 1.0, 2.0, 0)), ": cav is 7, outside [0, 3)"),
        ("task_log", _row((0, 99, 1, 0.0, 1.0, 2.0, 0)), ": pickup_node is 99, outside [0, 28)"),
        ("task_log", _row((0, 0, 1)), "must be a tuple ('cav', 'pickup_node', 'dropoff_node',"),
        ("task_log", _row((0, 0, 1, 10.0, 5.0, 20.0, 0)), "start_s <= pickup_s <= dropoff_s"),
        ("task_log", _row((0, 0, 1, 10.0, 15.0, 700.0, 0)), "<= the clock t = 620.0"),
        ("task_log", _row((0, 0, 1, 10.0, 15.0, 20.0, 9)), ": phase is 9, outside [0, 3)"),
    ],
)
def test_values_outside_their_documented_ranges_are_refused(drawn, path, edit, words):
    cfg, snap, target = drawn
    bad = copy.deepcopy(snap)
    edit(_state(bad, path))
    _refused(target, bad, words)


def test_the_real_snapshots_pass_every_check(drawn, booked, scripted, delayed):
    """Snapshots as the simulator takes them load: at the fixtures' times, and at the end of
    an episode and beyond it (Simulator.run may run past the horizon)."""
    for _, snap, target in (drawn, booked, scripted, delayed):
        target.load_state_dict(snap)
        target.reset(1)
        target.run(30.0)
    cfg, _, target = drawn
    sim = Simulator(cfg)
    sim.reset(5)
    sim.run(cfg.horizon_s + 30.0)
    target.load_state_dict(sim.state_dict())
    target.reset(1)
    target.run(30.0)


@pytest.fixture(scope="module")
def booked():
    """On demand, at t = 600 s: requests booked, assigned, picked up and delivered."""
    cfg = load_config("campus_on_demand")
    sim = Simulator(cfg)
    sim.reset(5)
    sim.run(600.0)
    assert sim.service.book.n > 5
    target = Simulator(cfg)
    target.reset(1)
    target.run(30.0)
    return cfg, sim.state_dict(), target


def _col(name, i, value):
    def edit(st):
        st["_cols"][name][i] = value

    return edit


@pytest.mark.parametrize(
    "path, edit, words",
    [
        (
            "service.book",
            _col("request_s", 0, 700.0),
            "service.book._cols['request_s'][0] is 700.0, outside [0.0, 600.0] (up to the"
            " snapshot's clock t)",
        ),
        ("service.book", _col("earliest_s", 1, 1e6), "earliest_s'][1] is 1000000.0, outside"),
        ("service.book", _col("max_wait_s", 2, 0.0), "max_wait_s'][2] is 0.0, outside (0.0, inf]"),
        ("service.book", _col("pickup_s", 0, 9999.0), "['pickup_s'][0] is 9999.0, outside"),
        ("service.book", _col("dropped_s", 0, -1.0), "['dropped_s'][0] is -1.0, outside"),
        ("service.book", _col("request_id", 0, 500), "['request_id'][0] is 500, outside [0, "),
        ("service", _put("next_dispatch_s", -1.0), "service.next_dispatch_s is -1.0, outside"),
    ],
)
def test_the_request_book_keeps_its_ranges(booked, path, edit, words):
    cfg, snap, target = booked
    bad = copy.deepcopy(snap)
    edit(_state(bad, path))
    _refused(target, bad, words)


def test_the_padding_after_the_rows_in_use_is_not_read(booked):
    """A count says how many rows are in use: the rows after it may hold anything finite."""
    cfg, snap, target = booked
    good = copy.deepcopy(snap)
    n = _state(good, "service.book")["n"]
    _state(good, "service.book")["_cols"]["max_wait_s"][n:] = 0.0  # (0, inf] for rows in use
    target.load_state_dict(good)
    _state(good, "service.book")["_cols"]["max_wait_s"][n - 1] = 0.0
    _refused(target, good, f"['max_wait_s'][{n - 1}] is 0.0, outside (0.0, inf]")


@pytest.fixture(scope="module")
def scripted():
    cfg = load_config("poc_cooperative")
    sim = Simulator(cfg)
    sim.reset(0)
    sim.run(60.0)
    target = Simulator(cfg)
    target.reset(1)
    return cfg, sim.state_dict(), target


def _next(edit):
    def go(st):
        edit(st["_next"])

    return go


@pytest.mark.parametrize(
    "edit, words",
    [
        (_next(lambda d: d.__setitem__(0, -1)), "snapshot: tasks_source._next[0] is -1, outside"),
        (_next(lambda d: d.__setitem__(0, 99)), "tasks_source._next[0] is 99, but CAV 0 has"),
        (_next(lambda d: d.__setitem__(7, 0)), "snapshot: tasks_source._next has unknown key(s) 7"),
        (_next(lambda d: d.pop(1)), "snapshot: tasks_source._next lacks the key(s) 1"),
    ],
)
def test_scripted_trips_keep_their_keys_and_ranges(scripted, edit, words):
    cfg, snap, target = scripted
    bad = copy.deepcopy(snap)
    edit(_state(bad, "tasks_source"))
    _refused(target, bad, words)


@pytest.fixture(scope="module")
def delayed():
    """Sensing with a 3 s delay: observations in flight in the twin's queue."""
    cfg = load_config("paper_campus", {"sensing": {"delay_s": 3.0}})
    sim = Simulator(cfg)
    sim.reset(0)
    sim.run(60.0)
    assert len(sim.twin._queue) >= 2
    target = Simulator(cfg)
    target.reset(1)
    return cfg, sim.state_dict(), target


def _entry(k, edit):
    def go(st):
        q = list(st["_queue"])
        q[k] = edit(q[k])
        st["_queue"] = type(st["_queue"])(q)

    return go


@pytest.mark.parametrize(
    "edit, words",
    [
        (_entry(0, lambda e: e[:3]), "twin._queue[0] must be a tuple (arrival_s, observed_s,"),
        (_entry(0, lambda e: (e[0], e[1], e[2], -e[3] - 1)), "holds a density that is negative"),
        (
            _entry(0, lambda e: (e[0] + 9, e[1] + 7, e[2], e[3])),
            "observed at 65.0 s, after the clock",
        ),
        (_entry(0, lambda e: (e[1] - 1, e[1], e[2], e[3])), "0 <= observed_s <= arrival_s"),
        (_entry(1, lambda e: (e[0] - 5, e[0] - 5, e[2], e[3])), "before the record ahead of it"),
        (_entry(0, lambda e: (e[0], e[1], e[2], e[3][:1])), "a float array beside it"),
    ],
)
def test_the_twins_data_in_flight_keeps_its_shape(delayed, edit, words):
    cfg, snap, target = delayed
    bad = copy.deepcopy(snap)
    edit(_state(bad, "twin"))
    _refused(target, bad, words)


# ------------------------------------------------------------------ unknown keys


@pytest.mark.parametrize(
    "edit, words",
    [
        (
            lambda s: s.__setitem__("extra", 1),
            "simulator snapshot has unknown key(s) ['extra'] (an edited snapshot?)",
        ),
        (
            lambda s: s["objects"]["fleet"].__setitem__("extra", 1),
            "snapshot: object 'fleet' has unknown key(s) ['extra']",
        ),
        (
            lambda s: _state(s, "")["rngs"].pop("fleet"),
            "snapshot: rngs lacks the key(s) 'fleet'",
        ),
        (
            lambda s: _state(s, "")["rngs"].__setitem__("weather", 1),
            "snapshot: rngs has unknown key(s) 'weather'",
        ),
        (
            lambda s: _rng_state(lambda d: d.__setitem__("extra", 1))(_state(s, "traffic")),
            "snapshot: traffic.rng holds a malformed PCG64 state (unknown key(s) ['extra'])",
        ),
        (
            lambda s: _rng_state(lambda d: d["state"].__setitem__("x", 1))(_state(s, "traffic")),
            "traffic.rng holds a malformed PCG64 state (unknown key(s) ['state.x'])",
        ),
        (
            lambda s: _rng_state(lambda d: d["state"].pop("inc"))(_state(s, "traffic")),
            "traffic.rng holds a malformed PCG64 state (no key(s) ['state.inc'])",
        ),
        (
            lambda s: s["config"]["routing"].__setitem__("x", 1),
            "its config does not match its config fingerprint (an edited snapshot?): differing"
            " fields routing.x (1 in the snapshot, '<unset>' here)",
        ),
        (
            lambda s: s["config"]["simulator"].__setitem__("x", 1),
            "differing fields simulator.x (1 in the snapshot, '<unset>' here)",
        ),
        (
            lambda s: s["config"]["routing"].__setitem__("beta", 0.3),
            "differing fields routing.beta (0.3 in the snapshot, 0.05 here)",
        ),
    ],
)
def test_unknown_and_missing_keys_are_named(sim_snap, edit, words):
    bad = copy.deepcopy(sim_snap)
    edit(bad)
    target = Simulator("paper_campus")
    _refused(target, bad, words)


def test_a_snapshot_moves_between_engines(sim_snap):
    """The engine's section may hold another value (numba here, numpy there): not a field."""
    other = copy.deepcopy(sim_snap)
    other["config"]["simulator"]["kernels"] = "numpy"
    Simulator("paper_campus").load_state_dict(other)


def test_env_and_single_agent_snapshots_refuse_unknown_keys():
    env = carshare_env.parallel_env("grid_small", horizon_s=120)
    env.reset(seed=0)
    snap = env.state_dict()
    with pytest.raises(ValueError, match=r"^env snapshot has unknown key\(s\) \['extra'\]"):
        env.load_state_dict({**snap, "extra": 1})
    bad = copy.deepcopy(snap)
    bad["np_random"]["extra"] = 1
    with pytest.raises(ValueError, match=r"env.np_random's state must be a dict with the keys"):
        env.load_state_dict(bad)
    bad = copy.deepcopy(snap)
    bad["np_random"]["state"]["extra"] = 1
    with pytest.raises(ValueError, match=r"env.np_random holds a malformed PCG64 state \(unknown"):
        env.load_state_dict(bad)
    view = CarShareSingleAgentEnv("grid_small", horizon_s=120)
    view.reset(seed=0)
    single = view.state_dict()
    with pytest.raises(ValueError, match=r"^single-agent snapshot has unknown key\(s\) \['x'\]"):
        view.load_state_dict({**single, "x": 1})
    with pytest.raises(ValueError, match=r"single-agent np_random_seed must be an int or None"):
        view.load_state_dict({**single, "np_random_seed": "7"})
    view.load_state_dict(single)
