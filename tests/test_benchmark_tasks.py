"""The benchmark's references and tasks (issue "a benchmark that separates policies",
sections 2-3): the perfect-information twin, the exploration reference ``aoi_patrol``,
``--tune`` on train seeds, the task scenarios and their registry ids."""

from __future__ import annotations

import json

import numpy as np
import pytest

try:  # installable as carshare_baselines; the repo's top-level folder otherwise (PYTHONPATH=.)
    import carshare_baselines  # noqa: F401
except ImportError:
    import baselines  # noqa: F401

from carshare_env.config import ConfigError, load_config
from carshare_env.evaluation import cli
from carshare_env.evaluation.runner import (
    EpisodeResult,
    _Episode,
    run_episode,
    with_policy_overrides,
)

SHORT = {"horizon_s": 400.0}


# ---------------------------------------------------------------------- perfect information


def test_full_information_twin_sees_every_edge_every_tick():
    ep = _Episode(load_config("paper_campus", SHORT), "perfect_info_aoi_shortest_path", seed=3)
    sim = ep.env.sim
    assert sim.cfg.sensing.full_information
    steps = 0
    while ep.env.agents:
        ep.step()
        steps += 1
        assert np.all(sim.twin.aoi(sim.t) == 0.0)
        np.testing.assert_array_equal(
            sim.twin.k_hat, sim.sensor_counts() / (sim.net.length_m * sim.net.lanes)
        )
    assert steps > 10
    # the physical RSUs still mark the observation's RSU flag
    assert 0 < sim.twin.rsu_covered.sum() < sim.net.num_edges


def test_perfect_info_keeps_common_random_numbers():
    base = load_config("paper_campus", SHORT)
    a, b = (
        _Episode(base, "aoi_shortest_path", seed=7),
        _Episode(base, "perfect_info_aoi_shortest_path", seed=7),
    )
    assert not a.cfg.sensing.full_information and b.cfg.sensing.full_information
    ta, tb = a.env.sim.traffic, b.env.sim.traffic
    np.testing.assert_array_equal(ta.veh.edge, tb.veh.edge)
    np.testing.assert_array_equal(ta.veh.pos_m, tb.veh.pos_m)
    np.testing.assert_array_equal(a.env.sim.fleet.pickup, b.env.sim.fleet.pickup)
    # the traffic's own generator is in the same state: the twin draws nothing from it
    assert ta.rng.bit_generator.state == tb.rng.bit_generator.state


def test_perfect_info_meets_the_same_disruptions_on_a_task():
    cfg = load_config("campus_incidents", SHORT)
    a, b = (
        _Episode(cfg, "aoi_shortest_path", seed=1001),
        _Episode(cfg, "perfect_info_aoi_shortest_path", seed=1001),
    )
    drawn = a.env.disruptions()
    assert drawn and drawn == b.env.disruptions()
    while b.env.agents:  # full information on a task: AoI 0 on every edge at every step
        b.step()
        assert np.all(b.env.sim.twin.aoi(b.env.sim.t) == 0.0)


def test_policy_env_overrides_apply_to_that_policy_only_and_must_agree():
    cfg = load_config("paper_campus")

    class Plain:
        pass

    class Full:
        env_overrides = {"sensing": {"full_information": True}}

    assert with_policy_overrides(cfg, {"a": Plain()}) is cfg
    assert with_policy_overrides(cfg, {"a": Full()}).sensing.full_information
    with pytest.raises(ValueError, match="different env overrides"):
        with_policy_overrides(cfg, {"a": Plain(), "b": Full()})


# ---------------------------------------------------------------------- aoi_patrol


@pytest.mark.parametrize("scenario", ["paper_campus", "campus_on_demand"])
def test_aoi_patrol_runs_without_invalid_actions(scenario):
    cfg = load_config(scenario, {"horizon_s": 600.0, "env": {"invalid_action": "raise"}})
    ep = _Episode(cfg, "aoi_patrol", seed=1)
    while ep.env.agents:
        ep.step()
    assert int(ep.env._invalid.sum()) == 0
    assert ep.result().summary["total_tasks"] > 0


def test_aoi_patrol_explores_in_slack():
    cfg = load_config("paper_campus")
    rule = run_episode(cfg, "aoi_shortest_path", 1000)
    patrol = run_episode(cfg, "aoi_patrol", 1000)
    # it patrols: a fresher twin after the congestion, at no more than a small cost in deliveries
    assert (
        patrol.summary["phases"]["post_congestion"]["peak_mean_aoi_s"]
        < rule.summary["phases"]["post_congestion"]["peak_mean_aoi_s"]
    )
    assert patrol.summary["total_tasks"] >= rule.summary["total_tasks"] - 1


# ---------------------------------------------------------------------- --tune


def _fake_runs(calls):
    # total tasks per beta: 0 -> 10, 0.05 -> 12, 0.1 -> 12 (a tie, broken by a lower peak AoI),
    # 0.2 -> 11
    table = {0.0: (10, 50.0), 0.05: (12, 40.0), 0.1: (12, 30.0), 0.2: (11, 20.0)}

    def run_jobs(cfg, policies, seeds, **kwargs):
        calls.append((cfg.routing.beta, list(seeds), list(policies)))
        tasks, peak = table[cfg.routing.beta]
        return [
            EpisodeResult(
                policies[0],
                s,
                {"total_tasks": tasks, "phases": {"x": {"peak_mean_aoi_s": peak}}},
                {},
                {},
            )
            for s in seeds
        ]

    return run_jobs


def test_tune_picks_most_deliveries_then_lower_peak_aoi_on_train_seeds(monkeypatch):
    calls = []
    monkeypatch.setattr(cli, "run_jobs", _fake_runs(calls))
    doc = cli.tune("paper_campus", "routing.beta", [0, 0.05, 0.1, 0.2], n_seeds=3, progress=None)
    assert doc["chosen"] == 0.1  # 12 tasks like 0.05, lower peak AoI
    assert doc["seed_range"] == "train"
    for _beta, seeds, policies in calls:
        assert seeds == [1000, 1001, 1002] and policies == ["aoi_shortest_path"]


def test_tune_draws_only_the_task_train_range(monkeypatch):
    calls = []
    monkeypatch.setattr(cli, "run_jobs", _fake_runs(calls))
    task = {"task": {"id": "carshare_env/T-v0", "seeds": {"train": {"start": 5000, "stop": 6000}}}}
    from carshare_env.config import deep_merge

    doc = cli.tune(
        "paper_campus",
        "routing.beta",
        [0, 0.05],
        n_seeds=20,
        overrides=deep_merge(task, {}),
        progress=None,
    )
    assert (
        all(s in range(5000, 6000) for _, seeds, _ in calls for s in seeds)
        and len(calls[0][1]) == 20
    )
    assert doc["chosen"] == 0.05


def test_tune_cli_real_run(tmp_path):
    out = tmp_path / "tune"
    with pytest.raises(SystemExit):  # fewer than 20 seeds is refused
        raise SystemExit(
            cli.main(
                [
                    "--scenario",
                    "paper_campus",
                    "--tune",
                    "routing.beta=0,0.05",
                    "--tune-seeds",
                    "2",
                    "--out",
                    str(out),
                ]
            )
        )
    assert (
        cli.main(
            [
                "--scenario",
                "paper_campus",
                "--tune",
                "routing.beta=0,0.05",
                "--set",
                "horizon_s=600",
                "--workers",
                "1",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    doc = json.loads((out / "tune.json").read_text())
    assert doc["seeds"] == list(range(1000, 1020)) and doc["chosen"] in (0, 0.05)


def test_task_tuned_beta_must_equal_routing_beta():
    task = {"id": "carshare_env/T-v0", "tuned_beta": 0.05}
    assert load_config("paper_campus", {"task": task}).routing.beta == 0.05
    with pytest.raises(ConfigError, match="tuned_beta"):
        load_config("paper_campus", {"task": task, "routing": {"beta": 0.1}})


# ---------------------------------------------------------------------- tasks and their ids


def _tasks():
    from carshare_env.benchmark import task_scenarios

    return sorted(task_scenarios().items())


def test_suite_tasks_and_a_held_out_map():
    from carshare_env.benchmark import SUITES, suite_tasks

    tasks = suite_tasks("carshare-v0")
    assert len(tasks) >= 5 and any(c.task.held_out for _, c in tasks)
    assert set(SUITES["carshare-v0"]) <= {name for _, name in _tasks()}
    for _, cfg in tasks:  # a suite task carries its tuned beta
        assert cfg.task.tuned_beta is not None and cfg.task.tuned_beta == cfg.routing.beta


@pytest.mark.parametrize("task_id,scenario", _tasks())
def test_task_loads_validates_and_pins_its_tuned_beta(task_id, scenario):
    cfg = load_config(scenario)
    t = cfg.task
    assert (
        t.id == task_id
        and task_id.startswith("carshare_env/")
        and task_id.endswith(f"-v{t.version}")
    )
    assert t.tuned_beta is None or t.tuned_beta == cfg.routing.beta
    assert t.seeds.train.start >= 1000 and t.seeds.test.start == 0
    assert t.test_episodes >= 50
    assert t.description


@pytest.mark.parametrize("task_id,scenario", _tasks())
def test_task_ids_are_registered_and_makeable(task_id, scenario):
    import gymnasium
    import pettingzoo

    import carshare_env  # noqa: F401  registers on import

    assert task_id in gymnasium.registry
    assert task_id in pettingzoo.parallel_registry and task_id in pettingzoo.aec_registry
    assert gymnasium.registry[task_id].kwargs == {"scenario": scenario}
    par = pettingzoo.make("parallel", task_id)
    assert par.config.name == load_config(scenario).name
    obs, _ = par.reset(seed=0)
    assert set(obs) == set(par.possible_agents)
    single = gymnasium.make(task_id)
    single.reset(seed=0)
    single.close()
    aec = pettingzoo.make("aec", task_id)
    aec.reset(seed=0)


CAMPUS_TASK = "carshare_env/Campus-Incidents-v0"


def _makers():
    import gymnasium
    import pettingzoo

    import carshare_env  # noqa: F401  registers on import

    return {
        "gymnasium": lambda **kw: gymnasium.make(CAMPUS_TASK, **kw),
        "parallel": lambda **kw: pettingzoo.make("parallel", CAMPUS_TASK, **kw),
        "aec": lambda **kw: pettingzoo.make("aec", CAMPUS_TASK, **kw),
    }


@pytest.mark.parametrize("maker", ["gymnasium", "parallel", "aec"])
@pytest.mark.parametrize(
    "kwargs, words",
    [
        # the case: it built paper_campus, with no task and no disruptions
        ({"scenario": "paper_campus"}, "scenario='paper_campus' would replace it"),
        ({"config": {"horizon_s": 60}}, "config= would replace it"),
        ({"task": None}, "task = None would drop the task"),
        ({"task": {"id": "mine/Other-v0"}}, "task.id = 'mine/Other-v0' would change it"),
        ({"task": {"seeds": {"test": {"start": 0, "stop": 5}}}}, "task.seeds = "),
    ],
)
def test_a_task_id_refuses_what_would_replace_its_task(maker, kwargs, words):
    with pytest.raises(ConfigError) as err:
        _makers()[maker](**kwargs)
    msg = str(err.value)
    assert words in msg and CAMPUS_TASK in msg and len(msg.splitlines()) == 1, msg


def test_a_task_id_takes_env_options_and_config_overrides():
    make = _makers()
    par = make["parallel"](
        scenario="campus_incidents",  # its own scenario is no replacement
        max_cycles=7,
        env={"infos": "flat", "action_mask": "info"},
        routing={"beta": 0.05},
        task={"tuned_beta": None},  # the documented way to try another beta
    )
    cfg = par.config
    assert (cfg.name, cfg.task.id, par.max_cycles) == ("campus_incidents", CAMPUS_TASK, 7)
    assert (cfg.env.infos, cfg.env.action_mask, cfg.routing.beta) == ("flat", "info", 0.05)
    assert cfg.disruptions.incidents.count == (8, 12)
    single = make["gymnasium"](env={"infos": "lean"})
    assert single.unwrapped.par.config.task.id == CAMPUS_TASK
    single.close()


def test_large_city_candidate_validates():
    from pathlib import Path

    path = (
        Path(__file__).resolve().parents[1] / "configs" / "benchmark" / "large_city_incidents.yaml"
    )
    cfg = load_config(str(path))
    assert (
        cfg.task.id == "carshare_env/LargeCity-Incidents-v0"
        and cfg.task.tuned_beta == cfg.routing.beta
    )
    assert cfg.task.test_episodes == 10 and cfg.fleet.n_cavs == 200
