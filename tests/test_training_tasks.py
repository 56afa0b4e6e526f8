"""Training on benchmark tasks: train-range episode seeds, validation-range evaluation, the
paired rule, curves."""

import json

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("sb3_contrib")

from carshare_agents.curves import CURVE_FILE, CurveError, learning_curve  # noqa: E402
from carshare_agents.seeds import range_of, range_seed  # noqa: E402
from carshare_agents.training import load_train_config, train  # noqa: E402
from carshare_agents.vec_env import CarShareVecEnv, episode_seed  # noqa: E402

from carshare_env.config import ConfigError, load_config  # noqa: E402

TRAIN = (1000, 2**63)  # the widest train range a task may declare
TASK = {
    "id": "carshare_env/Tiny-v0",
    "seeds": {
        "train": {"start": TRAIN[0], "stop": TRAIN[1]},
        "validation": {"start": 500, "stop": 600},
        "test": {"start": 0, "stop": 100},
    },
}
TASK_ENV = {
    "horizon_s": 200,
    "traffic": {"warmup_s": 0},
    "env": {"invalid_action": "raise"},
    "task": TASK,
}
TINY = {
    "scenario": "paper_campus",
    "env_overrides": TASK_ENV,
    "max_cycles": 4,
    "n_envs": 2,
    "total_timesteps": 300,
    "primary_metric": "total_tasks",
    "hyperparameters": {"n_steps": 16, "batch_size": 48, "n_epochs": 1},
    "evaluation": {"every_steps": 150, "validation_seeds": 2},
    "checkpoint_every_steps": 0,
    "progress_every_steps": 0,
}


@pytest.fixture(scope="module")
def task_run(tmp_path_factory):
    """A tiny training run on a task, recording every episode seed the training env copies draw."""
    drawn = []
    original = CarShareVecEnv._reset_copy

    def spy(self, c):
        out = original(self, c)
        drawn.append(int(self._current_seed[c]))
        return out

    CarShareVecEnv._reset_copy = spy
    try:
        out = tmp_path_factory.mktemp("task_run") / "run"
        result = train(load_train_config(TINY), out)
    finally:
        CarShareVecEnv._reset_copy = original
    return result, drawn


def test_training_draws_episode_seeds_only_from_the_train_range(task_run):
    _, drawn = task_run
    cfg = load_config("paper_campus", TASK_ENV)
    assert len(drawn) >= 20  # 100 env steps per copy pair / 4 per episode
    assert all(TRAIN[0] <= s < TRAIN[1] for s in drawn)
    assert {range_of(cfg, s) for s in drawn} == {"train"}  # never a validation or test seed
    assert max(drawn) > 2**32  # full width, not hashed into 32 bits
    assert len(set(drawn)) == len(drawn)


def test_episode_seeds_are_deterministic_per_run_seed_and_fill_narrow_ranges():
    def seeds(base, seed_range):
        return [episode_seed(base, c, e, seed_range) for c in range(2) for e in range(50)]

    assert seeds(7, TRAIN) == seeds(7, TRAIN)
    assert seeds(7, TRAIN) != seeds(8, TRAIN)
    narrow = seeds(7, (1000, 1004))
    assert set(narrow) == {1000, 1001, 1002, 1003}
    assert range_seed([1, 2, 3], 5, 6) == 5


def test_without_a_task_the_episode_seeds_stay_the_32_bit_stream():
    """Runs on plain scenarios (the shipped checkpoint's among them) reproduce from their
    command."""
    assert episode_seed(0, 1, 2) == int(np.random.SeedSequence([0, 1, 2]).generate_state(1)[0])
    venv = CarShareVecEnv("paper_campus", n_envs=1, overrides={"horizon_s": 60}, seed=3)
    assert venv.seed_range is None
    venv.reset()
    assert int(venv._current_seed[0]) == episode_seed(3, 0, 0) < 2**32


def test_a_task_vec_env_takes_the_train_range_from_the_config():
    venv = CarShareVecEnv("paper_campus", n_envs=1, overrides=TASK_ENV, seed=3)
    assert venv.seed_range == TRAIN
    infos = venv._reset_copy(0)
    assert infos[0]["episode_seed"] == episode_seed(3, 0, 0, TRAIN)


def test_evaluations_use_validation_seeds_and_pair_the_rule(task_run):
    result, _ = task_run
    rows = [json.loads(x) for x in (result.run_dir / "evaluations.jsonl").read_text().splitlines()]
    assert len(rows) >= 2 and rows[0]["step"] >= 150
    for r in rows:
        assert r["seeds"] == [500, 501]
        assert r["metric"] == "total_tasks"
        assert r["baseline"] == "aoi_shortest_path" and r["baseline_value"] is not None
        assert r["paired"]["n"] == 2
        assert r["paired"]["mean_diff"] == pytest.approx(r["value"] - r["baseline_value"])
    saved = load_train_config(
        result.run_dir / "config.yaml"
    )  # the resolved seeds reload (resume) unchanged
    assert saved.evaluation.seeds == (500, 501) and saved.evaluation.mode == "max"
    assert (result.run_dir / CURVE_FILE).stat().st_size > 1000
    assert (
        json.loads((result.run_dir / "summary.json").read_text())["primary_metric"] == "total_tasks"
    )


def test_learning_curve_cli_writes_the_png(task_run, tmp_path):
    from carshare_agents.curves import main

    result, _ = task_run
    out = tmp_path / "curve.png"
    assert main([str(result.run_dir), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(CurveError, match="evaluations.jsonl"):
        learning_curve(tmp_path)


def test_a_task_needs_a_declared_primary_metric():
    cfg = {k: v for k, v in TINY.items() if k != "primary_metric"}
    with pytest.raises(ConfigError, match="declare primary_metric"):
        load_train_config(cfg)


@pytest.mark.parametrize(
    "seeds, named", [([0, 1], "test"), ([1000], "train"), ([500, 650], "no range")]
)
def test_task_evaluation_seeds_outside_validation_are_refused(seeds, named):
    with pytest.raises(ConfigError, match=f"outside task.seeds.validation.*{named}"):
        load_train_config({**TINY, "evaluation": {"seeds": seeds}})


CAMPUS_TASK_CONFIG = {
    "scenario": "campus_incidents",  # phases: normal, disrupted (no congestion)
    "primary_metric": "total_tasks",
    "n_envs": 1,
    "hyperparameters": {"n_steps": 16, "batch_size": 16},
}


@pytest.mark.parametrize(
    "over, expect",
    [
        # misspelt: the nearest name of this task
        (
            {"primary_metric": "disrupted.peak_mean_aoi"},
            "did you mean 'disrupted.peak_mean_aoi_s'?",
        ),
        ({"primary_metric": "total_task"}, "did you mean 'total_tasks'?"),
        # a phase this task lacks: the same key in the phases it has
        (
            {"primary_metric": "congestion.peak_mean_aoi_s"},
            "did you mean 'normal.peak_mean_aoi_s' or 'disrupted.peak_mean_aoi_s'?",
        ),
        (
            {"evaluation": {"guard_metric": "congestion.mean_aoi_s"}},
            "evaluation.guard_metric 'congestion.mean_aoi_s' is not a metric of this scenario",
        ),
        # none declared: the example names this task's phase
        (
            {"primary_metric": None},
            "declare primary_metric (e.g. total_tasks or disrupted.peak_mean_aoi_s)",
        ),
    ],
)
def test_metric_suggestions_name_the_tasks_own_phases(over, expect):
    with pytest.raises(ConfigError) as err:
        load_train_config({**CAMPUS_TASK_CONFIG, **over})
    msg = str(err.value)
    suggested = msg.partition("did you mean")[2] or msg.partition("e.g.")[2]
    assert expect in msg and suggested and "congestion" not in suggested, msg


def test_a_default_metric_the_scenario_lacks_says_it_is_the_default():
    with pytest.raises(ConfigError) as err:
        load_train_config({"scenario": "poc_cooperative", "n_envs": 1})
    msg = str(err.value)
    assert "evaluation.metric 'congestion.peak_mean_aoi_s' (the default) is not a metric" in msg
    assert "did you mean 'normal.peak_mean_aoi_s'?" in msg


def test_env_overrides_keep_a_tasks_task_section():
    with pytest.raises(ConfigError, match=r"env_overrides.task = None would drop the task"):
        load_train_config({**CAMPUS_TASK_CONFIG, "env_overrides": {"task": None}})
    with pytest.raises(ConfigError, match=r"env_overrides.task.id = 'x/Y-v0' would change it"):
        load_train_config({**CAMPUS_TASK_CONFIG, "env_overrides": {"task": {"id": "x/Y-v0"}}})
    cfg = load_train_config(
        {
            **CAMPUS_TASK_CONFIG,
            "env_overrides": {"task": {"tuned_beta": None}, "routing": {"beta": 0.05}},
        }
    )
    assert cfg.env_overrides["routing"]["beta"] == 0.05


def test_primary_metric_sets_metric_and_direction():
    cfg = load_train_config({**TINY, "primary_metric": "normal.peak_mean_aoi_s"})
    assert (cfg.evaluation.metric, cfg.evaluation.mode) == ("normal.peak_mean_aoi_s", "min")
    assert cfg.evaluation.seeds == (500, 501)
    with pytest.raises(ConfigError, match="contradicts primary_metric"):
        load_train_config({**TINY, "evaluation": {"mode": "min"}})
    with pytest.raises(ConfigError, match="differs from primary_metric"):
        load_train_config({**TINY, "evaluation": {"metric": "empty_km"}})
    with pytest.raises(ConfigError, match="evaluation.baseline"):
        load_train_config({**TINY, "evaluation": {"baseline": "no_such_rule"}})


TASK_CONFIGS = (
    "campus_incidents",
    "grid_incidents",
    "city_incidents",
    "campus_on_demand_incidents",
)


@pytest.mark.parametrize("task", TASK_CONFIGS)
def test_task_training_configs_load_with_validation_seeds_and_a_primary_metric(task):
    from pathlib import Path

    cfg = load_train_config(
        Path(__file__).resolve().parent.parent / "configs" / "train" / f"{task}.yaml"
    )
    env = load_config(task)
    assert env.task is not None and cfg.primary_metric is not None
    assert {range_of(env, s) for s in cfg.evaluation.seeds} == {"validation"}
    assert len(cfg.evaluation.seeds) == cfg.evaluation.validation_seeds


@pytest.mark.parametrize("name", ["campus_incidents_v1", "campus_incidents_v1_diagnostic_truth"])
def test_v1_training_configs_load_on_the_v1_task_with_a_delivery_reward(name):
    from pathlib import Path

    from carshare_agents.config import env_config

    path = Path(__file__).resolve().parent.parent / "configs" / "train" / f"{name}.yaml"
    cfg = load_train_config(path)
    env = env_config(cfg)
    assert cfg.scenario == "campus_incidents_v1" and env.task.id.endswith("Campus-Incidents-v1")
    assert cfg.primary_metric == "total_tasks" and env.env.rewards.info_gain == 0.0
    assert {range_of(env, s) for s in cfg.evaluation.seeds} == {"validation"}
    assert env.env.transport_control == "policy" and env.observation.features == "route_risk"
    # the privileged check only by its own, explicitly named config
    assert env.observation.diagnostic_truth is name.endswith("_diagnostic_truth")


def test_train_resolves_a_config_built_in_code(tmp_path):
    from carshare_agents.training import TrainConfig

    cfg = TrainConfig(
        scenario="paper_campus",
        env_overrides=TASK_ENV,
        n_envs=1,
        total_timesteps=48,
        max_cycles=4,
        primary_metric="total_tasks",
        hyperparameters={"n_steps": 16, "batch_size": 48, "n_epochs": 1},
        evaluation={"validation_seeds": 1, "baseline": None},
        checkpoint_every_steps=0,
        progress_every_steps=0,
    )
    result = train(cfg, tmp_path / "run")
    row = json.loads((result.run_dir / "evaluations.jsonl").read_text().splitlines()[-1])
    assert row["seeds"] == [500] and "paired" not in row  # no baseline: no paired block


def test_rllib_wrapper_keeps_task_episodes_in_the_train_range():
    """RLlib seeds an env once and resets it without a seed afterwards."""
    from carshare_agents.rllib.env import RLlibObservationKeys

    from carshare_env.envs.parallel import CarShareParallelEnv

    def seeds(first):
        env = CarShareParallelEnv(config=load_config("paper_campus", {**TASK_ENV, "horizon_s": 30}))
        wrapper, drawn = RLlibObservationKeys(env), []
        original = env.reset
        env.reset = lambda seed=None, options=None: (
            drawn.append(seed),
            original(seed=seed, options=options),
        )[1]
        wrapper.reset(seed=first)
        for _ in range(5):
            wrapper.reset()
        return drawn

    drawn = seeds(11)
    assert drawn == seeds(11) != seeds(12)
    assert all(TRAIN[0] <= s < TRAIN[1] for s in drawn) and len(set(drawn)) == 6
    plain = RLlibObservationKeys(
        CarShareParallelEnv(config=load_config("paper_campus", {"horizon_s": 30}))
    )
    assert (
        plain._episode_seed(None) is None and plain._episode_seed(7) == 7
    )  # no task: RLlib's own seeding


def test_rllib_configs_on_a_task_take_validation_seeds_and_a_primary_metric():
    from carshare_agents.rllib.training import load_rllib_config

    base = {"scenario": "paper_campus", "env_overrides": TASK_ENV}
    with pytest.raises(ConfigError, match="declare primary_metric"):
        load_rllib_config(base)
    cfg = load_rllib_config(
        {**base, "primary_metric": "total_tasks", "evaluation": {"validation_seeds": 3}}
    )
    assert cfg.evaluation.seeds == (500, 501, 502) and cfg.evaluation.mode == "max"


def test_guard_verdict_reads_the_worse_end_of_the_relative_interval():
    from carshare_agents.validation import guard_verdict

    ok = {"relative_change": 0.01, "relative_ci95": [-0.019, 0.04]}
    bad = {"relative_change": 0.0, "relative_ci95": [-0.03, 0.03]}
    assert guard_verdict(ok, "total_tasks", 0.02)["passed"]
    assert not guard_verdict(bad, "total_tasks", 0.02)["passed"]
    # lower is better for AoI: the upper bound is the worse end
    assert guard_verdict({"relative_ci95": [-0.3, 0.01]}, "disrupted.peak_mean_aoi_s", 0.02)[
        "passed"
    ]
    assert not guard_verdict({"relative_ci95": None}, "total_tasks", 0.02)["passed"]


def test_a_guarded_run_promotes_only_non_inferior_checkpoints(tmp_path):
    cfg = {
        **TINY,
        "primary_metric": "normal.peak_mean_aoi_s",
        "evaluation": {
            "every_steps": 150,
            "validation_seeds": 2,
            "guard_metric": "total_tasks",
            "guard_margin": 0.0,
        },
    }
    result = train(load_train_config(cfg), tmp_path / "run")
    rows = [json.loads(x) for x in (result.run_dir / "evaluations.jsonl").read_text().splitlines()]
    assert rows and all(r["guard"]["metric"] == "total_tasks" for r in rows)
    assert all(r["guard"]["passed"] or not r["improved"] for r in rows)
    with pytest.raises(ConfigError, match="guard_metric 'seeds' is not a metric of this scenario"):
        load_train_config({**TINY, "evaluation": {"guard_metric": "seeds"}})
    with pytest.raises(ConfigError, match="guard_metric needs evaluation.baseline"):
        load_train_config({**TINY, "evaluation": {"guard_metric": "total_tasks", "baseline": None}})


def test_policy_env_overrides_keep_only_what_the_policy_sees_and_controls(tmp_path):
    import yaml
    from carshare_agents.checkpoint import policy_env_overrides

    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "command.txt").write_text("carshare-train ...\n")
    overrides = {
        "observation": {"features": "route_aoi"},
        "env": {"transport_control": "policy", "rewards": {"info_gain": 0.0}},
        "traffic": {"warmup_s": 0},
    }
    (run / "config.yaml").write_text(yaml.safe_dump({"env_overrides": overrides}))
    want = {"observation": {"features": "route_aoi"}, "env": {"transport_control": "policy"}}
    assert policy_env_overrides(run / "best_model.zip") == want
    assert policy_env_overrides(run / "checkpoints" / "step_000000100.zip") == want
    bare = tmp_path / "shipped.zip"
    assert policy_env_overrides(bare) == {}
    (tmp_path / "shipped.config.yaml").write_text(yaml.safe_dump({"env_overrides": overrides}))
    assert policy_env_overrides(bare) == want


def test_the_evaluator_runs_a_checkpoint_with_the_observation_it_was_trained_on(tmp_path):
    from carshare_env.evaluation.runner import run_jobs

    cfg = {
        **TINY,
        "env_overrides": {**TASK_ENV, "observation": {"features": "route_aoi"}},
        "evaluation": {"every_steps": 0, "validation_seeds": 1},
    }
    result = train(load_train_config(cfg), tmp_path / "run")
    env_cfg = load_config("paper_campus", {k: v for k, v in TASK_ENV.items() if k != "env"})
    assert env_cfg.observation.features != "route_aoi"  # the evaluated scenario's default
    (res,) = run_jobs(env_cfg, [str(result.run_dir / "final_model.zip")], [501], workers=1)
    assert res.summary["total_tasks"] >= 0
