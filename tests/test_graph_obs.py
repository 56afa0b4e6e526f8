"""Graph observations (``observation.mode: graph``): spaces, features on a known state, the
library checkers on every shipped scenario, SB3, and the GNN example with a tiny budget."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from conftest import checker_warnings_ignored, make_env, random_masked_actions
from pettingzoo.test import parallel_api_test

import carshare_env
from carshare_env.config import ConfigError, deep_merge, scenario_names
from carshare_env.envs.observations import CONTEXT_FEATURES, EDGE_FEATURES, NODE_FEATURES, squash
from carshare_env.envs.single_agent import CarShareSingleAgentEnv

# graph mode takes the base features (the v1 tasks set observation.features: route_risk)
GRAPH = {"observation": {"mode": "graph", "features": "base"}}


def make(name: str, max_cycles: int | None = None, **extra):
    return make_env(name, max_cycles=max_cycles, **deep_merge(GRAPH, extra))


def test_config_default_is_vector_and_unknown_keys_are_rejected():
    assert carshare_env.load_config("paper_campus").observation.mode == "vector"
    env = carshare_env.parallel_env("paper_campus")
    assert env.observation_space("cav_0")["observation"].shape == (58,)
    with pytest.raises(ConfigError, match=r"unknown key 'observation\.graph'"):
        carshare_env.parallel_env("paper_campus", observation={"graph": True})
    with pytest.raises(ConfigError, match=r"field 'observation\.mode'"):
        carshare_env.parallel_env("paper_campus", observation={"mode": "gnn"})


def test_spaces_follow_the_map():
    env = make("paper_campus")
    net, s = env.sim.net, env.max_slots
    n, e = net.num_nodes, net.num_edges
    space = env.observation_space("cav_0")
    assert set(space.spaces) == {
        "node_features",
        "edge_features",
        "edge_index",
        "slot_edges",
        "context",
        "action_mask",
    }
    assert (
        space["node_features"].shape == (n, len(NODE_FEATURES))
        and space["node_features"].dtype == np.float32
    )
    assert space["edge_features"].shape == (e, len(EDGE_FEATURES))
    assert space["edge_index"].shape == (2, e) and space["edge_index"].dtype == np.int64
    assert space["edge_index"].high.max() == n - 1
    assert space["slot_edges"].shape == (s,) and space["slot_edges"].low.min() == -1
    assert space["context"].shape == (len(CONTEXT_FEATURES),)
    assert space["action_mask"].shape == (1 + s,) and space["action_mask"].dtype == np.int8
    assert env.observation_space("cav_1") is space


def test_features_on_a_known_state():
    env = make("paper_campus", sensing={"delay_s": 0.0})
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(12):
        obs = env.step(random_masked_actions(obs, rng))[0]
    sim, net, twin = env.sim, env.sim.net, env.sim.twin
    scale = env.config.env.time_scale_s
    o = obs["cav_1"]
    # edge_index is the network, the same read-only array for every agent and step
    np.testing.assert_array_equal(o["edge_index"], np.stack([net.edge_src, net.edge_dst]))
    assert o["edge_index"] is obs["cav_0"]["edge_index"] and not o["edge_index"].flags.writeable
    ef = o["edge_features"]
    assert ef is obs["cav_0"]["edge_features"] and not ef.flags.writeable
    np.testing.assert_allclose(ef[:, 0], squash(net.t_free_s, scale), rtol=1e-6)
    np.testing.assert_allclose(ef[:, 1], squash(twin.t_dynamic(), scale), rtol=1e-6)
    np.testing.assert_allclose(ef[:, 2], squash(twin.aoi(sim.t), scale), rtol=1e-6)
    np.testing.assert_allclose(ef[:, 3], np.minimum(1.0, twin.k_hat / net.k_max_vpm), rtol=1e-6)
    on = np.bincount(sim.cav_edge, minlength=net.num_edges)
    np.testing.assert_allclose(ef[:, 4], on / (on + 1.0), rtol=1e-6)
    np.testing.assert_array_equal(ef[:, 5], twin.rsu_covered)
    assert ef[twin.rsu_covered, 2].max() == 0.0  # RSU edges are fresh
    # node features: one-hot current node and target, RSU share of incident edges
    for i, a in enumerate(env.agents):
        nf = obs[a]["node_features"]
        assert np.flatnonzero(nf[:, 0]).tolist() == [int(net.edge_dst[sim.cav_edge[i]])]
        target = int(sim.fleet.target()[i])
        assert np.flatnonzero(nf[:, 1]).tolist() == ([target] if target >= 0 else [])
    node = int(net.edge_src[np.flatnonzero(twin.rsu_covered)[0]])
    inc = np.flatnonzero((net.edge_src == node) | (net.edge_dst == node))
    assert o["node_features"][node, 2] == pytest.approx(twin.rsu_covered[inc].mean())
    # context = the vector mode's own and global features
    vec = carshare_env.parallel_env("paper_campus", sensing={"delay_s": 0.0})
    rng = np.random.default_rng(0)
    vobs = vec.reset(seed=0)[0]
    for _ in range(12):
        vobs = vec.step(random_masked_actions(vobs, rng))[0]
    v = vobs["cav_1"]["observation"]
    np.testing.assert_array_equal(o["context"], np.concatenate([v[:6], v[-4:]]))


@pytest.mark.parametrize("name", scenario_names())
def test_whole_episode_in_space_and_slots_match_the_mask(name):
    env = make(name, horizon_s=150, env={"transport_control": "policy"})
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(1)
    decisions = 0
    while True:
        state = env.state()
        assert state in env.state_space
        for a, o in obs.items():
            assert o in env.observation_space(a), a
            assert np.isfinite(o["node_features"]).all() and np.isfinite(o["edge_features"]).all()
            legal = o["action_mask"][1:] == 1
            assert ((o["slot_edges"] >= 0) == legal).all()
            if legal.any():
                decisions += 1
                i = env._index[a]
                exits = env.sim.legal_exits(np.array([i]))[0]
                assert o["slot_edges"][legal].tolist() == [x for x in exits if x >= 0]
                here = np.flatnonzero(o["node_features"][:, 0]).tolist()
                assert set(env.sim.net.edge_src[o["slot_edges"][legal]].tolist()) == set(
                    here
                )  # exits of the current node
        if not env.agents:
            break
        obs = env.step(random_masked_actions(obs, rng))[0]
    assert decisions > 0


@pytest.mark.parametrize("name", scenario_names())
def test_parallel_api_graph(name):
    with checker_warnings_ignored():
        parallel_api_test(make(name, max_cycles=30), num_cycles=30)


def test_sb3_check_env_graph():
    from stable_baselines3.common.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # 2-D node / edge feature matrices: SB3 advises a custom feature extractor (gnn_example has
        # one)
        warnings.filterwarnings("ignore", message="Your observation .* has an unconventional shape")
        check_env(CarShareSingleAgentEnv(max_cycles=30, **GRAPH), warn=True)


def test_gnn_example_trains_and_acts_legally(tmp_path):
    pytest.importorskip("torch")
    pytest.importorskip("sb3_contrib")
    import json

    from carshare_agents import gnn_example
    from carshare_agents.vec_env import CarShareVecEnv

    rc = gnn_example.main(
        [
            "--scenario",
            "paper_campus",
            "--timesteps",
            "96",
            "--n-steps",
            "32",
            "--horizon-s",
            "200",
            "--hidden",
            "16",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    stats = json.loads((tmp_path / "stats.json").read_text())
    assert stats["num_timesteps"] >= 96 and stats["invalid_actions"] == 0
    from sb3_contrib import MaskablePPO

    model = MaskablePPO.load(tmp_path / "model.zip", device="cpu")
    venv = CarShareVecEnv("paper_campus", overrides={"horizon_s": 200, **GRAPH}, seed=1)
    obs = venv.reset()
    legal_choices = 0
    for _ in range(20):
        masks = venv.action_masks()
        acts, _ = model.predict(obs, action_masks=masks, deterministic=False)
        assert masks[np.arange(len(acts)), acts].all()
        legal_choices += int((masks.sum(1) > 1).sum())
        obs, _, _, infos = venv.step(acts)
    assert legal_choices > 0
    with pytest.raises(ValueError, match="needs graph observations"):
        gnn_example.GraphFeaturesExtractor(CarShareVecEnv("paper_campus").observation_space)


def test_graph_mode_does_not_change_the_episode_and_the_evaluator_runs_it(tmp_path):
    import json

    from carshare_env.evaluation.cli import main as evaluate_main

    runs = {}
    for mode in ("vector", "graph"):
        env = carshare_env.parallel_env("grid_small", horizon_s=200, observation={"mode": mode})
        obs, _ = env.reset(seed=4)
        rng = np.random.default_rng(2)
        out = []
        while env.agents:
            # masks are the same in both modes
            obs, rew, _, _, infos = env.step(random_masked_actions(obs, rng))
            out.append(
                (
                    rew,
                    {
                        a: {k: v for k, v in i.items() if k != "action_mask"}
                        for a, i in infos.items()
                    },
                )
            )
        runs[mode] = out
    assert runs["vector"] == runs["graph"]
    common = [
        "--scenario",
        "paper_campus",
        "--policies",
        "aoi_shortest_path",
        "--seeds",
        "1",
        "--workers",
        "1",
        "--no-plots",
        "--set",
        "horizon_s=200",
        "--set",
        "traffic.warmup_s=0",
    ]
    totals = []
    for mode in ("vector", "graph"):
        assert evaluate_main(
            [*common, "--set", f"observation.mode={mode}", "--out", str(tmp_path / mode)]
        ) in (0, None)
        totals.append(
            json.loads((tmp_path / mode / "metrics.json").read_text())["policies"][
                "aoi_shortest_path"
            ]
        )
    assert totals[0] == totals[1]
