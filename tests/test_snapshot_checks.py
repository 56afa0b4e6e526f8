"""Malformed snapshots: refused with the attribute named, before anything is written."""

from __future__ import annotations

import copy
import pickle
import sys

import numpy as np
import pytest

import carshare_env
from carshare_env.core import snapshot
from carshare_env.core.simulator import Simulator
from carshare_env.core.snapshot_schema import SCHEMA, ArraySpec, check_value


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
    sim = carshare_env.parallel_env("campus_on_demand_incidents").sim
    by_name = {type(obj).__name__: type(obj) for _, obj in snapshot.parts(sim)}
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
        with pytest.raises(ValueError, match=r"service.book._cols has the keys"):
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
