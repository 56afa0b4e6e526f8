"""Trained agents: the SB3 VecEnv adapter, masks, training CLI, checkpoints, resume, loader."""

import json
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("sb3_contrib")

import carshare_agents  # noqa: E402, F401  registers the sb3 checkpoint loader
import torch as th  # noqa: E402
from carshare_agents.checkpoint import CheckpointError, IndependentPolicy, load_model, read_meta  # noqa: E402
from carshare_agents.cli import main as train_main  # noqa: E402
from carshare_agents.training import load_train_config, train  # noqa: E402
from carshare_agents.vec_env import CarShareVecEnv, SingleCavVecEnv  # noqa: E402
from conftest import SHORT, python_without  # noqa: E402
from sb3_contrib import MaskablePPO  # noqa: E402
from sb3_contrib.common.maskable.utils import get_action_masks, is_masking_supported  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402

from carshare_env.config import ConfigError, load_config  # noqa: E402
from carshare_env.evaluation.cli import main as evaluate_main  # noqa: E402
from carshare_env.evaluation.policy import make_policy  # noqa: E402
from carshare_env.evaluation.runner import run_jobs  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "train" / "maskable_ppo_paper.yaml"
STRICT = {**SHORT, "env": {"invalid_action": "raise"}}
# a tiny run: 1 env copy x 3 CAVs, rollouts of 64 x 3 = 192 steps, evaluation on one short held-out
# seed
TINY_SET = [
    "n_envs=1",
    "hyperparameters.n_steps=64",
    "hyperparameters.batch_size=64",
    "hyperparameters.n_epochs=2",
    "env_overrides.horizon_s=200",
    "env_overrides.traffic.warmup_s=0",
    "env_overrides.env.invalid_action=raise",
    "evaluation.seeds=[100]",
    "evaluation.every_steps=150",
    "evaluation.metric=total_tasks",
    "evaluation.mode=max",
    "checkpoint_every_steps=100",
    "progress_every_steps=0",
]
TINY = {
    "n_envs": 1,
    "hyperparameters": {"n_steps": 64, "batch_size": 64, "n_epochs": 2},
    "env_overrides": STRICT,
    "evaluation": {"seeds": [100], "every_steps": 150, "metric": "total_tasks", "mode": "max"},
    "checkpoint_every_steps": 100,
    "progress_every_steps": 0,
}
EVAL_TINY = [
    "--set",
    "horizon_s=200",
    "--set",
    "traffic.warmup_s=0",
    "--set",
    "env.invalid_action=raise",
    "--workers",
    "1",
    "--no-plots",
    "--seeds",
    "1",
    "--seed-offset",
    "100",
]


def _sets(items):
    return [x for item in items for x in ("--set", item)]


def _train_cmd(out, *extra):
    return [
        sys.executable,
        str(ROOT / "train.py"),
        "--config",
        str(CONFIG),
        "--out",
        str(out),
        *_sets(TINY_SET),
        *extra,
    ]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """train.py end to end in a subprocess, ~300 steps."""
    out = tmp_path_factory.mktemp("runs") / "tiny"
    proc = subprocess.run(
        _train_cmd(out, "--total-timesteps", "300"),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert proc.returncode == 0, proc.stderr
    return out


# ---------------------------------------------------------------------- the adapter


def test_masks_reach_maskable_ppo():
    venv = CarShareVecEnv("paper_campus", n_envs=2, overrides=SHORT, seed=3)
    assert venv.num_envs == 6 and venv.action_space.n == 7
    obs = venv.reset()
    assert is_masking_supported(venv)
    model = MaskablePPO("MultiInputPolicy", venv, n_steps=16, batch_size=32, seed=0, device="cpu")
    deciding = 0
    for _ in range(60):
        masks = get_action_masks(venv)
        assert masks.dtype == bool and masks.shape == (6, 7)
        assert np.array_equal(masks, obs["action_mask"].astype(bool))
        assert np.array_equal(masks, venv.action_masks())
        actions, _ = model.predict(obs, action_masks=masks, deterministic=False)
        assert masks[np.arange(6), actions].all()
        deciding += int(masks[:, 1:].any(axis=1).sum())
        obs, _, _, infos = venv.step(actions)
        assert all(info["invalid_actions"] == 0 for info in infos)
    assert deciding > 20  # decisions did happen


def test_no_illegal_action_over_thousands_of_steps_with_a_tiny_trained_model():
    venv = CarShareVecEnv(
        "paper_campus", n_envs=2, overrides=STRICT, seed=5
    )  # a masked action raises
    model = MaskablePPO(
        "MultiInputPolicy", venv, n_steps=32, batch_size=96, n_epochs=2, seed=1, device="cpu"
    )
    model.learn(192)
    obs = venv.reset()
    steps = 0
    while steps < 2400:
        actions, _ = model.predict(obs, action_masks=venv.action_masks(), deterministic=False)
        obs, _, _, infos = venv.step(actions)
        steps += venv.num_envs
        assert max(info["invalid_actions"] for info in infos) == 0
    assert venv.episodes_done >= 4


def test_truncation_sets_terminal_observation_and_reproducible_seeds():
    def rollout(seed):
        venv = CarShareVecEnv("paper_campus", n_envs=2, overrides=SHORT, seed=seed)
        obs = venv.reset()
        seen, trace = 0, []
        while seen < 2:
            obs, rewards, dones, infos = venv.step(np.zeros(venv.num_envs, np.int64))
            trace.append(rewards.copy())
            for c in range(2):
                rows = range(3 * c, 3 * c + 3)
                flags = {bool(dones[i]) for i in rows}
                assert len(flags) == 1  # a copy's CAVs truncate together
                if dones[3 * c]:
                    seen += 1
                    for i in rows:
                        term = infos[i]["terminal_observation"]
                        assert infos[i]["TimeLimit.truncated"] is True
                        assert venv.observation_space.contains(term)
                        assert term["observation"][-1] > 0.9  # episode progress at the horizon
                        assert obs["observation"][i][-1] < 0.2  # the copy was reset
                        assert {"r", "l", "t", "reward_delivery"} <= set(infos[i]["episode"])
                    stats = infos[3 * c]["carshare_episode"]
                    assert stats["sim_time_s"] == 200.0 and "normal" in stats["phases"]
                    assert "carshare_episode" not in infos[3 * c + 1]
        return np.concatenate(trace)

    a, b, c = rollout(7), rollout(7), rollout(8)
    assert np.array_equal(a, b)
    assert not (len(a) == len(c) and np.array_equal(a, c))


# ---------------------------------------------------------------------- training CLI


def test_train_py_end_to_end_writes_the_run_folder(tiny_run):
    for name in (
        "config.yaml",
        "env_config.yaml",
        "command.txt",
        "versions.json",
        "best_model.zip",
        "final_model.zip",
        "progress.csv",
        "evaluations.jsonl",
        "summary.json",
    ):
        assert (tiny_run / name).is_file() and (tiny_run / name).stat().st_size > 0, name
    assert list((tiny_run / "tb").glob("events.out.tfevents.*"))
    assert list((tiny_run / "checkpoints").glob("step_*.zip"))
    assert not list(tiny_run.rglob("*.tmp"))
    versions = json.loads((tiny_run / "versions.json").read_text())
    assert {
        "python",
        "numpy",
        "torch",
        "stable_baselines3",
        "sb3_contrib",
        "gymnasium",
        "pettingzoo",
        "carshare_env",
        "git_revision",
    } <= set(versions)
    assert "--total-timesteps 300" in (tiny_run / "command.txt").read_text()
    cfg = load_train_config(tiny_run / "config.yaml")
    assert cfg.n_envs == 1 and cfg.total_timesteps == 300 and cfg.env_overrides["horizon_s"] == 200
    header = (tiny_run / "progress.csv").read_text().splitlines()[0]
    for key in (
        "carshare/delivery_rate_tasks_per_min",
        "carshare/mean_aoi_s",
        "carshare/normal/peak_mean_aoi_s",
        "carshare/twin_error",
        "reward/delivery",
        "reward/info_gain",
        "eval/total_tasks",
        "rollout/ep_rew_mean",
    ):
        assert key in header, key
    model, meta = load_model(tiny_run / "final_model.zip")
    assert meta["algorithm"] == "maskable_ppo" and model.num_timesteps >= 300


def test_the_documented_short_run_runs_as_written(tmp_path):
    """docs/training.md's short run, exactly as written (its own folder swapped for one under
    tmp_path): a run folder with one PPO update (3,072 steps), a checkpoint and the best model."""
    text = (ROOT / "docs" / "training.md").read_text()
    block = text.split("<!-- short-run:start -->", 1)[1].split("<!-- short-run:end -->", 1)[0]
    (command,) = [x for x in block.strip().splitlines() if not x.startswith("```")]
    args = shlex.split(command)
    assert args[:2] == ["python", "train.py"] and args.count("--out") == 1
    out = tmp_path / "short"
    args[args.index("--out") + 1] = str(out)
    proc = subprocess.run(
        [sys.executable, *args[1:]], cwd=ROOT, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["num_timesteps"] == 3072
    assert (out / "best_model.zip").is_file() and (out / "final_model.zip").is_file()


def test_kill_mid_run_then_resume(tmp_path):
    out = tmp_path / "killed"
    proc = subprocess.Popen(
        _train_cmd(out, "--total-timesteps", "1000000", "--set", "checkpoint_every_steps=60"),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.time() + 120
        while not list((out / "checkpoints").glob("step_*.zip")):
            assert proc.poll() is None and time.time() < deadline, (
                proc.stderr.read() if proc.poll() is not None else "timeout"
            )
            time.sleep(0.1)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "interrupted at step" in err
    last = sorted((out / "checkpoints").glob("step_*.zip"))[-1]
    killed_at = read_meta(last)["num_timesteps"]
    assert killed_at > 0 and load_model(last)[0].num_timesteps == killed_at
    assert not (out / "final_model.zip").exists()
    events_before = set((out / "tb").glob("events.out.tfevents.*"))
    assert events_before

    assert train_main(["--resume", str(out), "--total-timesteps", str(killed_at + 200)]) == 0
    final, _ = load_model(out / "final_model.zip")
    assert final.num_timesteps > killed_at
    events_after = set((out / "tb").glob("events.out.tfevents.*"))
    assert events_before < events_after  # the earlier event files are kept, in the same folder
    assert "--resume" in (out / "command.txt").read_text()


def test_same_seed_gives_identical_weights(tmp_path):
    cfg = load_train_config(CONFIG, {**TINY, "total_timesteps": 192})
    state = []
    for name in ("a", "b"):
        train(cfg, tmp_path / name)
        state.append(load_model(tmp_path / name / "final_model.zip")[0].policy.state_dict())
    other = load_train_config(CONFIG, {**TINY, "total_timesteps": 192, "seed": 1})
    train(other, tmp_path / "c")
    state.append(load_model(tmp_path / "c" / "final_model.zip")[0].policy.state_dict())
    assert state[0].keys() == state[1].keys()
    assert all(th.equal(state[0][k], state[1][k]) for k in state[0])
    assert not all(th.equal(state[0][k], state[2][k]) for k in state[0])


# --------------------------------------------------------------------- checkpoints in the evaluator


def test_evaluator_accepts_a_checkpoint_and_a_run_folder(tiny_run, tmp_path):
    out = tmp_path / "eval"
    policies = f"{tiny_run / 'best_model.zip'},{tiny_run},aoi_shortest_path"
    assert (
        evaluate_main(
            ["--scenario", "paper_campus", "--policies", policies, "--out", str(out), *EVAL_TINY]
        )
        == 0
    )
    metrics = json.loads((out / "metrics.json").read_text())
    assert {"tiny/best_model", f"{tiny_run.parent.name}/tiny", "aoi_shortest_path"} == set(
        metrics["policies"]
    )


@pytest.mark.parametrize("scenario", ["grid_small", "campus_on_demand"])
def test_paper_campus_checkpoint_runs_on_other_maps(tiny_run, scenario):
    cfg = load_config(scenario, STRICT)  # any masked action would raise
    res = run_jobs(cfg, [str(tiny_run / "final_model.zip")], [0], workers=1)
    assert res[0].summary["sim_time_s"] == 200.0


def test_loaded_policies_never_return_masked_actions(tmp_path):
    rng = np.random.default_rng(0)
    venv = CarShareVecEnv("paper_campus", n_envs=1, overrides=SHORT, seed=0, role_features=True)
    for cls, env in (
        (PPO, CarShareVecEnv("paper_campus", n_envs=1, overrides=SHORT, seed=0)),
        (MaskablePPO, venv),
    ):
        cls("MultiInputPolicy", env, n_steps=8, batch_size=24, seed=0, device="cpu").save(
            tmp_path / f"{cls.__name__}.zip"
        )
        policy = make_policy(str(tmp_path / f"{cls.__name__}.zip"))
        masks = (rng.random((400, 7)) < 0.3).astype(np.int8)
        masks[:, 0] = 1
        batch = {"observation": rng.random((400, 58)).astype(np.float32), "action_mask": masks}
        for det in (True, False):
            acts, _ = policy.predict(
                batch, None, None, det, agents=[f"cav_{i % 5}" for i in range(400)]
            )
            assert masks[np.arange(400), acts].all()
    with pytest.raises(CheckpointError, match="agent names"):
        make_policy(str(tmp_path / "MaskablePPO.zip")).predict(batch)


def test_import_without_torch_registers_the_loader():
    code = (
        "import carshare_agents\nfrom carshare_env.evaluation.policy import _LOADERS\n"
        "assert [n for n, _, _ in _LOADERS] == ['sb3', 'rllib']\n"
        "assert 'torch' not in sys.modules\n"
    )
    proc = python_without(("torch", "stable_baselines3", "sb3_contrib", "ray"), code)
    assert proc.returncode == 0, proc.stderr


# ---------------------------------------------------------------------- errors


def test_bad_config_keys_are_named(tmp_path, capsys):
    with pytest.raises(ConfigError, match=r"hyperparameters\.learnin_rate"):
        load_train_config(CONFIG, {"hyperparameters": {"learnin_rate": 1e-3}})
    with pytest.raises(ConfigError, match=r"hyperparameters\.policy_kwargs\.activation_fn"):
        load_train_config(
            CONFIG, {"hyperparameters": {"policy_kwargs": {"activation_fn": "nn.ReLU"}}}
        )
    with pytest.raises(ConfigError, match=r"unknown key .env_overrides\.routing\.betta."):
        load_train_config(CONFIG, {"env_overrides": {"routing": {"betta": 0.1}}})
    with pytest.raises(ConfigError, match="evaluation.metric 'rush.peak_mean_aoi_s'"):
        load_train_config(CONFIG, {"evaluation": {"metric": "rush.peak_mean_aoi_s"}})
    with pytest.raises(ConfigError, match="batch_size"):
        load_train_config(CONFIG, {"hyperparameters": {"batch_size": 100000}})
    assert (
        train_main(["--config", str(CONFIG), "--out", str(tmp_path / "x"), "--set", "n_env=2"]) == 2
    )
    assert "unknown key 'n_env'" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    assert (
        train_main(["--config", str(tmp_path / "missing.yaml"), "--out", str(tmp_path / "m")]) == 2
    )
    assert "does not exist" in capsys.readouterr().err


def test_resume_of_a_missing_run_folder_is_a_clear_error(tmp_path, capsys):
    assert train_main(["--resume", str(tmp_path / "no_such_run")]) == 2
    err = capsys.readouterr().err
    assert "no_such_run" in err and "does not exist" in err


def test_incompatible_checkpoint_is_a_clear_error(tiny_run, tmp_path, capsys):
    venv = CarShareVecEnv("paper_campus", n_envs=1, overrides={**SHORT, "env": {"max_slots": 8}})
    with pytest.raises(CheckpointError, match=r"observation\(58,\).*observation\(74,\)"):
        load_model(tiny_run / "final_model.zip", env=venv)
    # the evaluator on an env with other spaces
    assert (
        evaluate_main(
            [
                "--scenario",
                "paper_campus",
                "--policies",
                str(tiny_run),
                "--out",
                str(tmp_path / "e"),
                "--set",
                "env.max_slots=8",
                *EVAL_TINY,
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "size 58" in err and "(74,)" in err
    # resuming a run with an env override that changes the spaces
    assert train_main(["--resume", str(tiny_run), "--set", "env_overrides.env.max_slots=8"]) == 2
    err = capsys.readouterr().err
    assert "does not fit" in err and "observation(58,)" in err and "observation(74,)" in err


def test_ppo_and_agent_conditioned_runs(tmp_path):
    ppo = ROOT / "configs" / "train" / "ppo_paper.yaml"
    with pytest.raises(ConfigError, match="invalid_action: raise"):
        load_train_config(
            ppo, {**TINY}
        )  # plain PPO samples masked actions: strict masks would stop it
    tiny = {**TINY, "env_overrides": SHORT, "total_timesteps": 192, "independent": True}
    result = train(load_train_config(ppo, tiny), tmp_path / "ppo_roles")
    assert result.final_model.is_file() and result.best_model.is_file() and not result.interrupted
    model, meta = load_model(result.final_model)
    assert meta["algorithm"] == "ppo" and model.observation_space["role"].shape == (3,)
    cfg = load_config("grid_small", STRICT)  # 4 CAVs on 3 roles; a masked action would raise
    assert (
        run_jobs(cfg, [str(tmp_path / "ppo_roles")], [0], workers=1)[0].summary["sim_time_s"]
        == 200.0
    )


def test_resuming_a_checkpoint_is_reproducible(tmp_path):
    import shutil

    from carshare_agents.training import resume

    cfg = load_train_config(
        CONFIG, {**TINY, "total_timesteps": 192, "evaluation": {**TINY["evaluation"], "seeds": []}}
    )
    train(cfg, tmp_path / "base")
    weights = []
    for name in ("a", "b"):
        shutil.copytree(tmp_path / "base", tmp_path / name)
        resume(tmp_path / name, total_timesteps=384)
        model = load_model(tmp_path / name / "final_model.zip")[0]
        assert model.num_timesteps == 384
        weights.append(model.policy.state_dict())
    assert all(th.equal(weights[0][k], weights[1][k]) for k in weights[0])


def test_pretrained_checkpoint_runs_on_the_paper_campus_and_other_maps(tmp_path):
    from pathlib import Path

    from carshare_env.evaluation.cli import main as evaluate_main

    ckpt = Path(__file__).resolve().parents[1] / "agents" / "pretrained" / "mppo_paper_campus.zip"
    assert ckpt.is_file() and ckpt.stat().st_size < 512 * 1024
    for scenario in ("paper_campus", "grid_small"):
        out = tmp_path / scenario
        rc = evaluate_main(
            [
                "--scenario",
                scenario,
                "--policies",
                str(ckpt),
                "--seeds",
                "1",
                "--workers",
                "1",
                "--no-plots",
                "--out",
                str(out),
                "--set",
                "horizon_s=120",
            ]
        )
        assert rc == 0
        assert "pretrained/mppo_paper_campus" in (out / "metrics.json").read_text()


# ---------------------------------------------------------------- independent (non-shared) policies


def test_single_cav_view_steps_the_adapter_with_the_other_cavs_models():
    base = CarShareVecEnv(
        "paper_campus", n_envs=2, overrides=STRICT, seed=4
    )  # a masked action raises
    rng = np.random.default_rng(0)

    def legal(obs, masks):  # a random legal action per row
        return np.array([rng.choice(np.flatnonzero(m)) for m in masks])

    view = SingleCavVecEnv(base, 1, {0: legal, 2: legal})
    assert (
        view.num_envs == 2
        and view.observation_space == base.observation_space
        and is_masking_supported(view)
    )
    obs = view.reset()
    seen_done = False
    for _ in range(40):
        masks = view.action_masks()
        assert masks.shape == (2, 7) and np.array_equal(masks, base.action_masks()[[1, 4]])
        assert np.array_equal(obs["observation"], base._buf["observation"][[1, 4]])
        obs, rewards, dones, infos = view.step(legal(obs, masks))
        assert rewards.shape == dones.shape == (2,) and len(infos) == 2
        if dones[0]:
            seen_done = True
            assert "terminal_observation" in infos[0] and "carshare_episode" in infos[0]
    assert seen_done
    assert view.reset()["observation"].shape == (
        2,
        58,
    )  # a later view continues, it does not reset the episodes


def test_independent_policies_train_save_and_evaluate(tmp_path):
    run = tmp_path / "ind"
    sets = [
        *TINY_SET,
        "policy_sharing=independent",
        "env_overrides.fleet.n_cavs=2",
        "evaluation.every_steps=128",
    ]
    assert (
        train_main(
            ["--config", str(CONFIG), "--out", str(run), "--total-timesteps", "256", *_sets(sets)]
        )
        == 0
    )
    ckpts = sorted((run / "checkpoints").iterdir())
    assert ckpts and all(c.is_dir() for c in ckpts)
    for folder in (run / "final_model", run / "best_model", ckpts[-1]):
        extra = (
            ["state.json"] if folder.parent.name == "checkpoints" else []
        )  # the round-robin's next round
        assert sorted(p.name for p in folder.iterdir()) == ["cav_0.zip", "cav_1.zip", *extra], (
            folder
        )
    assert not list(run.rglob("*.tmp")) and (run / "progress_cav_1.csv").is_file()
    assert len((run / "evaluations.jsonl").read_text().splitlines()) == 2
    models = [load_model(run / "final_model" / f"cav_{k}.zip")[0] for k in range(2)]
    assert (
        all(m.num_timesteps >= 128 for m in models)
        and "role" not in models[0].observation_space.spaces
    )
    s0, s1 = (m.policy.state_dict() for m in models)
    assert s0.keys() == s1.keys() and not all(
        th.equal(s0[k], s1[k]) for k in s0
    )  # own weights per CAV

    # the run folder is one policy routing each agent's rows to its own model
    policy = make_policy(str(run))
    assert isinstance(policy, IndependentPolicy) and len(policy.policies) == 2
    rng = np.random.default_rng(1)
    masks = (rng.random((300, 7)) < 0.3).astype(np.int8)
    masks[:, 0] = 1
    batch = {"observation": rng.random((300, 58)).astype(np.float32), "action_mask": masks}
    agents = [f"cav_{i % 3}" for i in range(300)]  # 3 CAVs on 2 models: cav_2 -> model 0
    acts, _ = policy.predict(batch, None, None, True, agents=agents)
    assert masks[np.arange(300), acts].all()
    for k, rows in (
        (0, [i for i in range(300) if i % 3 != 1]),
        (1, [i for i in range(300) if i % 3 == 1]),
    ):
        own, _ = policy.policies[k].predict(
            {key: v[rows] for key, v in batch.items()}, None, None, True
        )
        assert np.array_equal(acts[rows], own)
    with pytest.raises(CheckpointError, match="agent names"):
        policy.predict(batch)

    # the evaluator runs the run folder and a model set under strict masks (a masked action would
    # raise)
    out = tmp_path / "eval"
    policies = f"{run},{run / 'checkpoints' / ckpts[0].name},aoi_shortest_path"
    assert (
        evaluate_main(
            [
                "--scenario",
                "paper_campus",
                "--policies",
                policies,
                "--out",
                str(out),
                *EVAL_TINY,
                "--set",
                "fleet.n_cavs=2",
            ]
        )
        == 0
    )
    assert {"ind", ckpts[0].name} <= {
        k.rsplit("/", 1)[-1] for k in json.loads((out / "metrics.json").read_text())["policies"]
    }


def test_independent_run_resumes_its_round_robin_reproducibly(tmp_path, capsys):
    import shutil

    run = tmp_path / "base"
    sets = [
        *TINY_SET,
        "policy_sharing=independent",
        "env_overrides.fleet.n_cavs=2",
        "evaluation.seeds=[]",
    ]
    assert (
        train_main(
            ["--config", str(CONFIG), "--out", str(run), "--total-timesteps", "192", *_sets(sets)]
        )
        == 0
    )
    ckpt = sorted((run / "checkpoints").iterdir())[-1]  # 3 rounds of 64 steps: cav_0, cav_1, cav_0
    state = json.loads((ckpt / "state.json").read_text())
    assert (
        state["round"] == 3
        and state["num_timesteps"] == 192
        and state["per_cav_timesteps"] == [128, 64]
    )
    before = [read_meta(ckpt / f"cav_{k}.zip")["num_timesteps"] for k in range(2)]
    weights = []
    for name in ("a", "b"):
        shutil.copytree(run, tmp_path / name)
        events = {
            k: set((tmp_path / name / "tb" / f"cav_{k}").glob("events.out.tfevents.*"))
            for k in range(2)
        }
        rows = {
            k: len((tmp_path / name / f"progress_cav_{k}.csv").read_text().splitlines())
            for k in range(2)
        }
        assert all(events.values())
        assert train_main(["--resume", str(tmp_path / name), "--total-timesteps", "320"]) == 0
        models = [load_model(tmp_path / name / "final_model" / f"cav_{k}.zip")[0] for k in range(2)]
        counts = [int(m.num_timesteps) for m in models]
        assert sum(counts) == 320 and all(c >= b for c, b in zip(counts, before))
        assert counts == [192, 128]  # rounds 3 (cav_1) and 4 (cav_0) followed the saved round
        last = sorted((tmp_path / name / "checkpoints").iterdir())[-1]
        assert json.loads((last / "state.json").read_text())["round"] == 5
        for k in range(2):
            after = set((tmp_path / name / "tb" / f"cav_{k}").glob("events.out.tfevents.*"))
            assert events[k] < after  # earlier event files kept, same folder
            assert (
                len((tmp_path / name / f"progress_cav_{k}.csv").read_text().splitlines()) > rows[k]
            )
        assert "# resumed" in (tmp_path / name / "command.txt").read_text()
        weights.append([m.policy.state_dict() for m in models])
    for wa, wb in zip(*weights):
        assert all(th.equal(wa[key], wb[key]) for key in wa)
    capsys.readouterr()
    assert train_main(["--resume", str(tmp_path / "a")]) == 0  # complete: nothing to do
    assert "is complete" in capsys.readouterr().err


def test_policy_sharing_config_values():
    assert load_train_config(CONFIG).policy_sharing == "shared"
    assert (
        load_train_config(CONFIG, {"independent": True}).policy_sharing == "role_conditioned"
    )  # the old alias
    assert load_train_config(CONFIG, {"independent": False}).policy_sharing == "shared"
    with pytest.raises(ConfigError, match=r"field 'policy_sharing'.*'separate'"):
        load_train_config(CONFIG, {"policy_sharing": "separate"})
    with pytest.raises(ConfigError, match="contradicts policy_sharing: independent"):
        load_train_config(CONFIG, {"independent": True, "policy_sharing": "independent"})
    with pytest.raises(ConfigError, match="unknown key 'policy_sharin'"):
        load_train_config(CONFIG, {"policy_sharin": "independent"})
    with pytest.raises(
        ConfigError, match="per CAV model"
    ):  # independent rollouts hold n_steps x n_envs samples
        load_train_config(
            CONFIG,
            {
                "policy_sharing": "independent",
                "n_envs": 1,
                "hyperparameters": {"n_steps": 64, "batch_size": 128},
            },
        )
