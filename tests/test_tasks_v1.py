"""The ``carshare-v1`` suite: the five v0 tasks where the policy routes every CAV and the
observation carries each exit route's prior risk, AoI, density and jam age
(``observation.features: route_risk``); the v0 tasks stay as they were; the observation reads
no ground truth and its memory travels in snapshots; the reference's incident model, moved
to ``carshare_env/envs/incident_model.py``, acts as before."""

from __future__ import annotations

import copy
import hashlib
import pickle
import sys

import numpy as np
import pytest

import carshare_env
from carshare_env.benchmark import SUITES, suite_tasks
from carshare_env.config import ConfigError, dotted_items, load_config
from carshare_env.envs.masks import with_mask
from carshare_env.envs.observations import obs_size
from carshare_env.envs.parallel import CarShareParallelEnv
from carshare_env.envs.route_risk import (
    RISK_GLOBAL_FEATURES,
    RISK_SLOT_FEATURES,
    RouteRisk,
    neighbour_pairs,
    route_risk_size,
)
from carshare_env.evaluation.policy import make_policy
from carshare_env.evaluation.runner import with_policy_overrides

V0 = SUITES["carshare-v0"]
V1 = SUITES["carshare-v1"]
# what a v1 task changes of its v0 task, and nothing else
DERIVED = {
    "name",
    "env.transport_control",
    "observation.features",
    "task.id",
    "task.version",
    "task.test_episodes",
    "task.description",
}


# ---------------------------------------------------------------------- the suite


def test_v1_tasks_are_the_v0_tasks_with_only_the_v1_fields_changed():
    assert len(V1) == len(V0) == 5
    for (v0_name, v0), (v1_name, v1) in zip(suite_tasks("carshare-v0"), suite_tasks("carshare-v1")):
        assert v1_name == f"{v0_name}_v1" and v1.name == v1_name
        a, b = dotted_items(v0.model_dump(mode="json")), dotted_items(v1.model_dump(mode="json"))
        changed = {k for k in a.keys() | b.keys() if a.get(k) != b.get(k)}
        assert changed == DERIVED, v1_name
        assert v1.task.id == v0.task.id.removesuffix("-v0") + "-v1" and v1.task.version == 1
        assert v1.task.test_episodes == 100 and v1.task.tuned_beta == v0.task.tuned_beta
        assert v1.env.transport_control == "policy" and v1.observation.features == "route_risk"
        # the v0 task as it was: the loaded phase on the autopilot, the 58-feature observation
        assert v0.env.transport_control == "autopilot" and v0.observation.features == "base"
        assert v0.task.version == 0 and v0.task.test_episodes == 50


def test_v1_ids_are_registered_beside_the_v0_ids():
    import gymnasium
    import pettingzoo

    for name in V0 + V1:
        task_id = load_config(name).task.id
        assert task_id in gymnasium.registry and task_id in pettingzoo.parallel_registry
    env = gymnasium.make("carshare_env/Campus-Incidents-v1")
    assert env.unwrapped.par.config.name == "campus_incidents_v1"
    assert env.observation_space["observation"].shape == (obs_size(6) + route_risk_size(6),)
    env.close()
    v0 = gymnasium.make("carshare_env/Campus-Incidents-v0")
    assert v0.observation_space["observation"].shape == (58,)
    v0.close()


def test_extends_derives_a_scenario_and_refuses_bad_parents(tmp_path):
    child = tmp_path / "child.yaml"
    child.write_text("extends: grid_small\nfleet: {n_cavs: 2}\n")
    cfg = load_config(str(child))
    base = load_config("grid_small")
    assert cfg.name == "child" and cfg.fleet.n_cavs == 2
    assert cfg.network == base.network and cfg.fleet.dwell_s == base.fleet.dwell_s
    for bad, match in (
        ("extends: no_such_scenario\n", "unknown scenario 'no_such_scenario'"),
        ("extends: [grid_small]\n", "field 'extends' must name a shipped scenario"),
        ("extends: grid_small.yaml\n", "field 'extends' must name a shipped scenario"),
    ):
        child.write_text(bad)
        with pytest.raises(ConfigError, match=match):
            load_config(str(child))
    child.write_text("extends: grid_small\nfleet: {n_cavz: 2}\n")
    with pytest.raises(ConfigError, match="n_cavz"):
        load_config(str(child))


# ---------------------------------------------------------------------- the observation


def _v1(name="campus_incidents_v1", **overrides):
    return CarShareParallelEnv(config=load_config(name, overrides or None))


def _play(env, seed, steps=None, each=None):
    """One episode (or ``steps``) of random legal actions; ``each(env, obs)`` after every
    observation. Returns the observations."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    out, n = [obs], 0
    while env.agents and (steps is None or n < steps):
        if each is not None:
            each(env, obs)
        acts = {a: int(rng.choice(np.flatnonzero(o["action_mask"]))) for a, o in obs.items()}
        obs, *_ = env.step(acts)
        if obs:
            out.append(obs)
        n += 1
    return out


def test_route_risk_appends_its_columns_after_the_unchanged_base_features():
    short = {"horizon_s": 600}
    base = _play(_v1(observation={"features": "base"}, **short), seed=1001)
    env = _v1(**short)
    risk = _play(env, seed=1001)
    size = 58 + 6 * len(RISK_SLOT_FEATURES) + len(RISK_GLOBAL_FEATURES)
    assert size == 108 == env.observation_space("cav_0")["observation"].shape[0]
    assert len(base) == len(risk) > 10
    space = env.observation_space("cav_0")
    slot = np.zeros(size - 58, bool)
    slot[: 6 * len(RISK_SLOT_FEATURES)] = True
    filled = np.zeros(len(RISK_SLOT_FEATURES), bool)
    for ob, orr in zip(base, risk):
        for a in ob:
            np.testing.assert_array_equal(ob[a]["observation"], orr[a]["observation"][:58])
            assert orr[a] in space
            extra = orr[a]["observation"][58:]
            if ob[a]["observation"][5] == 0:  # no decision: no slot features
                assert not extra[slot].any()
            cols = extra[slot].reshape(6, -1)
            legal = orr[a]["action_mask"][1:] == 1
            filled |= (cols[legal] > 0).any(0) & (cols[legal] < 1).any(0)
    assert filled.all(), dict(zip(RISK_SLOT_FEATURES, filled))  # every feature varies


def _exits(env):
    sim = env.sim
    legal = sim.router.legal_by_edge[sim.cav_edge]
    exits = np.full((sim.n_cavs, 6), -1)
    exits[:, : legal.shape[1]] = legal
    return np.arange(sim.n_cavs), exits


def test_prior_risk_comes_from_the_references_model_and_vanishes_on_fresh_edges():
    env = _v1()
    _play(env, seed=1000, steps=40)
    sim, risk = env.sim, env.obs_builder.route
    assert isinstance(risk, RouteRisk)
    policy = make_policy("informed_aoi_shortest_path")
    from carshare_env.envs.incident_model import IncidentModel

    reference = IncidentModel(env.twin_view())
    np.testing.assert_array_equal(risk.model.rate, reference.rate)  # the same law
    assert sys.modules[type(policy).__module__].IncidentModel is IncidentModel
    sim.twin.u_prime[:] = sim.t  # every edge seen now: nothing unseen can stand
    assert not risk.edge_features()["prior_risk"].any()
    sim.twin.u_prime[:] = 0.0  # nothing seen since the start: the prior on demand edges
    p = risk.edge_features()["prior_risk"]
    used = np.asarray(env.twin_view().placement_weights()) > 0
    assert p[used & ~sim.twin.rsu_covered].min() > 0 and not p[sim.twin.rsu_covered].any()
    cavs, exits = _exits(env)
    out = risk.build(cavs, exits)
    has = sim.fleet.target() >= 0
    cols = out[:, : 6 * len(RISK_SLOT_FEATURES)].reshape(sim.n_cavs, 6, -1)
    assert (cols[has][exits[has] >= 0][:, 0] > 0).all()  # route_prior_risk on every route
    assert out[0, -1] == pytest.approx(p.mean())


def test_jam_age_counts_from_the_first_jammed_look_and_reaches_the_neighbours():
    env = _v1()
    _play(env, seed=1000, steps=40)
    sim, risk = env.sim, env.obs_builder.route
    net, twin = sim.net, sim.twin
    cavs, exits = _exits(env)
    i = int(np.flatnonzero(sim.fleet.target() >= 0)[0])
    exit_edge = int(exits[i][exits[i] >= 0][0])
    twin.k_hat[:] = 0.0
    twin.u_prime[:] = sim.t
    risk.reset()
    risk.build(cavs, exits)  # a free look at every edge
    sim.t += 30.0
    twin.k_hat[exit_edge] = net.k_max_vpm[exit_edge]  # the exit edge seen jammed, now
    twin.u_prime[exit_edge] = sim.t
    first = risk.build(cavs, exits)
    sim.t += 60.0  # 60 s later, the jam's estimate not renewed
    later = risk.build(cavs, exits)
    col = list(exits[i]).index(exit_edge) * len(RISK_SLOT_FEATURES)
    age = RISK_SLOT_FEATURES.index("route_jam_age")
    density = RISK_SLOT_FEATURES.index("route_density")
    scale = env.config.env.time_scale_s
    seen = risk.memory.first_seen_s[exit_edge]
    assert sim.t - 90.0 < seen <= sim.t - 60.0
    assert first[i, col + age] == pytest.approx((sim.t - 60 - seen) / (sim.t - 60 - seen + scale))
    assert later[i, col + age] == pytest.approx((sim.t - seen) / (sim.t - seen + scale))
    assert later[i, col + density] == 1.0
    # on the edges around the jam it is a neighbour's jam: the near features carry it
    src, nb = neighbour_pairs(net)
    near = set(src[nb == exit_edge].tolist())
    rev = int(net.reverse_edge[exit_edge])
    assert rev < 0 or rev in near
    assert near, "an edge of the campus has neighbours"
    jam_edges = risk.neighbour_features(risk.edge_features())["jam_age_s"]
    assert np.isfinite(jam_edges[list(near)]).all()
    assert not np.isfinite(np.delete(jam_edges, list(near))).any()


# ---------------------------------------------------------------------- no ground truth


def _perturb_truth(sim, rng):
    tr, d = sim.traffic, sim.disruptions
    saved = (tr.counts.copy(), tr.speed_mps.copy(), d.inc_edges.copy(), d.inc_start_s.copy())
    tr.counts[:] = rng.integers(0, 30, len(tr.counts))
    tr.speed_mps[:] = rng.uniform(0.5, 20.0, len(tr.speed_mps))
    d.inc_edges[:] = rng.integers(-1, sim.net.num_edges, d.inc_edges.shape)
    d.inc_start_s[:] = rng.uniform(0, 2000, len(d.inc_start_s))
    return saved


def _restore_truth(sim, saved):
    tr, d = sim.traffic, sim.disruptions
    tr.counts[:], tr.speed_mps[:], d.inc_edges[:], d.inc_start_s[:] = saved


def test_the_v1_observation_does_not_change_with_the_truth_behind_the_same_twin():
    rng = np.random.default_rng(0)
    checked = []

    def compare(env, obs):
        b, sim = env.obs_builder, env.sim
        deciding = env._deciding
        memory = copy.deepcopy(b.route_risk.state_dict())
        twin = (sim.twin.k_hat.copy(), sim.twin.u_prime.copy())
        want = b.build(deciding, env._masks, env._exits[deciding])
        np.testing.assert_array_equal(want, env._obs_matrix)  # a second look changes nothing
        saved = _perturb_truth(sim, rng)
        b.route_risk.load_state_dict(copy.deepcopy(memory))
        got = b.build(deciding, env._masks, env._exits[deciding])
        _restore_truth(sim, saved)
        b.route_risk.load_state_dict(memory)
        assert np.array_equal(sim.twin.k_hat, twin[0]) and np.array_equal(sim.twin.u_prime, twin[1])
        np.testing.assert_array_equal(want, got)
        checked.append(len(deciding))

    _play(_v1(horizon_s=900), seed=1001, each=compare)
    assert len(checked) > 20 and sum(checked) > 20


class _Unreadable:
    def __init__(self, name):
        self._name = name

    def __getattr__(self, attr):
        raise AssertionError(f"ground truth read by the route-risk features: sim.{self._name}")


def test_the_route_risk_features_never_read_the_traffic_or_the_disruptions():
    env = _v1(horizon_s=600)
    builds = []
    real = env.obs_builder.route.build

    def guarded(deciding, exits):
        sim = env.sim
        held = sim.__dict__["traffic"], sim.__dict__["disruptions"]
        sim.__dict__["traffic"], sim.__dict__["disruptions"] = map(
            _Unreadable, ("traffic", "disruptions")
        )
        try:
            out = real(deciding, exits)
        finally:
            sim.__dict__["traffic"], sim.__dict__["disruptions"] = held
        builds.append(len(deciding))
        return out

    env.obs_builder.route.build = guarded
    _play(env, seed=1002)
    assert len(builds) > 20 and sum(builds) > 10


# ---------------------------------------------------------------------- snapshots


def test_the_jam_memory_travels_in_env_snapshots():
    env = _v1(horizon_s=900)
    rng = np.random.default_rng(3)
    obs, _ = env.reset(seed=1003)
    while env.sim.t < 500 or not env.obs_builder.route_risk.memory.open.any():
        obs = env.step(
            {a: int(rng.choice(np.flatnonzero(o["action_mask"]))) for a, o in obs.items()}
        )[0]
    snap = env.state_dict()
    assert snap["observation_memory"]["first_seen_s"].shape == (env.sim.net.num_edges,)
    actions, first = [], []
    while env.agents:
        act = {a: int(rng.choice(np.flatnonzero(o["action_mask"]))) for a, o in obs.items()}
        actions.append(act)
        obs = env.step(act)[0]
        first.append({a: o["observation"].tobytes() for a, o in obs.items()})
    fresh = CarShareParallelEnv(config=env.config)
    fresh.load_state_dict(pickle.loads(pickle.dumps(snap)))
    again = [
        {a: o["observation"].tobytes() for a, o in fresh.step(act)[0].items()} for act in actions
    ]
    assert again == first
    # without the memory (a fresh memory) the jam ages differ: the snapshot must carry it
    blank = CarShareParallelEnv(config=env.config)
    blank.load_state_dict(pickle.loads(pickle.dumps(snap)))
    blank.obs_builder.route_risk.reset()
    other = [
        {a: o["observation"].tobytes() for a, o in blank.step(act)[0].items()} for act in actions
    ]
    assert other != first


def test_a_snapshot_with_a_bad_or_missing_memory_is_refused_before_anything_is_written():
    env = _v1(horizon_s=300)
    env.reset(seed=1)
    env.step({})
    snap = env.state_dict()
    t = env.sim.t
    for edit, match in (
        (lambda s: s.update(observation_memory=None), "observation_memory is absent"),
        (lambda s: s["observation_memory"].pop("first_seen_s"), "missing 'first_seen_s'"),
        (
            lambda s: s["observation_memory"].update(last_jam_s=np.zeros(3)),
            r"last_jam_s must be a float array of shape",
        ),
        (lambda s: s["observation_memory"].update(threshold=0.7), "threshold is 0.7"),
    ):
        bad = copy.deepcopy(snap)
        edit(bad)
        target = _v1(horizon_s=300)
        with pytest.raises(ValueError, match=match):
            target.load_state_dict(bad)
        assert target.sim.t == 0.0 and not target.agents
    assert env.sim.t == t
    v0 = carshare_env.parallel_env("campus_incidents", horizon_s=300)
    v0.reset(seed=1)
    assert v0.state_dict()["observation_memory"] is None


# ---------------------------------------------------------------------- the moved model


def _reference_run(scenario, seed, horizon):
    """Total deliveries and a hash of every action of ``informed_aoi_shortest_path``."""
    pol = make_policy("informed_aoi_shortest_path")
    # the pins were measured with the config's default prior_scale (1), before the task files
    # took the value tuned on train seeds (0.5); the other parameters are the defaults
    over = {"horizon_s": horizon, "routing": {"informed": {"prior_scale": 1.0}}}
    cfg = with_policy_overrides(load_config(scenario, over), {"p": pol})
    env = CarShareParallelEnv(config=cfg)
    obs, infos = env.reset(seed=seed)
    pol.reset(seed)
    h = hashlib.sha256()
    while env.agents:
        obs = {a: with_mask(o, infos.get(a)) for a, o in obs.items()}
        deciding = [a for a in env.agents if obs[a]["action_mask"][1:].any()]
        actions = {}
        if deciding:
            batch = {k: np.stack([obs[a][k] for a in deciding]) for k in obs[deciding[0]]}
            acts, _ = pol.predict(batch, env=env, agents=deciding)
            actions = dict(zip(deciding, map(int, acts)))
            h.update(np.asarray(acts, np.int64).tobytes())
        obs, _, _, _, infos = env.step(actions)
    return env.sim.summary()["total_tasks"], h.hexdigest()[:16]


@pytest.mark.parametrize(
    ("scenario", "seed", "horizon", "pinned"),
    [
        # measured at 77356ab, before IncidentModel moved out of baselines/
        ("campus_incidents", 1001, 900.0, (6, "b005f5477c28b2a1")),
        ("campus_on_demand_incidents", 1003, 900.0, (5, "e7eb7d6952ee6f59")),
    ],
)
def test_the_reference_acts_as_before_its_model_moved(scenario, seed, horizon, pinned):
    assert _reference_run(scenario, seed, horizon) == pinned


def test_the_v1_table_is_current():
    """scripts/benchmark_v1_table.py, run on the committed runs, writes the committed table."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "benchmark_v1_table.py"
    spec = importlib.util.spec_from_file_location("benchmark_v1_table", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--check"]) == 0, "rerun scripts/benchmark_v1_table.py"


@pytest.mark.parametrize("policy", ["aoi_shortest_path", "perfect_info_aoi_shortest_path"])
def test_the_headroom_references_deliver_the_same_on_v0_and_v1(policy):
    """On v1 the loaded CAVs decide, and the rule's answer is the autopilot's next hop: the two
    references of the headroom play the v0 episode."""
    from carshare_env.evaluation.runner import run_episode

    short = {"horizon_s": 700}
    v0 = run_episode(load_config("campus_incidents", short), policy, 7)
    v1 = run_episode(load_config("campus_incidents_v1", short), policy, 7)
    assert v1.summary["total_tasks"] == v0.summary["total_tasks"] > 0
    assert v1.summary == v0.summary
