"""RLlib PPO through train.py (local Ray and a Ray address), the run folder, interrupt + resume,
RLlib checkpoints in the evaluator, and the evaluator's Ray engine."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ray.rllib")
pytest.importorskip("torch")

import carshare_agents  # noqa: E402, F401  registers the checkpoint loaders
import carshare_baselines  # noqa: E402, F401
import ray  # noqa: E402
from carshare_agents.rllib.checkpoint import RLlibCheckpointError, RLlibPolicy, checkpoints_in  # noqa: E402
from carshare_agents.rllib.training import load_rllib_config  # noqa: E402

from carshare_env.config import load_config  # noqa: E402
from carshare_env.evaluation.policy import make_policy  # noqa: E402
from carshare_env.evaluation.runner import aggregate, run_jobs  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "configs" / "train" / "rllib_ppo_paper.yaml"
# a tiny run: 200 s episodes (~13 env steps x 3 CAVs), 500 agent-steps per iteration, evaluation on
# one seed
TINY_SET = [
    "env_overrides.horizon_s=200",
    "env_overrides.traffic.warmup_s=0",
    "num_env_runners=1",
    "hyperparameters.train_batch_size=500",
    "hyperparameters.minibatch_size=128",
    "hyperparameters.num_epochs=2",
    "evaluation.seeds=[100]",
    "evaluation.every_steps=1000",
    "evaluation.metric=total_tasks",
    "evaluation.mode=max",
    "checkpoint_every_steps=1000",
    "progress_every_steps=500",
]
EVAL_SET = {
    "horizon_s": 200,
    "traffic": {"warmup_s": 0},
    "env": {"invalid_action": "raise"},
}  # a masked action raises


def _train_cmd(*extra):
    sets = [x for item in TINY_SET for x in ("--set", item)]
    return [sys.executable, str(ROOT / "train.py"), "--engine", "rllib", *sets, *extra]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """train.py --engine rllib end to end: 2,000 agent-steps of PPO on a local 2-CPU Ray."""
    out = tmp_path_factory.mktemp("rllib") / "tiny"
    proc = subprocess.run(
        _train_cmd("--config", str(CONFIG), "--out", str(out), "--total-timesteps", "2000"),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    return out


def test_2000_step_ppo_run_writes_the_run_folder(tiny_run):
    for name in (
        "config.yaml",
        "env_config.yaml",
        "command.txt",
        "versions.json",
        "progress.csv",
        "evaluations.jsonl",
        "summary.json",
    ):
        assert (tiny_run / name).is_file() and (tiny_run / name).stat().st_size > 0, name
    for name in ("best_model", "final_model"):
        assert (tiny_run / name / "rllib_checkpoint.json").is_file(), name
    assert list((tiny_run / "tb").glob("events.out.tfevents.*"))
    steps = [s for s, _ in checkpoints_in(tiny_run)]
    assert steps and steps[0] >= 1000 and steps[-1] >= 2000
    assert not list(tiny_run.rglob("*.tmp"))
    summary = json.loads((tiny_run / "summary.json").read_text())
    assert summary["engine"] == "rllib" and 2000 <= summary["num_timesteps"] < 2500
    assert summary["ray"]["cpus"] >= 1 and summary["ray"]["nodes"] == 1
    assert summary["last_session"]["steps_per_s"] > 0
    versions = json.loads((tiny_run / "versions.json").read_text())
    assert versions["ray"].startswith("2.") and versions["gymnasium"]
    cfg = load_rllib_config(tiny_run / "config.yaml")
    assert (
        cfg.engine == "rllib"
        and cfg.total_timesteps == 2000
        and cfg.env_overrides["horizon_s"] == 200
    )
    rows = (tiny_run / "progress.csv").read_text().splitlines()
    header = rows[0].split(",")
    for key in (
        "rollout/ep_rew_mean",
        "train/value_loss",
        "train/policy_gradient_loss",
        "train/entropy_loss",
        "time/total_timesteps",
        "time/steps_per_s",
        "carshare/delivery_rate_tasks_per_min",
        "carshare/mean_aoi_s",
        "carshare/normal/peak_mean_aoi_s",
        "carshare/invalid_actions",
        "reward/delivery",
        "reward/info_gain",
        "eval/total_tasks",
    ):
        assert key in header, key
    invalid = [
        float(r.split(",")[header.index("carshare/invalid_actions")])
        for r in rows[1:]
        if r.split(",")[header.index("carshare/invalid_actions")]
    ]
    assert invalid and max(invalid) == 0.0  # the masked module never sampled a masked action
    evals = [json.loads(line) for line in (tiny_run / "evaluations.jsonl").read_text().splitlines()]
    assert evals and all(e["step"] >= 1000 for e in evals) and evals[0]["improved"]


def test_evaluator_loads_rllib_checkpoints_and_run_folders(tiny_run):
    cfg = load_config("paper_campus", EVAL_SET)
    specs = [
        str(tiny_run),
        str(tiny_run / "final_model"),
        str(tiny_run / "final_model" / "learner_group" / "learner" / "rl_module"),
    ]
    results = run_jobs(cfg, specs, [7], workers=1)
    assert all(r.summary["sim_time_s"] == 200.0 for r in results)
    with pytest.raises(RLlibCheckpointError, match="not an RLlib checkpoint"):
        from carshare_agents.rllib.checkpoint import load

        load(tiny_run / "tb")


def test_loaded_rllib_policy_never_returns_masked_actions(tiny_run):
    policy = make_policy(str(tiny_run))
    assert isinstance(policy, RLlibPolicy) and policy.owners == ["shared"]
    rng = np.random.default_rng(0)
    masks = (rng.random((300, 7)) < 0.3).astype(np.int8)
    masks[:, 0] = 1
    batch = {"observation": rng.random((300, 58)).astype(np.float32), "action_mask": masks}
    for det in (True, False):
        acts, _ = policy.predict(batch, None, None, det)
        assert masks[np.arange(300), acts].all()
    with pytest.raises(RLlibCheckpointError, match="observations of size 58"):
        policy.predict(
            {"observation": np.zeros((2, 50), np.float32), "action_mask": np.ones((2, 7), np.int8)}
        )


def _stderr_reader(proc, lines):
    for line in proc.stderr:
        lines.append(line)


def test_sigterm_then_resume_continues_the_step_counter(tiny_run, tmp_path):
    import shutil

    run = tmp_path / "resumed"
    shutil.copytree(tiny_run, run)
    events_before = set((run / "tb").glob("events.out.tfevents.*"))
    rows_before = len((run / "progress.csv").read_text().splitlines())
    proc = subprocess.Popen(
        [
            sys.executable,
            str(ROOT / "train.py"),
            "--resume",
            str(run),
            "--total-timesteps",
            "1000000",
        ],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines: list[str] = []
    reader = threading.Thread(target=_stderr_reader, args=(proc, lines), daemon=True)
    reader.start()
    try:
        deadline = time.time() + 180
        while not any("[carshare-train] step" in line for line in lines):
            assert proc.poll() is None, "".join(lines)[-4000:]
            assert time.time() < deadline, "no progress line"
            time.sleep(0.2)
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(timeout=10)
    err = "".join(lines)
    assert proc.returncode == 128 + signal.SIGTERM, err[-4000:]
    assert "interrupted at step" in err
    first = next(line for line in lines if "[carshare-train] step" in line)
    resumed_at = int(first.split("step ", 1)[1].split("/", 1)[0].replace(",", ""))
    assert (
        2004 < resumed_at <= 2004 + 600
    )  # the counter went on from the checkpoint (one more iteration)
    steps = [s for s, _ in checkpoints_in(run)]
    assert steps[-1] > 2004
    state = json.loads(
        (run / "checkpoints" / f"step_{steps[-1]:09d}" / "carshare_state.json").read_text()
    )
    assert state["num_timesteps"] == steps[-1]
    assert (
        set((run / "tb").glob("events.out.tfevents.*")) > events_before
    )  # same folder, a new event file
    assert len((run / "progress.csv").read_text().splitlines()) > rows_before
    assert "# resumed" in (run / "command.txt").read_text()


# ---------------------------------------------------------------------- a Ray address


@pytest.fixture(scope="module")
def ray_cluster():
    """A local 2-CPU Ray started here; the CLIs connect to it with --address."""
    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level="WARNING")
    try:
        yield ray.get_runtime_context().gcs_address
    finally:
        ray.shutdown()


@pytest.fixture(scope="module")
def independent_run(ray_cluster, tmp_path_factory):
    """train.py --engine rllib --address: one module per CAV, 500 agent-steps on the cluster
    above."""
    out = tmp_path_factory.mktemp("rllib") / "independent"
    proc = subprocess.run(
        _train_cmd(
            "--config",
            str(CONFIG),
            "--out",
            str(out),
            "--total-timesteps",
            "500",
            "--address",
            ray_cluster,
            "--num-env-runners",
            "1",
            "--set",
            "policy_sharing=independent",
            "--set",
            "evaluation.seeds=[]",
        ),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    return out


def test_independent_modules_train_against_a_ray_address(independent_run):
    out = independent_run
    modules = sorted(
        p.name
        for p in (out / "final_model" / "learner_group" / "learner" / "rl_module").iterdir()
        if p.is_dir()
    )
    assert modules == ["cav_0", "cav_1", "cav_2"]
    assert "--address" in (out / "command.txt").read_text()
    assert json.loads((out / "summary.json").read_text())["policy_sharing"] == "independent"
    policy = make_policy(str(out))
    assert policy.owners == ["cav_0", "cav_1", "cav_2"]
    with pytest.raises(RLlibCheckpointError, match="agent names"):
        policy.predict(
            {"observation": np.zeros((2, 58), np.float32), "action_mask": np.ones((2, 7), np.int8)}
        )


def test_ray_evaluation_on_two_seeds_matches_the_process_pool(
    ray_cluster, independent_run, tmp_path
):
    policies = ["aoi_shortest_path", "shortest_path", str(independent_run)]
    sets = [
        x
        for k, v in (("horizon_s", 200), ("traffic.warmup_s", 0), ("env.invalid_action", "raise"))
        for x in ("--set", f"{k}={v}")
    ]
    out = tmp_path / "ray_eval"
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "evaluate.py"),
            "--scenario",
            "paper_campus",
            "--policies",
            ",".join(policies),
            "--seeds",
            "2",
            "--seed-offset",
            "10",
            "--no-plots",
            "--out",
            str(out),
            "--engine",
            "ray",
            "--address",
            ray_cluster,
            *sets,
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    via_ray = json.loads((out / "metrics.json").read_text())
    cfg = load_config("paper_campus", EVAL_SET)
    local = aggregate(cfg, "paper_campus", [10, 11], run_jobs(cfg, policies, [10, 11], workers=1))
    assert json.dumps(via_ray, sort_keys=True) == json.dumps(local, sort_keys=True)
    for name in (
        "metrics.csv",
        "timeseries.csv",
        "tasks.csv",
        "summary.md",
        "config.yaml",
        "command.txt",
    ):
        assert (out / name).is_file(), name
    assert "--engine ray" in (out / "command.txt").read_text()
