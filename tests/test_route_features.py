"""observation.features: route_aoi (AoI and the twin's jams along each slot's route); base stays
as it was."""

import numpy as np
import pytest

from carshare_env.config import ConfigError, load_config
from carshare_env.envs.observations import obs_size
from carshare_env.envs.parallel import CarShareParallelEnv
from carshare_env.envs.route_features import (
    ROUTE_GLOBAL_FEATURES,
    ROUTE_SLOT_FEATURES,
    route_features_size,
)

SHORT = {"horizon_s": 400, "traffic": {"warmup_s": 0}}


def _episode(features, seed=3, steps=None):
    """Observations of one episode, every CAV taking the first legal exit (same actions for both
    builds)."""
    env = CarShareParallelEnv(
        config=load_config("paper_campus", {**SHORT, "observation": {"features": features}})
    )
    obs, _ = env.reset(seed=seed)
    out = [obs]
    n = 0
    while env.agents and (steps is None or n < steps):
        acts = {a: int(np.flatnonzero(o["action_mask"])[-1]) for a, o in obs.items()}
        obs, *_ = env.step(acts)
        if obs:
            out.append(obs)
        n += 1
    return env, out


def test_default_observation_is_the_base_58_vector():
    env = CarShareParallelEnv(config=load_config("paper_campus"))
    assert env.observation_space("cav_0")["observation"].shape == (58,) == (obs_size(6),)
    assert load_config("paper_campus").observation.features == "base"


def test_route_aoi_adds_its_columns_after_the_unchanged_base_features():
    _, base = _episode("base")
    env, route = _episode("route_aoi")
    size = 58 + route_features_size(6)
    assert size == 58 + 6 * len(ROUTE_SLOT_FEATURES) + len(ROUTE_GLOBAL_FEATURES) == 78
    assert env.observation_space("cav_0")["observation"].shape == (size,)
    assert len(base) == len(route) > 10
    space = env.observation_space("cav_0")
    slot_cols = np.zeros(size - 58, bool)
    slot_cols[: 6 * len(ROUTE_SLOT_FEATURES)] = True
    filled = False
    for ob, orr in zip(base, route):
        for a in ob:
            np.testing.assert_array_equal(
                ob[a]["observation"], orr[a]["observation"][:58]
            )  # bit for bit
            assert space.contains(orr[a])
            extra = orr[a]["observation"][58:]
            if ob[a]["observation"][5] == 0:  # no decision: no route features
                assert not extra[slot_cols].any()
            filled |= bool(extra[slot_cols].any())
    assert filled


def test_route_features_follow_the_twins_jams_and_staleness():
    env, _ = _episode("route_aoi", steps=3)
    sim = env.sim
    builder = env.obs_builder.route
    sim.twin.k_hat[:] = sim.net.k_max_vpm  # every edge last seen jammed ...
    sim.twin.u_prime[:] = sim.t - 10 * env.config.env.stale_threshold_s  # ... long ago
    cavs = np.arange(sim.n_cavs)
    legal_exits = sim.router.legal_by_edge[sim.cav_edge]
    exits = np.full((sim.n_cavs, 6), -1)
    exits[:, : legal_exits.shape[1]] = legal_exits
    has_target = sim.fleet.target() >= 0
    out = builder.build(cavs, exits)
    g0 = 6 * len(ROUTE_SLOT_FEATURES)
    np.testing.assert_allclose(out[:, g0:], 1.0)  # jam_fraction, stale_jam_fraction
    legal = exits >= 0
    for i in np.flatnonzero(has_target):
        cols = out[i, :g0].reshape(6, 3)
        np.testing.assert_allclose(cols[legal[i], 1:], 1.0)  # route_jam, route_stale_jam
        assert np.all(cols[legal[i], 0] > 0.9)  # route AoI squashed, 600 s against a 60 s scale
        assert not cols[~legal[i]].any()
    for i in np.flatnonzero(~has_target):
        assert not out[i, :g0].any()


def test_route_features_are_refused_in_graph_mode():
    with pytest.raises(ConfigError, match="observation.features"):
        load_config("paper_campus", {"observation": {"mode": "graph", "features": "route_aoi"}})


def test_the_papers_incident_shows_in_the_twins_jam_features():
    """paper_campus jams its uncovered main road from 5 to 15 min: the twin sees it through the
    CAVs."""
    env = CarShareParallelEnv(
        config=load_config("paper_campus", {"observation": {"features": "route_aoi"}})
    )
    obs, _ = env.reset(seed=0)
    peak = np.zeros(route_features_size(6))
    while env.agents:
        obs, *_ = env.step({a: 0 for a in obs})
        for o in obs.values():
            peak = np.maximum(peak, o["observation"][58:])
    route_jam = peak[: 6 * len(ROUTE_SLOT_FEATURES)].reshape(6, -1)[:, 1]
    assert peak[-2] > 0 and peak[-1] > 0  # jammed, then stale-jammed edges
    assert route_jam.max() > 0.5
