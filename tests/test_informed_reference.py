"""The partial-information reference ``informed_aoi_shortest_path``: it reads only the twin view
(never the true traffic or the disruptions), routes loaded CAVs too, its jam memory and prior
follow the task's config, and its parameters are a typed config section."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from carshare_env.config import ConfigError, load_config
from carshare_env.core.fleet import TO_DROPOFF
from carshare_env.core.simulator import Simulator
from carshare_env.envs.jam_memory import JamMemory, alive_integral, jam_survival
from carshare_env.envs.masks import with_mask
from carshare_env.envs.parallel import CarShareParallelEnv
from carshare_env.evaluation.policy import make_policy
from carshare_env.evaluation.runner import with_policy_overrides

NAME = "informed_aoi_shortest_path"
TRUTH = ("traffic", "disruptions", "_meso", "_loop_inputs")


class _Guard:
    armed = False


def _truth(name):
    def get(self):
        if _Guard.armed:
            raise AssertionError(f"ground truth read during a decision: sim.{name}")
        return self.__dict__[name]

    def put(self, value):
        self.__dict__[name] = value

    return property(get, put)


class GuardedSimulator(Simulator):
    """The simulator with its true traffic and disruptions unreadable while armed."""

    def sensor_counts(self):
        if _Guard.armed:
            raise AssertionError("ground truth read during a decision: sim.sensor_counts()")
        return super().sensor_counts()

    def disruptions_table(self):
        if _Guard.armed:
            raise AssertionError("ground truth read during a decision: sim.disruptions_table()")
        return super().disruptions_table()


for _name in TRUTH:
    setattr(GuardedSimulator, _name, _truth(_name))


def _env(scenario="campus_incidents", policy=NAME, **sets):
    pol = make_policy(policy)
    cfg = with_policy_overrides(load_config(scenario, sets or None), {policy: pol})
    return CarShareParallelEnv(config=cfg), pol


def _decisions(env, pol, seed, guard=False, each=None):
    """Run one episode with ``pol`` for every CAV; ``each(batch, deciding)`` before each
    decision's predict. Returns the number of decisions of loaded CAVs."""
    obs, infos = env.reset(seed=seed)
    pol.reset(seed)
    loaded = 0
    while env.agents:
        obs = {a: with_mask(o, infos.get(a)) for a, o in obs.items()}
        deciding = [a for a in env.agents if obs[a]["action_mask"][1:].any()]
        actions = {}
        if deciding:
            batch = {k: np.stack([obs[a][k] for a in deciding]) for k in obs[deciding[0]]}
            if each is not None:
                each(batch, deciding)
            _Guard.armed = guard
            try:
                acts, _ = pol.predict(batch, env=env, agents=deciding)
            finally:
                _Guard.armed = False
            loaded += sum(
                env.sim.fleet.phase[env.possible_agents.index(a)] == TO_DROPOFF for a in deciding
            )
            actions = dict(zip(deciding, map(int, acts)))
        obs, _, _, _, infos = env.step(actions)
    return loaded


def test_it_never_reads_the_truth_over_an_episode():
    env, pol = _env()
    env.sim.__class__ = GuardedSimulator

    def no_disruptions():
        if _Guard.armed:
            raise AssertionError("ground truth read during a decision: env.disruptions()")
        return []

    env.disruptions = no_disruptions
    loaded = _decisions(env, pol, seed=1003, guard=True)
    assert loaded > 0  # loaded CAVs were routed by the policy too
    assert env.sim.summary()["total_tasks"] > 0
    # the guard bites: the oracle reads true speeds and fails under it
    oracle = make_policy("oracle_shortest_path")
    with pytest.raises(AssertionError, match="ground truth"):
        _decisions(env, oracle, seed=1003, guard=True)


def test_its_actions_do_not_change_with_the_truth_behind_the_same_twin():
    env, pol = _env()
    rng = np.random.default_rng(0)
    checked = []

    def perturb_and_compare(batch, deciding):
        twin = copy.deepcopy((env.sim.twin.k_hat, env.sim.twin.u_prime))
        mine = copy.deepcopy(pol)
        want, _ = mine.predict(batch, env=env, agents=deciding)
        tr, d = env.sim.traffic, env.sim.disruptions
        saved = (tr.counts.copy(), tr.speed_mps.copy(), d.inc_edges.copy(), d.inc_start_s.copy())
        tr.counts[:] = rng.integers(0, 30, len(tr.counts))
        tr.speed_mps[:] = rng.uniform(0.5, 20.0, len(tr.speed_mps))
        d.inc_edges[:] = rng.integers(-1, env.sim.net.num_edges, d.inc_edges.shape)
        d.inc_start_s[:] = rng.uniform(0, 2000, len(d.inc_start_s))
        other = copy.deepcopy(pol)
        got, _ = other.predict(batch, env=env, agents=deciding)
        tr.counts[:], tr.speed_mps[:], d.inc_edges[:], d.inc_start_s[:] = saved
        assert np.array_equal(env.sim.twin.k_hat, twin[0])
        assert np.array_equal(env.sim.twin.u_prime, twin[1])
        assert np.array_equal(want, got)
        checked.append(len(deciding))

    _decisions(env, pol, seed=1001, each=perturb_and_compare)
    assert len(checked) > 20


def test_the_view_is_read_only_and_holds_no_truth():
    env, _ = _env()
    env.reset(seed=1000)
    env.step({})
    view = env.twin_view()
    for name in (
        "k_hat",
        "last_seen_s",
        "aoi_s",
        "rsu_covered",
        "cav_edge",
        "phase",
        "target",
        "length_m",
        "t_free_s",
        "reverse_edge",
        "out_edges",
    ):
        arr = getattr(view, name)
        assert not arr.flags.writeable, name
        with pytest.raises(ValueError):
            arr[0] = arr[0]
    assert not view.placement_weights().flags.writeable
    for name in ("traffic", "disruptions", "sim", "_router_traffic"):
        assert not hasattr(view, name)
    assert np.array_equal(view.k_hat, env.sim.twin.k_hat)
    assert np.array_equal(view.cav_edge, env.sim.cav_edge)
    assert view.t == env.sim.t


def test_the_evaluator_runs_it_with_transport_control_policy():
    pol = make_policy(NAME)
    base = load_config("campus_incidents")
    assert base.env.transport_control == "autopilot"
    assert with_policy_overrides(base, {NAME: pol}).env.transport_control == "policy"
    # the ablation keeps the override but routes loaded CAVs on the twin's latest data
    cfg = load_config("campus_incidents", {"routing": {"informed": {"loaded": "rule"}}})
    assert cfg.routing.informed.loaded == "rule"


def test_its_parameters_are_a_typed_config_section():
    with pytest.raises(ConfigError, match="prior_scal"):
        load_config("campus_incidents", {"routing": {"informed": {"prior_scal": 1}}})
    with pytest.raises(ConfigError):
        load_config("campus_incidents", {"routing": {"informed": {"jam_threshold": 1.5}}})
    from carshare_env.evaluation.cli import parse_set

    cfg = load_config("campus_incidents", parse_set(["routing.informed.prior_scale=2.5"]))
    assert cfg.routing.informed.prior_scale == 2.5


def test_jam_memory_opens_on_a_jam_and_closes_on_a_free_observation():
    kmax = np.full(3, 0.15)
    mem = JamMemory(threshold=0.5)
    k = np.array([0.14, 0.01, 0.0])
    mem.update(10.0, k, np.array([10.0, 10.0, 0.0]), kmax)
    assert mem.open.tolist() == [True, False, False]
    assert 0.0 < mem.first_seen_s[0] <= 10.0 and mem.last_jam_s[0] == 10.0
    assert mem.last_free_s[1] == 10.0 and mem.free_before_s[0] == -np.inf
    # the jam observed again later: first seen stays, last seen moves
    first = mem.first_seen_s[0]
    mem.update(30.0, k, np.array([30.0, 10.0, 0.0]), kmax)
    assert mem.first_seen_s[0] == first and mem.last_jam_s[0] == 30.0
    # an unchanged stale estimate is not a new observation
    mem.update(50.0, k, np.array([30.0, 10.0, 0.0]), kmax)
    assert mem.last_jam_s[0] == 30.0
    # edge 1 jams after a free look: its age is bounded by that free observation
    mem.update(60.0, np.array([0.14, 0.13, 0.0]), np.array([30.0, 60.0, 0.0]), kmax)
    assert mem.open[1] and mem.free_before_s[1] == 10.0
    # a free observation closes the jam
    mem.update(70.0, np.array([0.0, 0.13, 0.0]), np.array([70.0, 60.0, 0.0]), kmax)
    assert not mem.open[0] and mem.last_free_s[0] == 70.0
    state = mem.state_dict()
    again = JamMemory()
    again.load_state_dict(copy.deepcopy(state))
    assert all(
        np.array_equal(getattr(again, k), getattr(mem, k), equal_nan=True)
        for k in ("first_seen_s", "last_jam_s", "free_before_s", "last_free_s", "_u")
    )
    # a clock that goes back (a new episode) starts afresh
    mem.update(5.0, np.zeros(3), np.zeros(3), kmax)
    assert not mem.open.any()


def test_jam_survival_follows_the_duration_range():
    lo, hi = 120.0, 300.0
    f = np.array([100.0])
    # observed now: it stands
    assert jam_survival(100.0, f, f, np.array([1.0]), lo, hi)[0] == 1.0
    # a jam first seen just after it began: sure to stand until lo, gone after hi
    p = [jam_survival(t, f, f, np.array([1.0]), lo, hi)[0] for t in (150.0, 320.0, 390.0, 410.0)]
    assert p[0] == pytest.approx(1.0) and p[1] < 1.0 and 0.0 < p[2] < p[1] and p[3] == 0.0
    # a jam of unknown age (long unseen before) dies sooner than one known to be young
    old = jam_survival(250.0, f, f, np.array([300.0]), lo, hi)[0]
    young = jam_survival(250.0, f, f, np.array([1.0]), lo, hi)[0]
    assert old < young
    # the prior's alive integral: a queue begun within the last x seconds stands all of them
    # while x < lo, and at most the mean duration
    assert alive_integral(np.array([60.0]), lo, hi)[0] == pytest.approx(60.0)
    assert alive_integral(np.array([1e4]), lo, hi)[0] == pytest.approx(0.5 * (lo + hi))


def test_the_prior_weights_demand_edges_and_grows_with_aoi():
    from baselines.informed_aoi_shortest_path import IncidentModel

    env, pol = _env()
    env.reset(seed=1000)
    view = env.twin_view()
    m = IncidentModel(view)
    inc = view.config.disruptions.incidents
    # every incident covers about E[edges] * (1 + both_directions) edges
    per_incident = m.rate.sum() * (view.config.horizon_s - 120 - 210) / np.mean(inc.count)
    assert per_incident == pytest.approx(2.0 * 1.5, rel=0.15)
    used = np.asarray(view.placement_weights()) > 0
    assert m.rate[used].mean() > 5 * max(m.rate[~used].mean(), 1e-12)
    lo, hi = inc.duration_s
    h = [m.prior_hazard(t, np.zeros(view.num_edges), lo, hi) for t in (100.0, 300.0, 900.0)]
    assert not h[0].any() and (h[1] <= h[2]).all() and h[2].max() > h[1].max()
    # the policy's weights: never below free flow
    pol.reset(1000)
    w = pol.weights(view)
    assert (w >= np.asarray(view.t_free_s) - 1e-9).all()


def test_the_headroom_table_merges_a_reference_run_only_if_the_rule_reproduces(tmp_path):
    import importlib.util
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "headroom_table.py"
    spec = importlib.util.spec_from_file_location("headroom_table", path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)

    def doc(**totals):
        return {
            "scenario": "campus_incidents",
            "seeds": [0, 1],
            "policies": {
                name: {"per_seed": [{"seed": s, "total_tasks": v} for s, v in enumerate(vals)]}
                for name, vals in totals.items()
            },
        }

    (tmp_path / "reference").mkdir()
    main = tmp_path / "metrics.json"
    main.write_text(
        json.dumps(doc(aoi_shortest_path=[3, 4], perfect_info_aoi_shortest_path=[5, 6]))
    )
    extra = tmp_path / "reference" / "metrics.json"
    extra.write_text(json.dumps(doc(aoi_shortest_path=[3, 4], informed_aoi_shortest_path=[4, 4])))
    merged = script.merged_metrics(main)
    assert set(merged["policies"]) == {
        "aoi_shortest_path",
        "perfect_info_aoi_shortest_path",
        "informed_aoi_shortest_path",
    }
    extra.write_text(json.dumps(doc(aoi_shortest_path=[3, 5], informed_aoi_shortest_path=[4, 4])))
    with pytest.raises(SystemExit, match="differs"):
        script.merged_metrics(main)
