"""The compiled tick loops reproduce the numpy reference code bit for bit."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

import carshare_env
from carshare_env.config import scenario_names
from carshare_env.core import kernels, routing_kernels

pytestmark = pytest.mark.skipif(not kernels.AVAILABLE, reason="numba not installed")

# (scenario, env steps, overrides that keep the run short)
SHRINK = {
    "city_large": {"horizon_s": 30},
}


def engine(compiled: bool) -> dict:
    """The override that forces an engine (config ``simulator.kernels``)."""
    return {"simulator": {"kernels": "numba" if compiled else "numpy"}}


def rollout(scenario: str, compiled: bool, steps: int, seed: int = 3, **over):
    over = {**SHRINK.get(scenario, {}), **over, **engine(compiled)}
    env = carshare_env.parallel_env(scenario, **over)
    assert env.sim.kernels == ("numba" if compiled else "numpy")
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=seed)
    trace = []
    for _ in range(steps):
        if not env.agents:
            obs, _ = env.reset()
        acts = {a: int(rng.choice(np.flatnonzero(obs[a]["action_mask"]))) for a in env.agents}
        obs, rew, _, _, infos = env.step(acts)
        trace.append(
            (env.sim.t, sorted(rew.items()), [o["observation"].copy() for o in obs.values()])
        )
    return env.sim, trace


def assert_same_run(fast, trace_fast, ref, trace_ref) -> None:
    """The compiled run equals the numpy reference: every step's time, rewards and observations,
    the metric series, vehicles, twin, accumulators, task log, teleports and traffic RNG state."""
    for (t1, r1, o1), (t2, r2, o2) in zip(trace_fast, trace_ref, strict=True):
        assert t1 == t2 and r1 == r2
        for a, b in zip(o1, o2, strict=True):
            np.testing.assert_array_equal(a, b)
    for name, arr in ref.metrics.as_dict().items():
        np.testing.assert_array_equal(fast.metrics.as_dict()[name], arr, err_msg=name)
    for name in ("edge", "pos_m", "wait_s", "active"):
        np.testing.assert_array_equal(
            getattr(fast.traffic.veh, name), getattr(ref.traffic.veh, name), err_msg=name
        )
    np.testing.assert_array_equal(fast.twin.k_hat, ref.twin.k_hat)
    np.testing.assert_array_equal(fast.twin.u_prime, ref.twin.u_prime)
    np.testing.assert_array_equal(fast.info_gain_acc, ref.info_gain_acc)
    np.testing.assert_array_equal(fast.odometer_m, ref.odometer_m)
    assert fast.task_log.rows == ref.task_log.rows
    assert fast.traffic.teleports == ref.traffic.teleports
    assert fast.traffic.rng.bit_generator.state == ref.traffic.rng.bit_generator.state


@pytest.mark.parametrize("scenario", scenario_names())
def test_compiled_loop_reproduces_the_numpy_reference(scenario):
    steps = 15 if scenario == "city_large" else 300
    fast, trace_fast = rollout(scenario, True, steps)
    ref, trace_ref = rollout(scenario, False, steps)
    assert_same_run(fast, trace_fast, ref, trace_ref)


DRAWN = {
    "disruptions": {
        "incidents": {"count": [2, 3], "speed_factor": [0.5, 1.0], "capacity_factor": [0.5, 1.0]},
        "surges": {"count": [1, 2], "phase": None, "start_s": [0, 200]},
        "rsu_outages": {"count": [1, 2], "phase": None, "start_s": [0, 300]},
    }
}


@pytest.mark.parametrize("scenario", ["paper_campus", "grid_small"])
def test_compiled_loop_reproduces_drawn_disruptions(scenario):
    """Drawn incidents and surges are schedule breakpoints the compiled loop stops at; RSU
    outages change the arrays the compiled sensing reads."""
    fast, trace_fast = rollout(scenario, True, 400, **DRAWN)
    ref, trace_ref = rollout(scenario, False, 400, **DRAWN)
    assert fast.disruptions_table() == ref.disruptions_table() and fast.disruptions.n_surges > 0
    assert_same_run(fast, trace_fast, ref, trace_ref)


def test_compiled_loop_reproduces_a_policy_driving_loaded_cavs_too():
    """transport_control: policy — boarding ends in Python, where the CAV becomes pending."""
    over = {"env": {"transport_control": "policy"}}
    fast, trace_fast = rollout("paper_campus", True, 300, **over)
    ref, trace_ref = rollout("paper_campus", False, 300, **over)
    assert [x[:2] for x in trace_fast] == [x[:2] for x in trace_ref]
    assert fast.task_log.rows == ref.task_log.rows and len(ref.task_log) > 0
    np.testing.assert_array_equal(
        fast.metrics.as_dict()["mean_aoi_s"], ref.metrics.as_dict()["mean_aoi_s"]
    )


def test_compiled_loop_reproduces_teleports_and_spillback():
    """A crowded grid: vehicles wait at full edges and are teleported after max_wait_s."""
    over = {"traffic": {"n_vehicles": 600, "max_wait_s": 3.0}, "horizon_s": 120}
    sims = []
    for compiled in (True, False):
        env = carshare_env.parallel_env("grid_small", **over, **engine(compiled))
        env.reset(seed=1)
        while env.agents:
            env.step({a: 0 for a in env.agents})
        sims.append(env.sim)
    fast, ref = sims
    assert ref.traffic.teleports > 0
    assert fast.traffic.teleports == ref.traffic.teleports
    np.testing.assert_array_equal(fast.traffic.veh.edge, ref.traffic.veh.edge)
    np.testing.assert_array_equal(
        fast.metrics.as_dict()["mean_aoi_s"], ref.metrics.as_dict()["mean_aoi_s"]
    )


@pytest.mark.parametrize("n", [0, 1, 7, 8, 9, 127, 128, 129, 1000, 4099, 70001])
def test_pairwise_sum_matches_numpy(n):
    a = np.random.default_rng(n).random(n) * 10.0 ** np.random.default_rng(n + 1).uniform(-3, 3, n)
    assert 0.0 + kernels.pairwise_sum(a, 0, n) == np.sum(a)


def test_pairwise_sum_matches_numpy_on_long_arrays():
    """Long reductions (numpy >= 2.3 sums them pairwise across its 8192-element buffers)."""
    rng = np.random.default_rng(7)
    for n in rng.integers(8193, 60000, 40):
        a = np.abs(rng.normal(size=n)) * 10.0 ** rng.uniform(-4, 1, n)
        assert 0.0 + kernels.pairwise_sum(a, 0, n) == np.sum(a), n


def test_without_numba_the_numpy_code_runs():
    code = (
        "import carshare_env; from carshare_env.core import kernels; assert not kernels.AVAILABLE;"
        "env = carshare_env.parallel_env('grid_small'); env.reset(seed=0);"
        "assert (env.sim.kernels, env.sim.kernels_reason) == ('numpy', 'CARSHARE_ENV_NUMBA=0');"
        "[env.step({a: 0 for a in env.agents}) for _ in range(5)];"
        "from carshare_env import ConfigError\n"
        "try: carshare_env.parallel_env('grid_small', simulator={'kernels': 'numba'})\n"
        "except ConfigError as e: print('ok' if 'simulator.kernels' in str(e) else e)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        env={**os.environ, "CARSHARE_ENV_NUMBA": "0"},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def _core_run(scenario: str, compiled: bool, until_s: float, **over):
    from carshare_env.core.simulator import Simulator

    sim = Simulator(carshare_env.load_config(scenario, {**over, **engine(compiled)}))
    sim.reset(5)
    sim.run(until_s=until_s)
    return sim


@pytest.mark.parametrize(
    ("scenario", "until_s", "over"),
    [
        ("paper_campus", 900.0, {}),
        ("grid_small", 600.0, {}),
        ("grid_small", 300.0, {"traffic": {"dt_s": 0.2}}),  # not a power of 2: autopilot in Python
        ("poc_cooperative", 300.0, {}),
        ("city_large", 20.0, {}),
    ],
)
def test_autopilot_in_the_compiled_loop_matches_the_reference(scenario, until_s, over):
    """Every CAV on the autopilot: the loop decides at nodes with numpy's own exp factors."""
    fast = _core_run(scenario, True, until_s, **over)
    ref = _core_run(scenario, False, until_s, **over)
    assert (fast.planner.auto_beta >= 0) == ("traffic" not in over)
    assert fast.task_log.rows == ref.task_log.rows
    np.testing.assert_array_equal(fast.fleet.next_edge, ref.fleet.next_edge)
    np.testing.assert_array_equal(fast.traffic.veh.edge, ref.traffic.veh.edge)
    for name, arr in ref.metrics.as_dict().items():
        np.testing.assert_array_equal(fast.metrics.as_dict()[name], arr, err_msg=name)


def test_early_stopped_search_is_exact_on_the_needed_nodes():
    from scipy.sparse.csgraph import dijkstra

    from carshare_env.core.simulator import Simulator

    sim = Simulator("grid_small")
    r = sim.router
    w = sim.net.t_free_s * np.random.default_rng(0).uniform(1.0, 3.0, sim.net.num_edges)
    r._csr.data[:] = w[r._perm]
    full = dijkstra(r._csr, directed=True, indices=[7])[0]
    need = np.array([8, 2, 30])
    part = r.costs_to(np.array([7]), w, need=[need])[0]
    np.testing.assert_array_equal(part[need], full[need])
    assert np.isinf(part).any()  # it stopped early
    np.testing.assert_array_equal(part[np.isfinite(part)], full[np.isfinite(part)])


def test_the_one_slot_scoring_matches_the_numpy_slot_costs():
    """routing_kernels.slot_costs_to_targets (used by the compiled autopilot and decision
    costs) gives Simulator.slot_costs' numpy values, rows without a target left untouched."""
    from carshare_env.core.simulator import Simulator

    cfg = carshare_env.load_config("grid_small", engine(False))
    sim = Simulator(cfg)
    sim.reset(2)
    sim.run(until_s=200.0)
    cavs = np.arange(sim.n_cavs, dtype=np.int64)
    targets = np.random.default_rng(1).integers(0, sim.net.num_nodes, len(cavs))
    targets[1] = -1
    w = sim.route_weights(0.0)
    _, _, graph = sim.planner.compiled_inputs
    out = np.full((len(cavs), graph[0].shape[1]), -7.0)
    routing_kernels.slot_costs_to_targets(cavs, targets, w, sim.cav_edge, graph, out)
    ref, _ = sim.slot_costs(cavs, 0.0, np.maximum(targets, 0))
    rows = targets >= 0
    np.testing.assert_array_equal(out[rows], ref[rows])
    assert (out[1] == -7.0).all()


def test_a_snapshot_moves_between_engines():
    """The engine is no part of a snapshot: taken under numba, it loads under numpy (and
    back), and both replay the same steps."""
    envs = [carshare_env.parallel_env("paper_campus", **engine(c)) for c in (True, False)]
    envs[0].reset(seed=2)
    for _ in range(10):
        envs[0].step({})
    snap = envs[0].state_dict()
    envs[1].load_state_dict(snap)
    assert envs[1].sim.kernels == "numpy" and envs[1].sim.traffic.compiled is False
    steps = [[sorted(e.step({})[1].items()) for _ in range(10)] for e in envs]
    assert steps[0] == steps[1]
    np.testing.assert_array_equal(envs[0].sim.traffic.veh.edge, envs[1].sim.traffic.veh.edge)
    envs[0].load_state_dict(envs[1].state_dict())
    assert envs[0].sim.kernels == "numba" and envs[0].sim.fused


def test_the_loops_static_tuples_stay_the_simulators_own_arrays():
    """kernels.advance reads its static inputs from tuples built once by their owners
    (kernels.INPUTS: Traffic.tick_inputs, DigitalTwin.sensing_inputs, Planner.compiled_inputs
    and the simulator's kernels.PARAMS), each as long as its list of names; after resets and
    a snapshot's restore they are still the very objects the simulator holds, so the loop
    can never run on stale copies."""
    from carshare_env.core import fleet, metrics, traffic_kernels, twin_kernels
    from carshare_env.core.simulator import Simulator

    sim = Simulator("grid_incidents")
    inputs = sim._loop_inputs
    tick, sensing, plan, params = inputs
    assert len(inputs) == len(kernels.INPUTS) and len(params) == len(kernels.PARAMS)
    assert len(tick) == len(traffic_kernels.TICK_INPUTS)
    assert len(sensing) == len(twin_kernels.SENSING_INPUTS)
    assert len(plan[1]) == len(routing_kernels.EQ2) and len(plan[2]) == len(routing_kernels.GRAPH)
    snap = sim.state_dict()
    sim.reset(3)
    sim.run(until_s=60.0)
    sim.load_state_dict(snap)
    assert sim._loop_inputs is inputs
    assert sim.traffic.tick_inputs is tick and sim.twin.sensing_inputs is sensing
    assert sim.planner.compiled_inputs is plan and plan[1] is sim.planner.eq2_inputs
    assert params[2] is sim._phase_starts and params[4] is sim.controlled_cavs
    # the state tuples are built per call, of the arrays the owners hold now
    f = sim.fleet.loop_state()
    assert len(f) == len(fleet.LOOP_STATE)
    assert all(a is getattr(sim.fleet, n) for a, n in zip(f, fleet.LOOP_STATE, strict=True))
    assert len(sim.twin.loop_state()) == len(twin_kernels.STATE)
    assert len(sim.traffic.loop_state()) == len(traffic_kernels.STATE)
    assert len(sim.metrics.loop_state(0)) == len(metrics.STATE)
    assert len(sim._totals()) == len(kernels.TOTALS)
