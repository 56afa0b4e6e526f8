"""``observation.diagnostic_truth`` (DIAGNOSTIC ONLY, the privileged check of the v1 learner):
off by default (the observation unchanged), on only by an explicit opt-in, its columns are the
true max density / k_max along each slot's route, and it is refused on the graph observation."""

from __future__ import annotations

import numpy as np
import pytest

from carshare_env.config import ConfigError, load_config
from carshare_env.envs.diagnostic_truth import TRUTH_SLOT_FEATURES, DiagnosticTruth
from carshare_env.envs.parallel import CarShareParallelEnv
from carshare_env.envs.route_features import follow_routes

SHORT = {"horizon_s": 600}


def _env(**overrides):
    return CarShareParallelEnv(config=load_config("campus_incidents_v1", {**SHORT, **overrides}))


def _play(env, seed, each=None):
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    while env.agents:
        if each is not None:
            each(env, obs)
        acts = {a: int(rng.choice(np.flatnonzero(o["action_mask"]))) for a, o in obs.items()}
        obs, *_ = env.step(acts)
        if obs:
            out.append(obs)
    return out


def test_off_by_default_and_the_observation_is_unchanged():
    for name in ("campus_incidents_v1", "campus_incidents", "grid_incidents_v1"):
        assert load_config(name).observation.diagnostic_truth is False
    env = _env()
    assert not isinstance(env.obs_builder.route, DiagnosticTruth)
    assert not hasattr(env.obs_builder, "truth")
    assert env.observation_space("cav_0")["observation"].shape == (108,)


def test_opt_in_appends_the_true_route_density_after_the_unchanged_columns():
    plain = _play(_env(), seed=1003)
    env = _env(observation={"diagnostic_truth": True})
    size = 108 + 6 * len(TRUTH_SLOT_FEATURES)
    assert env.observation_space("cav_0")["observation"].shape == (size,)
    expected = []

    def truth(env, obs):  # the sim's true counts, computed here independently of the builder
        sim = env.sim
        k = sim.traffic.counts / (sim.net.length_m * sim.net.lanes) / sim.net.k_max_vpm
        cols = np.zeros((sim.n_cavs, 6))
        index = env.possible_agents.index
        deciding = np.array([index(a) for a, o in obs.items() if o["observation"][5] == 1], int)
        exits = env._exits[deciding]
        rows, slots, route = follow_routes(sim, sim.fleet.target()[deciding], exits, 6)
        for r, s, edges in zip(rows, slots, route):
            cols[deciding[r], s] = min(1.0, k[edges[edges >= 0]].max())
        expected.append(cols)

    priv = _play(env, seed=1003, each=truth)
    assert len(plain) == len(priv) > 10
    seen = 0.0
    for i, (op, ot) in enumerate(zip(plain, priv)):
        for a in op:
            np.testing.assert_array_equal(op[a]["observation"], ot[a]["observation"][:108])
            assert ot[a] in env.observation_space(a)
            if i < len(expected):
                got = ot[a]["observation"][108:]
                want = expected[i][env.possible_agents.index(a)]
                np.testing.assert_allclose(got, want, atol=1e-6)
                seen = max(seen, float(got.max()))
    assert seen > 0.05  # the columns carry traffic, not zeros


def test_the_columns_read_the_true_traffic_not_the_twin():
    env = _env(observation={"diagnostic_truth": True})
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=1001)
    for _ in range(30):
        obs, *_ = env.step(
            {a: int(rng.choice(np.flatnonzero(o["action_mask"]))) for a, o in obs.items()}
        )
    truth = env.obs_builder.truth
    sim = env.sim
    deciding = np.arange(sim.n_cavs)
    legal = sim.router.legal_by_edge[sim.cav_edge]
    exits = np.full((sim.n_cavs, 6), -1)
    exits[:, : legal.shape[1]] = legal
    before = truth.build(deciding, exits)
    sim.twin.k_hat[:] = 0.0  # the twin sees an empty map: the truth is unchanged
    np.testing.assert_array_equal(truth.build(deciding, exits), before)
    sim.traffic.counts[:] = sim.net.k_max_vpm * sim.net.length_m * sim.net.lanes * 2
    jammed = truth.build(deciding, exits)
    legal_slots = exits >= 0
    assert (jammed[legal_slots & (sim.fleet.target()[:, None] >= 0)] == 1.0).all()


def test_refused_on_the_graph_observation():
    with pytest.raises(ConfigError, match="diagnostic_truth"):
        graph = {"mode": "graph", "diagnostic_truth": True}
        load_config("campus_incidents", {"observation": graph})


def test_a_policy_trained_with_the_truth_is_refused_by_the_benchmark_suite(monkeypatch, tmp_path):
    from carshare_env.evaluation import suite

    class Privileged:
        env_overrides = {"observation": {"diagnostic_truth": True}}

    real = suite.make_policy
    monkeypatch.setattr(
        suite, "make_policy", lambda spec: Privileged() if spec == "privileged" else real(spec)
    )
    with pytest.raises(ConfigError, match="diagnostic_truth"):
        suite.run_suite("carshare-v1", tmp_path / "out", policies=["privileged"], quick=True)
    suite.refuse_diagnostic("aoi_shortest_path", real("aoi_shortest_path"))  # others pass
