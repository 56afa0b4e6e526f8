"""The analytic baseline policies (``baselines/``), one mechanic per test: what each one
routes on (AoI-weighted twin, latest twin data, static T_free, true speeds, random legal),
that ``aoi_shortest_path`` is the core's autopilot, the registry, and common random
numbers between policies run on the same seed."""

from __future__ import annotations

import math

import networkx as nx
import numpy as np
import pytest

try:  # installable as carshare_baselines; the repo's top-level folder otherwise (PYTHONPATH=.)
    import carshare_baselines as baselines
except ImportError:
    import baselines

from carshare_env.config import load_config
from carshare_env.core.fleet import TO_DROPOFF, TO_PICKUP
from carshare_env.envs import CarShareParallelEnv
from carshare_env.evaluation.policy import Policy, PolicyError, make_policy, policy_names

BASELINE_NAMES = (
    "aoi_shortest_path",
    "shortest_path",
    "free_flow_shortest_path",
    "oracle_shortest_path",
    "random",
    "perfect_info_aoi_shortest_path",
    "aoi_patrol",
    "informed_aoi_shortest_path",
)
ANALYTIC = ("aoi_shortest_path", "shortest_path", "free_flow_shortest_path", "oracle_shortest_path")
BETA = 0.02

# ---------------------------------------------------------------------- a two-route map
# A dead end P feeds the decision node S, so a CAV that starts at P is forced onto P -> S and
# reaches S with exactly two legal exits (the U-turn back to P is not legal):
#   short route S -> A -> T   (2 x 223.6 m)
#   long route  S -> B1 -> B2 -> T   (223.6 + 200 + 223.6 m)
# Every street is two-way, 10 m/s, one lane.
NODES = {
    "P": (-100.0, 0.0),
    "S": (0.0, 0.0),
    "A": (200.0, 100.0),
    "T": (400.0, 0.0),
    "B1": (100.0, -200.0),
    "B2": (300.0, -200.0),
}
STREETS = (("P", "S"), ("S", "A"), ("A", "T"), ("S", "B1"), ("B1", "B2"), ("B2", "T"))
SHORT = (("S", "A"), ("A", "T"))
LONG = (("S", "B1"), ("B1", "B2"), ("B2", "T"))
SPEED_MPS = 10.0


def two_route_graph() -> nx.MultiDiGraph:
    """The map in OSMnx conventions: a projected MultiDiGraph, every attribute a string."""
    g = nx.MultiDiGraph(crs="+proj=utm +zone=54 +ellps=WGS84 +units=m")
    for n, (x, y) in NODES.items():
        g.add_node(n, x=str(x), y=str(y))
    for a, b in STREETS:
        length = math.dist(NODES[a], NODES[b])
        for u, v in ((a, b), (b, a)):
            g.add_edge(u, v, length=str(length), speed_kph=str(SPEED_MPS * 3.6), lanes="1")
    return g


@pytest.fixture(scope="module")
def graphml(tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp("maps") / "two_route.graphml"
    nx.write_graphml(two_route_graph(), path)
    return str(path)


def two_route_env(graphml: str, loaded: bool, incidents: tuple = ()) -> CarShareParallelEnv:
    """One CAV at the dead end P, empty (pickup T) or loaded (drop-off T); no background
    traffic, no RSUs, and a CAV senses only the edge it is on."""
    trip = (
        {"cav": 0, "pickup": "P", "dropoff": "T", "start_loaded": True}
        if loaded
        else {"cav": 0, "pickup": "T", "dropoff": "P"}
    )
    cfg = load_config(
        None,
        {
            "horizon_s": 600,
            "network": {"source": "graphml", "graphml_path": graphml},
            "traffic": {"n_vehicles": 0, "warmup_s": 0, "incidents": list(incidents)},
            "sensing": {"cav_radius_m": 0, "rsus": []},
            "fleet": {"n_cavs": 1, **({} if loaded else {"start_nodes": ["P"]})},
            "demand": {"mode": "scripted", "trips": [trip]},
            "routing": {"beta": BETA},
            "env": {"transport_control": "policy"},
        },
    )
    return CarShareParallelEnv(config=cfg)


def edge(env, u, v) -> int:
    return env.sim.net.edge_index(u, v)


def to_decision_at_s(env, phase: int):
    """Reset, drive P -> S (forced) and return the obs of the decision at S."""
    obs, _ = env.reset(seed=0)
    assert not obs["cav_0"]["action_mask"][1:].any()  # at P: a forced exit, no decision
    obs, *_ = env.step({"cav_0": 0})
    assert env.sim.fleet.phase[0] == phase
    assert env.sim.cav_node(0) == env.sim.net.node_index("S")
    assert set(env._exits[0][env._exits[0] >= 0]) == {edge(env, "S", "A"), edge(env, "S", "B1")}
    return obs


def set_twin(env, edges, k_frac: float, age_s: float) -> None:
    """Twin data of ``edges``: density ``k_frac · k_max``, last update ``age_s`` ago."""
    twin, t = env.sim.twin, env.sim.t
    idx = [edge(env, u, v) for u, v in edges]
    twin.k_hat[idx] = k_frac * env.sim.net.k_max_vpm[idx]
    twin.u_prime[idx] = t - age_s
    env.sim.planner.clear()  # route weights are cached per tick


def chosen_edge(env, obs, policy) -> tuple:
    """The edge (labels) that ``policy`` (a name or an instance) takes for cav_0."""
    pol = make_policy(policy) if isinstance(policy, str) else policy
    batch = {k: obs["cav_0"][k][None] for k in ("observation", "action_mask")}
    actions, _ = pol.predict(batch, None, None, True, env=env, agents=["cav_0"])
    a = int(actions[0])
    assert a >= 1 and obs["cav_0"]["action_mask"][a] == 1
    return env.sim.net.edge_label(env._exits[0, a - 1])


def stale_short_fresh_long(env) -> None:
    """The short route looks jammed on data 1000 s old; the long one is fresh and free."""
    set_twin(env, SHORT, k_frac=0.9, age_s=1000.0)
    set_twin(env, LONG, k_frac=0.0, age_s=0.0)
    assert (env.sim.twin.aoi(env.sim.t)[[edge(env, *e) for e in SHORT]] >= 1000.0).all()


# ---------------------------------------------------------------------- 1. AoI vs latest data


def test_aoi_shortest_path_empty_trusts_stale_jam_less_than_shortest_path(graphml):
    env = two_route_env(graphml, loaded=False)
    obs = to_decision_at_s(env, TO_PICKUP)
    stale_short_fresh_long(env)
    # eq. 2 with β AoI = 20: the stale jam decays to T_free, so the short route wins ...
    assert chosen_edge(env, obs, "aoi_shortest_path") == ("S", "A")
    # ... while β = 0 believes the jam (448 s against 65 s) and takes the long route
    assert chosen_edge(env, obs, "shortest_path") == ("S", "B1")


def test_aoi_shortest_path_loaded_takes_fastest_route_on_latest_data(graphml):
    env = two_route_env(graphml, loaded=True)
    obs = to_decision_at_s(env, TO_DROPOFF)
    stale_short_fresh_long(env)
    # the same twin as above, but with a passenger on board β = 0: as shortest_path
    assert chosen_edge(env, obs, "aoi_shortest_path") == ("S", "B1")
    assert chosen_edge(env, obs, "shortest_path") == ("S", "B1")


# ---------------------------------------------------------------------- 2. = the autopilot


def batch_of(obs, agents):
    return {k: np.stack([obs[a][k] for a in agents]) for k in ("observation", "action_mask")}


@pytest.mark.parametrize("transport_control", ["autopilot", "policy"])
def test_aoi_shortest_path_equals_autopilot_at_every_decision(transport_control):
    env = CarShareParallelEnv("paper_campus", env={"transport_control": transport_control})
    pol = make_policy("aoi_shortest_path")
    obs, _ = env.reset(seed=3)
    decisions, phases = 0, set()
    while env.agents:
        agents = list(env.agents)
        actions, _ = pol.predict(batch_of(obs, agents), None, None, True, env=env, agents=agents)
        deciding = env.sim.pending_decisions()
        if len(deciding):
            auto = env.sim.autopilot(deciding)
            for cav, expected in zip(deciding, auto):
                a = int(actions[cav])
                assert a >= 1, f"no route choice for deciding cav_{cav} at t={env.sim.t}"
                assert env._exits[cav, a - 1] == expected, f"cav_{cav} at t={env.sim.t}"
                phases.add(int(env.sim.fleet.phase[cav]))
            decisions += len(deciding)
        idle = np.setdiff1d(np.arange(len(agents)), deciding)
        assert (actions[idle] == 0).all()  # no decision: the no-op
        obs, *_ = env.step({a: int(x) for a, x in zip(agents, actions)})
    assert decisions > 20
    assert phases == ({TO_PICKUP} if transport_control == "autopilot" else {TO_PICKUP, TO_DROPOFF})


def run_episode(policy, seed, **overrides):
    """(per-step (t, CAV edges), task table, mean-AoI series) of one episode; policy None =
    no-op."""
    env = CarShareParallelEnv("paper_campus", **overrides)
    pol = None if policy is None else make_policy(policy)
    obs, _ = env.reset(seed=seed)
    trajectory = []
    while env.agents:
        agents = list(env.agents)
        if pol is None:
            actions = np.zeros(len(agents), np.int64)
        else:
            actions, _ = pol.predict(
                batch_of(obs, agents), None, None, True, env=env, agents=agents
            )
        obs, *_ = env.step({a: int(x) for a, x in zip(agents, actions)})
        trajectory.append((env.sim.t, env.sim.cav_edge.copy()))
    return trajectory, env.sim.task_log.table(), env.sim.metrics.as_dict()["mean_aoi_s"].copy()


def test_aoi_shortest_path_trajectory_equals_noop():
    overrides = {"env": {"transport_control": "policy"}}
    traj_a, tasks_a, aoi_a = run_episode("aoi_shortest_path", 5, **overrides)
    traj_n, tasks_n, aoi_n = run_episode(None, 5, **overrides)
    assert len(tasks_a["cav"]) > 5
    assert len(traj_a) == len(traj_n)
    for (ta, ea), (tn, en) in zip(traj_a, traj_n):
        assert ta == tn and np.array_equal(ea, en)
    assert tasks_a.keys() == tasks_n.keys()
    for col in tasks_a:
        np.testing.assert_array_equal(tasks_a[col], tasks_n[col], err_msg=col)
    np.testing.assert_array_equal(aoi_a, aoi_n)


# ---------------------------------------------------------------------- 3. free flow


def t_free_next_hop(src: str, dst: str) -> tuple:
    """The first edge of the T_free-shortest path, computed on the graph itself."""
    g = nx.DiGraph()
    for a, b in STREETS:
        length = math.dist(NODES[a], NODES[b])
        g.add_edge(a, b, t=length / SPEED_MPS)
        g.add_edge(b, a, t=length / SPEED_MPS)
    path = nx.shortest_path(g, src, dst, weight="t")
    return path[0], path[1]


@pytest.mark.parametrize("loaded", [False, True], ids=["empty", "loaded"])
def test_free_flow_shortest_path_ignores_the_twin(graphml, loaded):
    env = two_route_env(graphml, loaded=loaded)
    obs = to_decision_at_s(env, TO_DROPOFF if loaded else TO_PICKUP)
    expected = t_free_next_hop("S", "T")
    assert expected == ("S", "A")
    pol = make_policy("free_flow_shortest_path")
    assert chosen_edge(env, obs, pol) == expected
    # the short route fresh and jammed: the twin-based routers leave it, free flow does not
    set_twin(env, SHORT, k_frac=0.9, age_s=0.0)
    assert chosen_edge(env, obs, "shortest_path") == ("S", "B1")
    assert chosen_edge(env, obs, "aoi_shortest_path") == ("S", "B1")
    assert chosen_edge(env, obs, pol) == expected
    rng = np.random.default_rng(0)
    every = [env.sim.net.edge_label(e) for e in range(env.sim.net.num_edges)]
    for _ in range(10):  # any twin state at all
        for e in every:
            set_twin(env, [e], k_frac=rng.uniform(0.0, 1.0), age_s=rng.uniform(0.0, 2000.0))
        assert chosen_edge(env, obs, pol) == expected


# ---------------------------------------------------------------------- 4. oracle


@pytest.mark.parametrize(
    "incident",
    [
        {"speed_factor": 0.05},  # the road crawls
        {"jam_fraction": 0.9},  # a standing queue fills it
    ],
    ids=["slow", "queue"],
)
def test_oracle_shortest_path_avoids_a_jam_the_twin_does_not_know(graphml, incident):
    jam = {"name": "jam", "edges": [list(e) for e in SHORT], "start_s": 0, "end_s": 600, **incident}
    env = two_route_env(graphml, loaded=False, incidents=(jam,))
    obs = to_decision_at_s(env, TO_PICKUP)
    short = [edge(env, *e) for e in SHORT]
    assert (env.sim.twin.k_hat[short] == 0.0).all()  # nobody has seen the jam
    true_t = env.sim.net.length_m / env.sim.traffic.speeds(env.sim.traffic.count())
    assert true_t[short].sum() > true_t[[edge(env, *e) for e in LONG]].sum()
    assert chosen_edge(env, obs, "oracle_shortest_path") == ("S", "B1")
    assert chosen_edge(env, obs, "shortest_path") == ("S", "A")
    assert chosen_edge(env, obs, "aoi_shortest_path") == ("S", "A")


# ---------------------------------------------------------------------- 5. random


def test_random_policy_is_legal_and_reproducible():
    env = CarShareParallelEnv("grid_small", max_cycles=80, env={"invalid_action": "raise"})
    pol = make_policy("random")

    def episode(seed):
        pol.reset(seed)
        obs, _ = env.reset(seed=seed)
        chosen = []
        while env.agents:
            agents = list(env.agents)
            batch = batch_of(obs, agents)
            actions, _ = pol.predict(batch, None, None, False, env=env, agents=agents)
            assert (batch["action_mask"][np.arange(len(agents)), actions] == 1).all()
            deciding = batch["action_mask"][:, 1:].any(1)
            assert (actions[deciding] >= 1).all() and (actions[~deciding] == 0).all()
            chosen.extend(actions[deciding].tolist())
            obs, *_ = env.step(
                {a: int(x) for a, x in zip(agents, actions)}
            )  # raises on a masked action
        return chosen

    first = episode(7)
    assert len(first) > 20 and len(set(first)) > 1
    assert episode(7) == first
    assert episode(8) != first
    # on hand-made masks too: only allowed exits, uniformly spread
    masks = np.array([[1, 0, 1, 0, 1, 0, 0], [1, 0, 0, 0, 0, 0, 0], [1, 1, 1, 1, 1, 1, 1]], np.int8)
    obs = {"observation": np.zeros((3, 4), np.float32), "action_mask": masks}
    pol.reset(0)
    draws = np.array([pol.predict(obs)[0] for _ in range(300)])
    assert (
        set(draws[:, 0]) == {2, 4}
        and set(draws[:, 1]) == {0}
        and set(draws[:, 2]) == set(range(1, 7))
    )
    pol.reset(0)
    assert np.array_equal(np.array([pol.predict(obs)[0] for _ in range(300)]), draws)


# ---------------------------------------------------------------------- 6. registry


def test_registry_names_and_errors():
    names = policy_names()
    assert set(BASELINE_NAMES) <= set(names)
    assert set(baselines.BASELINES) == set(BASELINE_NAMES)
    for name in BASELINE_NAMES:
        assert isinstance(make_policy(name), Policy)
    with pytest.raises(PolicyError, match="nope"):
        make_policy("nope")
    masks = np.zeros((1, 7), np.int8)
    masks[0, :3] = 1
    obs = {"observation": np.zeros((1, 58), np.float32), "action_mask": masks}
    env = CarShareParallelEnv("grid_small")
    env.reset(seed=0)
    for name in ANALYTIC:
        pol = make_policy(name)
        with pytest.raises(PolicyError, match="env="):
            pol.predict(obs)
        with pytest.raises(PolicyError, match="agents="):
            pol.predict(obs, env=env)


# ---------------------------------------------------------------------- 7. common random numbers


def background(env) -> dict:
    veh, c = env.sim.traffic.veh, env.sim.n_cavs
    return {k: getattr(veh, k)[c:].copy() for k in ("edge", "pos_m", "wait_s", "active")}


def same_background(a, b) -> bool:
    return all(np.array_equal(a[k], b[k]) for k in a)


def _run_until_routes_differ(seed: int):
    names = ("aoi_shortest_path", "shortest_path")
    envs = [CarShareParallelEnv("paper_campus") for _ in names]
    pols = [make_policy(n) for n in names]
    obs = [env.reset(seed=seed)[0] for env in envs]
    assert same_background(background(envs[0]), background(envs[1]))
    assert background(envs[0])["active"].sum() == 40
    diverged_at = None
    steps = []
    while envs[0].agents:
        steps, edges = [], []
        for env, pol, o in zip(envs, pols, obs):
            agents = list(env.agents)
            actions, _ = pol.predict(batch_of(o, agents), None, None, True, env=env, agents=agents)
            steps.append({a: int(x) for a, x in zip(agents, actions)})
            edges.append(
                {a: int(env._exits[env._index[a], x - 1]) for a, x in steps[-1].items() if x > 0}
            )
        if edges[0] != edges[1]:
            diverged_at = envs[0].sim.t
            break
        obs = [env.step(s)[0] for env, s in zip(envs, steps)]
        assert envs[0].sim.t == envs[1].sim.t
        assert np.array_equal(envs[0].sim.cav_edge, envs[1].sim.cav_edge)
        assert same_background(background(envs[0]), background(envs[1])), f"t={envs[0].sim.t}"
    return envs, steps, diverged_at


def test_common_random_numbers_until_routes_differ():
    # the two policies agree until AoI decay makes a difference; find a seed where it does
    for seed in range(10):
        envs, steps, diverged_at = _run_until_routes_differ(seed)
        if diverged_at is not None:
            break
    assert diverged_at is not None, "the two policies never chose differently on seeds 0-9"
    # the check is sensitive: once the CAVs' routes differ, so does the traffic around them
    for _ in range(5):
        for env, s in zip(envs, steps):
            env.step(s)
        steps = [dict.fromkeys(env.agents, 0) for env in envs]
    assert not same_background(background(envs[0]), background(envs[1]))
