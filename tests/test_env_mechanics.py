"""Mechanics of the parallel env, one per test: event-driven steps, masks, the no-op as the
autopilot, exit slots, rewards, infos, episode length, transport control, invalid actions
and the errors on bad input."""

from __future__ import annotations

import copy
import re
import warnings

import numpy as np
import pytest
from conftest import random_masked_actions

import carshare_env
from carshare_env.config import ConfigError, deep_merge
from carshare_env.core.fleet import DWELL, TO_DROPOFF
from carshare_env.envs.observations import OWN_FEATURES, SLOT_FEATURES
from carshare_env.envs.parallel import INFO_KEYS, CarShareParallelEnv
from carshare_env.envs.rewards import COMPONENTS


def _documented_info_keys() -> set[str]:
    """The info keys named in the **Infos.** paragraph of the env's docstring."""
    doc = CarShareParallelEnv.__doc__
    para = doc.split("**Infos.**", 1)[1].split("\n\n", 1)[0]
    keys = set()
    for literal in re.findall(r"``(.+?)``", para, flags=re.S):
        literal = re.sub(r"\([^)]*\)", "", literal)  # "phase (traffic phase name)" -> "phase"
        keys.update(k.strip() for k in literal.split(",") if k.strip())
    assert all(re.fullmatch(r"[a-z_]+", k) for k in keys), keys
    return keys


DOCUMENTED_INFO_KEYS = _documented_info_keys()
SLOT0 = len(OWN_FEATURES)
AT_DECISION = OWN_FEATURES.index("at_decision")


# these tests read the full infos and both masks (v0's layout); tests/test_library_api.py pins the
# others
V0_LAYOUT = {"infos": "full", "action_mask": "both"}


def make(scenario="grid_small", max_cycles=60, **overrides):
    overrides = deep_merge({"env": V0_LAYOUT}, overrides)
    return carshare_env.parallel_env(scenario, max_cycles=max_cycles, **overrides)


def deciding_agents(obs) -> list[str]:
    return sorted(a for a, o in obs.items() if o["action_mask"][1:].any())


def idx(env, agents) -> list[int]:
    return sorted(env.possible_agents.index(a) for a in agents)


def run_to_decision(env, obs, rng, max_steps=200):
    """Step with random legal actions until some agent decides; returns obs."""
    for _ in range(max_steps):
        if deciding_agents(obs):
            return obs
        obs, *_ = env.step(random_masked_actions(obs, rng))
    raise AssertionError("no decision reached")


def spy_first_tick(env):
    """Record fleet.next_edge as handed to traffic on the first tick of the next step."""
    seen = []
    env.sim.compiled_loop = False  # tick by tick, so that traffic.tick is called
    real = env.sim.traffic.tick

    def tick(next_edge, moving):
        if not seen:
            seen.append(np.array(next_edge, copy=True))
        return real(next_edge, moving)

    env.sim.traffic.tick = tick
    return seen


# ---------------------------------------------------------------------------- event-driven steps


@pytest.mark.parametrize("max_step_s", [60.0, 4.0])
def test_step_lands_on_a_decision_or_max_step(max_step_s):
    env = make(max_cycles=None, horizon_s=400, env={"max_step_s": max_step_s})
    assert env.config.env.max_step_s == max_step_s
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=1)
    kinds = {"decision": 0, "max_step": 0, "end": 0}
    while env.agents:
        obs, _, _, trunc, infos = env.step(random_masked_actions(obs, rng))
        deciding = deciding_agents(obs)
        pending = env.sim.pending_decisions().tolist()
        # the mask and the simulator agree on who decides, always
        assert pending == idx(env, deciding)
        dt = next(iter(infos.values()))["dt_s"]
        assert all(i["dt_s"] == dt for i in infos.values())
        assert 0.0 < dt <= max_step_s + 1e-9
        if all(trunc.values()):
            kinds["end"] += 1
        elif deciding:
            kinds["decision"] += 1
        else:
            assert dt == pytest.approx(env.config.env.max_step_s)
            kinds["max_step"] += 1
    assert kinds["end"] == 1
    assert kinds["decision"] > 0
    if max_step_s < 10:
        assert kinds["max_step"] > 0


def test_no_tick_is_skipped_before_a_decision():
    """A step stops at the first tick with a decision: replaying it tick by tick agrees."""
    env = make(max_cycles=40)
    rng = np.random.default_rng(3)
    obs, _ = env.reset(seed=2)
    while env.agents:
        actions = random_masked_actions(obs, rng)
        shadow = copy.deepcopy(env)
        obs, _, _, trunc, infos = env.step(actions)
        dt = infos["cav_0"]["dt_s"]
        shadow._apply_actions(actions)
        t0, ticks = shadow.sim.t, 0
        while True:
            shadow.sim.tick()
            ticks += 1
            if (
                shadow.sim.fleet.pending.any()
                or shadow.sim.done
                or shadow.sim.t - t0 >= env.config.env.max_step_s - 1e-9
            ):
                break
        assert shadow.sim.t - t0 == pytest.approx(dt)
        assert ticks == round(dt / env.sim.dt)


def test_non_deciding_cavs_get_noop_mask_and_zero_slots():
    env = make(max_cycles=80)
    rng = np.random.default_rng(0)
    s = env.max_slots
    obs, _ = env.reset(seed=0)
    seen_non_deciding = seen_deciding = 0
    while True:
        pend = set(env.sim.pending_decisions().tolist())
        for a, o in obs.items():
            vec, mask = o["observation"], o["action_mask"]
            block = vec[SLOT0 : SLOT0 + s * len(SLOT_FEATURES)]
            if env.possible_agents.index(a) in pend:
                seen_deciding += 1
                assert mask[0] == 1 and mask[1:].sum() >= 2
                assert vec[AT_DECISION] == 1.0
                valid = block.reshape(s, len(SLOT_FEATURES))[:, SLOT_FEATURES.index("valid")]
                np.testing.assert_array_equal(valid, mask[1:])
            else:
                seen_non_deciding += 1
                np.testing.assert_array_equal(mask, np.eye(1, 1 + s, 0, dtype=np.int8)[0])
                assert vec[AT_DECISION] == 0.0
                assert not block.any(), (a, block)
        if not env.agents:
            break
        obs, *_ = env.step(random_masked_actions(obs, rng))
    assert seen_deciding and seen_non_deciding


# ---------------------------------------------------------------------------- actions


def test_noop_at_a_decision_follows_the_autopilot():
    env = make(max_cycles=80)
    rng = np.random.default_rng(1)
    obs, _ = env.reset(seed=4)
    checked = 0
    while env.agents and checked < 15:
        obs = run_to_decision(env, obs, rng)
        cavs = env.sim.pending_decisions()
        expected = env.sim.autopilot(cavs)
        seen = spy_first_tick(env)
        obs, *_ = env.step({a: 0 for a in env.agents})
        np.testing.assert_array_equal(seen[0][cavs], expected)
        checked += len(cavs)
    assert checked >= 5


def test_noop_equals_choosing_the_autopilots_slot_end_to_end():
    """An all-no-op episode and one that names the autopilot's slot explicitly coincide."""
    noop, explicit = make(max_cycles=50), make(max_cycles=50)
    o1, _ = noop.reset(seed=9)
    o2, _ = explicit.reset(seed=9)
    explicit_choices = 0
    while noop.agents:
        acts = {a: 0 for a in explicit.agents}
        cavs = explicit.sim.pending_decisions()
        if len(cavs):
            for c, e in zip(cavs, explicit.sim.autopilot(cavs), strict=True):
                slot = int(np.flatnonzero(explicit._exits[c] == e)[0])
                acts[explicit.possible_agents[c]] = 1 + slot
                explicit_choices += 1
        o1, r1, _, t1, i1 = noop.step({a: 0 for a in noop.agents})
        o2, r2, _, t2, i2 = explicit.step(acts)
        for a in o1:
            np.testing.assert_array_equal(o1[a]["observation"], o2[a]["observation"])
        assert r1 == r2 and t1 == t2
        assert all(i["invalid_actions"] == 0 for i in i2.values())
    assert explicit_choices > 5


def test_nonzero_action_takes_that_exit_slot():
    env = make(max_cycles=80)
    rng = np.random.default_rng(2)
    obs, _ = env.reset(seed=5)
    checked = 0
    while env.agents and checked < 20:
        obs = run_to_decision(env, obs, rng)
        actions = {}
        for a in env.agents:
            legal = np.flatnonzero(obs[a]["action_mask"][1:]) + 1
            actions[a] = int(rng.choice(legal)) if len(legal) else 0
        exits = env._exits.copy()
        chosen = {env.possible_agents.index(a): act for a, act in actions.items() if act}
        probe = copy.deepcopy(env)
        probe._apply_actions(actions)
        for i, act in chosen.items():
            assert probe.sim.fleet.next_edge[i] == exits[i, act - 1]
            assert not probe.sim.fleet.pending[i]
        seen = spy_first_tick(env)
        obs, _, _, _, infos = env.step(actions)
        for i, act in chosen.items():
            assert seen[0][i] == exits[i, act - 1]
            assert infos[env.possible_agents[i]]["invalid_actions"] == 0
            # the exit starts at the node the CAV stood at
            checked += 1
    assert checked >= 5


def test_autopilot_slot_has_the_lowest_observed_cost():
    """The observation explains the no-op: the autopilot takes the slot of least observed cost
    (beta = routing.beta when empty, beta = 0 when loaded)."""
    env = make(max_cycles=120, env={"transport_control": "policy"})
    s, f = env.max_slots, len(SLOT_FEATURES)
    col = {
        "to_pickup": SLOT_FEATURES.index("cost_to_target_beta"),
        "to_dropoff": SLOT_FEATURES.index("cost_to_target_beta0"),
    }
    rng = np.random.default_rng(0)
    obs, infos = env.reset(seed=0)
    checked = {"to_pickup": 0, "to_dropoff": 0}
    while env.agents:
        cavs = env.sim.pending_decisions()
        for c, e in zip(cavs, env.sim.autopilot(cavs), strict=True):
            a = env.possible_agents[c]
            phase = infos[a]["cav_phase"]
            block = obs[a]["observation"][SLOT0 : SLOT0 + s * f].reshape(s, f)
            slot = int(np.flatnonzero(env._exits[c] == e)[0])
            cost = np.where(block[:, 0] > 0, block[:, col[phase]], np.inf)
            assert cost[slot] <= cost.min() + 1e-6, (phase, cost, slot)
            checked[phase] += 1
        obs, _, _, _, infos = env.step(random_masked_actions(obs, rng))
    assert all(checked.values()), checked


def test_exit_slots_are_legal_and_ordered_by_bearing():
    env = make(max_cycles=60)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    net = env.sim.net
    checked = 0
    while env.agents:
        for c in env.sim.pending_decisions():
            node = env.sim.cav_node(int(c))
            ex = env._exits[c]
            ex = ex[ex >= 0]
            assert (net.edge_src[ex] == node).all()
            # never a U-turn at a node with other exits
            back = net.edge_dst[ex] == net.edge_src[env.sim.cav_edge[c]]
            assert not back.any()
            # compass bearing 0 = north, clockwise
            d = net.node_xy[net.edge_dst[ex]] - net.node_xy[net.edge_src[ex]]
            bearing = np.degrees(np.arctan2(d[:, 0], d[:, 1])) % 360.0
            assert (np.diff(bearing) > 0).all(), bearing
            checked += 1
        obs, *_ = env.step(random_masked_actions(obs, rng))
    assert checked > 5


# ---------------------------------------------------------------------------- rewards, time, infos


def test_reward_components_sum_to_reward():
    env = make(
        max_cycles=None,
        horizon_s=600,
        env={"rewards": {"team_aoi": 0.001, "team_delivery": 0.5}},
    )
    w = env.config.env.rewards
    assert all(getattr(w, k) != 0 for k in COMPONENTS)
    rng = np.random.default_rng(0)
    obs, infos = env.reset(seed=3)
    for i in infos.values():
        assert i["reward_components"] == {k: 0.0 for k in COMPONENTS}
    tasks = {a: 0 for a in env.agents}
    fleet_tasks = 0
    nonzero = {k: 0 for k in COMPONENTS}
    while env.agents:
        obs, rew, _, _, infos = env.step(random_masked_actions(obs, rng))
        fleet_now = next(iter(infos.values()))["tasks_completed"] - fleet_tasks
        fleet_tasks += fleet_now
        for a, r in rew.items():
            comps = infos[a]["reward_components"]
            assert tuple(comps) == COMPONENTS
            assert isinstance(r, float)
            assert r == pytest.approx(sum(comps.values()), rel=1e-12, abs=1e-12)
            assert comps["time_cost"] == pytest.approx(-w.time_cost * infos[a]["dt_s"])
            assert comps["team_aoi"] <= 0.0 and comps["info_gain"] >= 0.0
            done_now = infos[a]["cav_tasks_completed"] - tasks[a]
            tasks[a] = infos[a]["cav_tasks_completed"]
            assert comps["delivery"] == pytest.approx(w.delivery * done_now)
            assert comps["team_delivery"] == pytest.approx(w.team_delivery * fleet_now)
            assert comps["pickup"] / w.pickup == pytest.approx(round(comps["pickup"] / w.pickup))
            for k, v in comps.items():
                nonzero[k] += v != 0.0
    assert all(nonzero.values()), nonzero


def test_team_aoi_is_the_integral_of_mean_aoi():
    env = make(max_cycles=30, env={"rewards": {"team_aoi": 1.0}})
    obs, _ = env.reset(seed=0)
    while env.agents:
        n0 = env.sim.metrics.n
        obs, _, _, _, infos = env.step({a: 0 for a in env.agents})
        m = env.sim.metrics
        integral = m.mean_aoi_s[n0 : m.n].sum() * env.sim.dt
        for i in infos.values():
            assert i["reward_components"]["team_aoi"] == pytest.approx(-integral)
            assert i["mean_aoi_s"] == pytest.approx(m.mean_aoi_s[m.n - 1])


@pytest.mark.parametrize("scenario,horizon", [("grid_small", 300.0), ("paper_campus", 250.0)])
def test_dt_sums_to_the_horizon(scenario, horizon):
    env = make(scenario, max_cycles=None, horizon_s=horizon)
    rng = np.random.default_rng(0)
    obs, infos = env.reset(seed=0)
    assert all(i["dt_s"] == 0.0 and i["sim_time_s"] == 0.0 for i in infos.values())
    total, steps = 0.0, 0
    while env.agents:
        obs, _, term, trunc, infos = env.step(random_masked_actions(obs, rng))
        steps += 1
        total += infos["cav_0"]["dt_s"]
        assert infos["cav_0"]["sim_time_s"] == pytest.approx(total)
        assert not any(term.values())
        assert all(trunc.values()) == (not env.agents)
        assert len(set(trunc.values())) == 1
    assert total == pytest.approx(horizon)
    assert steps > 1
    with pytest.raises(RuntimeError):
        env.step({})


def test_max_cycles_truncates_every_agent_at_once():
    env = make(max_cycles=7)
    obs, _ = env.reset(seed=0)
    for k in range(7):
        obs, _, term, trunc, _ = env.step({a: 0 for a in env.agents})
        assert all(trunc.values()) == (k == 6) and not any(term.values())
    assert env.agents == []


def test_info_keys_exactly_documented():
    assert set(INFO_KEYS) <= DOCUMENTED_INFO_KEYS
    assert {"cav_phase", "cav_tasks_completed"} <= DOCUMENTED_INFO_KEYS
    env = make(max_cycles=10)
    obs, infos = env.reset(seed=0)
    assert set(infos) == set(env.possible_agents)

    def check(infos):
        for i in infos.values():
            assert set(i) == DOCUMENTED_INFO_KEYS, set(i) ^ DOCUMENTED_INFO_KEYS
            assert set(i["reward_components"]) == set(COMPONENTS)
            assert isinstance(i["dt_s"], float) and isinstance(i["sim_time_s"], float)
            assert isinstance(i["tasks_completed"], int) and isinstance(i["invalid_actions"], int)
            assert isinstance(i["cav_tasks_completed"], int)
            assert i["phase"] in env.sim.phase_names
            assert i["cav_phase"] in ("idle", "to_pickup", "dwell", "to_dropoff")
            assert np.isfinite(i["mean_aoi_s"]) and np.isfinite(i["twin_error"])

    check(infos)
    while env.agents:
        obs, _, _, _, infos = env.step({a: 0 for a in env.agents})
        assert set(infos) == set(obs)
        check(infos)


def test_masks_int8_in_obs_and_infos():
    env = make(max_cycles=40)
    rng = np.random.default_rng(0)
    obs, infos = env.reset(seed=0)
    while True:
        for a in obs:
            m_obs, m_info = obs[a]["action_mask"], infos[a]["action_mask"]
            assert m_obs.dtype == np.int8 and m_info.dtype == np.int8
            assert m_obs.shape == (1 + env.max_slots,)
            np.testing.assert_array_equal(m_obs, m_info)
            assert m_obs[0] == 1 and set(np.unique(m_obs)) <= {0, 1}
            assert m_obs is not m_info  # independent copies
        if not env.agents:
            break
        obs, _, _, _, infos = env.step(random_masked_actions(obs, rng))
    # the mask samples with gymnasium's Discrete.sample(mask) (which wants int8)
    env.reset(seed=0)
    a = env.possible_agents[0]
    assert env.action_space(a).sample(mask=obs[a]["action_mask"]) in env.action_space(a)


def test_returned_arrays_are_copies():
    env = make(max_cycles=5)
    obs, infos = env.reset(seed=0)
    snap = env.state()
    for o in obs.values():
        o["observation"][:] = 0.5
        o["action_mask"][:] = 0
    for i in infos.values():
        i["action_mask"][:] = 0
    np.testing.assert_array_equal(env.state(), snap)
    assert (env._masks[:, 0] == 1).all()


# ---------------------------------------------------------------------------- transport control


def _dropoff_decisions(env, seed=0) -> tuple[int, int]:
    rng = np.random.default_rng(seed)
    obs, infos = env.reset(seed=seed)
    loaded = loaded_decisions = 0
    while True:
        for a in obs:
            if infos[a]["cav_phase"] == "to_dropoff":
                loaded += 1
                loaded_decisions += int(obs[a]["action_mask"][1:].any())
        if not env.agents:
            break
        obs, _, _, _, infos = env.step(random_masked_actions(obs, rng))
    return loaded, loaded_decisions


def test_loaded_cavs_decide_only_under_policy_transport_control():
    auto = make(max_cycles=None, horizon_s=500)
    assert auto.config.env.transport_control == "autopilot"
    loaded, dec = _dropoff_decisions(auto)
    assert loaded > 0 and dec == 0

    policy = make(max_cycles=None, horizon_s=500, env={"transport_control": "policy"})
    loaded, dec = _dropoff_decisions(policy)
    assert loaded > 0 and dec > 0


# ---------------------------------------------------------------------------- invalid actions


def _decision_state(seed=0, **overrides):
    env = make(max_cycles=80, **overrides)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(200):
        # one agent decides with a masked exit slot while another has no decision
        idle = [a for a in env.agents if not obs[a]["action_mask"][1:].any()]
        for a in env.agents:
            if obs[a]["action_mask"][1:].any() and not obs[a]["action_mask"][1:].all() and idle:
                return env, obs, a
        obs, *_ = env.step(random_masked_actions(obs, rng))
    raise AssertionError("no decision with a masked slot")


def _non_deciding(env, obs) -> str:
    return next(a for a in env.agents if not obs[a]["action_mask"][1:].any())


@pytest.mark.parametrize("bad", ["masked", 99, -1, 7, "non_deciding"])
def test_invalid_action_is_a_counted_noop(bad):
    env, obs, agent = _decision_state()
    twin = copy.deepcopy(env)
    if bad == "masked":
        action = int(np.flatnonzero(obs[agent]["action_mask"] == 0)[0])
    elif bad == "non_deciding":
        agent, action = _non_deciding(env, obs), 1
    else:
        action = bad
    assert not (0 <= action <= env.max_slots and obs[agent]["action_mask"][action])
    o1, r1, _, _, i1 = env.step({agent: action})
    o2, r2, _, _, i2 = twin.step({agent: 0})
    assert i1[agent]["invalid_actions"] == 1
    assert i2[agent]["invalid_actions"] == 0
    assert all(i1[a]["invalid_actions"] == 0 for a in i1 if a != agent)
    for a in o1:
        np.testing.assert_array_equal(o1[a]["observation"], o2[a]["observation"])
    assert r1 == r2
    # the count accumulates over the episode and resets with reset()
    for expected in (2, 3):
        _, _, _, _, i3 = env.step({agent: 99})
        assert i3[agent]["invalid_actions"] == expected
    _, infos = env.reset(seed=0)
    assert all(i["invalid_actions"] == 0 for i in infos.values())


@pytest.mark.parametrize("convert", [float, np.int64, np.int8, np.array, lambda x: np.array([x])])
def test_integer_like_actions_are_accepted(convert):
    env, obs, agent = _decision_state()
    slot = int(np.flatnonzero(obs[agent]["action_mask"][1:])[0]) + 1
    seen = spy_first_tick(env)
    i = env.possible_agents.index(agent)
    exit_edge = env._exits[i, slot - 1]
    _, _, _, _, infos = env.step({agent: convert(slot)})
    assert infos[agent]["invalid_actions"] == 0
    assert seen[0][i] == exit_edge


@pytest.mark.parametrize("action", [1.5, "1", None, [1, 2]])
def test_non_integer_actions_are_invalid(action):
    env, obs, agent = _decision_state()
    _, _, _, _, infos = env.step({agent: action})
    assert infos[agent]["invalid_actions"] == 1


@pytest.mark.parametrize("bad", ["masked", 99, -1, "non_deciding"])
def test_invalid_action_raises_when_configured(bad):
    env, obs, agent = _decision_state(env={"invalid_action": "raise"})
    if bad == "masked":
        action = int(np.flatnonzero(obs[agent]["action_mask"] == 0)[0])
    elif bad == "non_deciding":
        agent, action = _non_deciding(env, obs), 1
    else:
        action = bad
    t0 = env.sim.t
    with pytest.raises(ValueError, match=re.escape(agent)):
        env.step({agent: action})
    # nothing happened: the env is still at the same decision and steps on normally
    assert env.sim.t == t0
    assert env.sim.pending_decisions().size
    _, _, _, _, infos = env.step({agent: 0})
    assert infos[agent]["invalid_actions"] == 0


# ---------------------------------------------------------------------------- bad input


def test_unknown_agent_in_actions():
    env = make(max_cycles=5)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="cav_99"):
        env.step({"cav_0": 0, "cav_99": 0})
    with pytest.raises(TypeError):
        env.step([0, 0, 0, 0])


def test_unknown_agent_spaces():
    env = make(max_cycles=5)
    with pytest.raises(KeyError, match="cav_99"):
        env.observation_space("cav_99")
    with pytest.raises(KeyError, match="cav_99"):
        env.action_space("cav_99")


def test_too_many_exits_for_max_slots():
    with pytest.raises(ValueError, match="max_slots") as exc:
        carshare_env.parallel_env("paper_campus", env={"max_slots": 3})
    assert isinstance(exc.value, ConfigError)
    assert re.search(r"node '\w+'", str(exc.value)), str(exc.value)
    assert "4" in str(exc.value)
    # 4 slots suffice on the campus
    env = carshare_env.parallel_env("paper_campus", env={"max_slots": 4}, max_cycles=3)
    obs, _ = env.reset(seed=0)
    assert env.action_space("cav_0").n == 5
    assert obs["cav_0"]["observation"].shape == (6 + 8 * 4 + 4,)


@pytest.mark.parametrize(
    "kwargs,key", [({"foo": 1}, "foo"), ({"routing": {"gamma": 1}}, "routing.gamma")]
)
def test_unknown_overrides(kwargs, key):
    with pytest.raises(ConfigError, match=re.escape(key)):
        carshare_env.parallel_env(**kwargs)


@pytest.mark.parametrize("value", [0, -1, 1.5, "10"])
def test_bad_max_cycles(value):
    with pytest.raises(ValueError, match="max_cycles"):
        carshare_env.parallel_env("grid_small", max_cycles=value)


def test_unknown_render_mode_rejected():
    with pytest.raises(ValueError, match="ansi"):
        carshare_env.parallel_env("grid_small", render_mode="ansi")
    env = carshare_env.parallel_env("grid_small", max_cycles=2)
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None  # rendering itself: tests/test_render.py


def test_step_after_end_raises():
    env = make(max_cycles=2)
    obs, _ = env.reset(seed=0)
    env.step({})
    env.step({})
    assert env.agents == []
    with pytest.raises(RuntimeError):
        env.step({})
    with pytest.raises(RuntimeError):
        env.step({"cav_0": 0})
    env.reset(seed=0)
    env.step({})  # usable again after reset


def test_step_before_reset_raises():
    env = make(max_cycles=2)
    with pytest.raises(RuntimeError):
        env.step({})


def test_reset_with_unknown_options_warns_and_works():
    env = make(max_cycles=5)
    ref, _ = make(max_cycles=5).reset(seed=4)
    with pytest.warns(UserWarning, match="x"):
        obs, infos = env.reset(seed=4, options={"x": 1})
    assert set(obs) == set(env.possible_agents)
    for a in obs:
        np.testing.assert_array_equal(obs[a]["observation"], ref[a]["observation"])
    env.step({})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env.reset(seed=4, options={})
        env.reset(seed=4, options=None)


def test_spaces_are_cached_objects():
    env = make(max_cycles=5)
    for a in env.possible_agents:
        assert env.observation_space(a) is env.observation_space(a)
        assert env.action_space(a) is env.action_space(a)
    env.reset(seed=0)
    a = env.possible_agents[0]
    before = env.observation_space(a), env.action_space(a)
    env.step({})
    assert env.observation_space(a) is before[0] and env.action_space(a) is before[1]


def test_pickup_during_reset_is_rewarded():
    """Regression: a scripted CAV starts at its pickup and boards during reset(); that pickup was
    dropped (the accumulators were zeroed at the start of step()) though its delivery was paid."""
    env = make(
        max_cycles=None,
        horizon_s=300,
        demand={"mode": "scripted", "trips": [{"cav": 0, "pickup": 3, "dropoff": 20}]},
    )
    w = env.config.env.rewards
    obs, infos = env.reset(seed=0)
    assert infos["cav_0"]["cav_phase"] == "dwell"  # boarded at t = 0
    totals = {a: {k: 0.0 for k in COMPONENTS} for a in env.agents}
    first = None
    while env.agents:
        obs, rew, _, _, infos = env.step({})
        if first is None:
            first = infos["cav_0"]["reward_components"]["pickup"]
        for a, i in infos.items():
            for k, v in i["reward_components"].items():
                totals[a][k] += v
    assert infos["cav_0"]["cav_tasks_completed"] == 1
    assert first == pytest.approx(w.pickup)
    assert totals["cav_0"]["pickup"] == pytest.approx(w.pickup)
    assert totals["cav_0"]["delivery"] == pytest.approx(w.delivery)
    for a in ("cav_1", "cav_2", "cav_3"):  # no trips: never pick up or deliver
        assert totals[a]["pickup"] == totals[a]["delivery"] == 0.0


def test_pickup_and_delivery_rewards_match_the_task_log():
    env = make(max_cycles=None, horizon_s=600)
    w = env.config.env.rewards
    rng = np.random.default_rng(1)
    obs, _ = env.reset(seed=1)
    pickups = np.zeros(len(env.possible_agents))
    deliveries = np.zeros(len(env.possible_agents))
    while env.agents:
        obs, _, _, _, infos = env.step(random_masked_actions(obs, rng))
        for a, i in infos.items():
            k = env.possible_agents.index(a)
            pickups[k] += i["reward_components"]["pickup"] / w.pickup
            deliveries[k] += i["reward_components"]["delivery"] / w.delivery
    log = env.sim.task_log.table()
    f = env.sim.fleet
    for k in range(len(env.possible_agents)):
        done = int((log["cav"] == k).sum())
        on_board = int(f.phase[k] in (DWELL, TO_DROPOFF) and not np.isnan(f.task_pickup_s[k]))
        assert deliveries[k] == pytest.approx(done)
        assert pickups[k] == pytest.approx(done + on_board)
    assert deliveries.sum() > 0


def test_step_never_exceeds_max_step_s():
    env = make(max_cycles=20, env={"max_step_s": 2.5})
    env.reset(seed=0)
    while env.agents:
        _, _, _, _, infos = env.step({})
        assert infos["cav_0"]["dt_s"] <= 2.5 + 1e-9


def test_horizon_must_be_whole_ticks():
    from carshare_env.config import ConfigError

    with pytest.raises(ConfigError, match="horizon_s"):
        carshare_env.parallel_env("paper_campus", horizon_s=100.5)


def test_max_cycles_rejects_bool():
    with pytest.raises(ValueError, match="max_cycles"):
        carshare_env.parallel_env("paper_campus", max_cycles=True)


def test_sim_time_has_no_float_drift():
    env = make(traffic={"dt_s": 0.3}, horizon_s=30.0)
    env.reset(seed=0)
    while env.agents:
        _, _, _, _, infos = env.step({})
    assert infos["cav_0"]["sim_time_s"] == 30.0
