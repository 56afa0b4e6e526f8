"""Training of shared routing policies with SB3 (MaskablePPO or PPO) on carshare-env.

**Config.** :class:`TrainConfig` (:mod:`carshare_agents.config`; typed, frozen, unknown keys
rejected with their dotted path): the scenario (shipped name or YAML path) plus
``env_overrides`` (validated by loading the env config), the algorithm, ``n_envs`` env
copies, ``total_timesteps`` (SB3 steps, i.e. agent-steps: one env step of one copy counts
``n_cavs``), the seed, the SB3 ``hyperparameters`` (a closed set of keys, nothing evaluated),
periodic ``evaluation`` on held-out seeds through the evaluator, ``checkpoint_every_steps``
and ``policy_sharing``.

**Benchmark tasks** (a scenario with a ``task:`` section): episode seeds come only from
``task.seeds.train`` (:mod:`carshare_agents.seeds`), evaluations use validation seeds, the
declared ``primary_metric`` selects ``best_model``, and every evaluation is paired against
``evaluation.baseline`` on the same seeds (:mod:`carshare_agents.validation`);
``learning_curve.png`` plots it (:mod:`carshare_agents.curves`).
``hyperparameters.gamma_per_s`` discounts per simulated second
(:mod:`carshare_agents.discount`).

**Policy sharing.** ``shared`` (default): one network acts for every CAV
(:class:`CarShareVecEnv`: one VecEnv slot per (copy, CAV)). ``role_conditioned``
(``independent: true`` in older configs is an alias): still one network, but the
observation gains the one-hot of the CAV index (``obs["role"]``), so it can learn a
different behaviour per CAV. ``independent``: one model with its own weights per CAV,
trained in round-robin rounds (:func:`_train_independent`, :class:`SingleCavVecEnv`); its
checkpoints also hold ``state.json`` (the next round), so ``--resume`` continues the
round-robin. On a map with more CAVs than at training, roles / models repeat
(``cav_i`` gets ``i mod n``).

**Run folder.** ``config.yaml`` (the resolved training config), ``env_config.yaml`` (the
resolved env config), ``command.txt`` (one line per start / resume), ``versions.json``,
``tb/`` (TensorBoard events), ``progress.csv``, ``checkpoints/step_<N>.zip`` (written
atomically: tmp file + ``os.replace``), ``evaluations.jsonl``, ``best_model.zip`` (best
evaluation by ``evaluation.metric``), ``final_model.zip``, ``summary.json``,
``learning_curve.png``. The loop that writes them, with the periodic evaluation, the
checkpoints and the progress line, is the one every engine shares
(:class:`carshare_agents.run_loop.RunLoop`); the SB3 callbacks are in
:mod:`carshare_agents.callbacks`.

**Interruptions.** The first SIGINT / SIGTERM asks training to stop after the current env
step (the model is then in a consistent state); a second one raises ``KeyboardInterrupt``
at once. Either way the last checkpoint is saved atomically before exiting.
:func:`resume` continues from the latest checkpoint with the same step counter,
TensorBoard folder and CSV; its episodes take seeds derived from the run seed and the
step counter (``SeedSequence([seed, num_timesteps])``), and torch is re-seeded the same
way, so resuming a given checkpoint is reproducible.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from carshare_agents.checkpoint import (
    CheckpointError,
    algorithm_class,
    check_spaces,
    latest_checkpoint,
    model_set_files,
    read_meta,
)
from carshare_agents.config import (
    PHASE_METRIC_KEYS,
    TOP_METRIC_KEYS,
    EvaluationSettings,
    Hyperparameters,
    NetArch,
    PolicyKwargs,
    TrainConfig,
    env_config,
    load_train_config,
    read_run_config,
    read_yaml,
)
from carshare_agents.run_loop import (
    ResumableCSV,
    RunLoop,
    TrainingError,
    TrainResult,
    check_resume,
    checkpoint_dir,
    complete_result,
    copy_atomic,
    copy_dir_atomic,
    finite,
    is_better,
    metric_value,
    new_run_folder,
    resume_seed,
    swap_dir,
    versions,
    write_run_files,
)

from carshare_env.config import CarShareConfig

__all__ = [
    "PHASE_METRIC_KEYS",
    "STATE_FILE",
    "TOP_METRIC_KEYS",
    "EvaluationSettings",
    "Hyperparameters",
    "NetArch",
    "PolicyKwargs",
    "ResumableCSV",
    "TrainConfig",
    "TrainResult",
    "TrainingError",
    "checkpoint_dir",
    "checkpoint_path",
    "copy_atomic",
    "copy_dir_atomic",
    "env_config",
    "is_better",
    "load_train_config",
    "make_logger",
    "make_vec_env",
    "metric_value",
    "model_gamma_per_s",
    "read_run_config",
    "read_yaml",
    "resume",
    "resume_seed",
    "save_atomic",
    "save_model_set",
    "train",
    "versions",
]

STATE_FILE = "state.json"
# the env state SB3 would pickle with a model: the env copies of a resumed run are new
_UNSAVED = ["_last_obs", "_last_episode_starts", "_last_original_obs"]


# ====================================================================== saving models


def save_atomic(model, path: Path) -> Path:
    """``model.save`` to a temporary file in the same folder, then ``os.replace``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        model.save(tmp, exclude=_UNSAVED)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def checkpoint_path(run_dir: Path, step: int) -> Path:
    return run_dir / "checkpoints" / f"step_{int(step):09d}.zip"


def save_model_set(
    models: Sequence[Any], folder: Path, state: Mapping[str, Any] | None = None
) -> Path:
    """One ``cav_<k>.zip`` per model into ``folder``, written in a temporary folder that is
    then renamed.

    ``state`` (training bookkeeping, e.g. the next round of the round-robin) goes with them
    as ``state.json``, in the same rename.
    """
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = folder.with_name(f".{folder.name}.{os.getpid()}.tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        for k, model in enumerate(models):
            model.save(tmp / f"cav_{k}.zip", exclude=_UNSAVED)
        if state is not None:
            (tmp / STATE_FILE).write_text(json.dumps(dict(state), indent=2) + "\n")
        swap_dir(tmp, folder)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return folder


def make_logger(run_dir: Path, name: str | None = None):
    """TensorBoard (``tb/``) + ``progress.csv``; with ``name`` (one model of a set):
    ``tb/<name>/``, ``progress_<name>.csv``."""
    from stable_baselines3.common.logger import (
        KVWriter,
        Logger,
        TensorBoardOutputFormat,
        filter_excluded_keys,
    )

    class _CSV(ResumableCSV, KVWriter):
        def write(self, key_values, key_excluded, step: int = 0) -> None:
            self.append(filter_excluded_keys(key_values, key_excluded, "csv"))

    tb = run_dir / "tb" / name if name else run_dir / "tb"
    tb.mkdir(parents=True, exist_ok=True)
    csv_path = run_dir / (f"progress_{name}.csv" if name else "progress.csv")
    return Logger(str(run_dir), [TensorBoardOutputFormat(str(tb)), _CSV(csv_path)])


# ====================================================================== models


def make_vec_env(cfg: TrainConfig, env_cfg: CarShareConfig | None = None, seed: int | None = None):
    from carshare_agents.vec_env import CarShareVecEnv

    return CarShareVecEnv(
        config=env_cfg or env_config(cfg),
        n_envs=cfg.n_envs,
        max_cycles=cfg.max_cycles,
        seed=cfg.seed if seed is None else seed,
        role_features=cfg.policy_sharing == "role_conditioned",
    )


def _model_env(cfg: TrainConfig, venv):
    """The VecEnv the model trains on: with ``gamma_per_s``, wrapped to record each step's
    ``dt_s``."""
    if cfg.hyperparameters.gamma_per_s is None:
        return venv
    from carshare_agents.discount import StepDurations

    return StepDurations(venv)


def _attach(model, venv) -> None:
    if model_gamma_per_s(model) is not None:
        from carshare_agents.discount import attach

        attach(model, venv)


def model_gamma_per_s(model) -> float | None:
    """The model's per-second discount (None: per env step)."""
    return (getattr(model, "rollout_buffer_kwargs", None) or {}).get("gamma_per_s")


def _new_model(cfg: TrainConfig, env, seed: int):
    model = algorithm_class(cfg.algorithm)(
        "MultiInputPolicy",
        env,
        seed=seed,
        device="cpu",
        verbose=0,
        **cfg.hyperparameters.sb3_kwargs(cfg.algorithm),
    )
    _attach(model, env)
    return model


def _check_algorithm(cfg: TrainConfig, path: Path, meta: Mapping[str, Any]) -> None:
    if meta["algorithm"] != cfg.algorithm:
        raise CheckpointError(
            f"checkpoint '{path}' is {meta['algorithm']}, but the run config says {cfg.algorithm}"
        )


def _load_model(cfg: TrainConfig, path: Path, env):
    """A checkpoint loaded to go on training on ``env``, with ``config.yaml``'s
    hyperparameters (the network's shape must match)."""
    hp = cfg.hyperparameters.sb3_kwargs(cfg.algorithm)
    arch = hp.pop("policy_kwargs")
    model = algorithm_class(cfg.algorithm).load(str(path), env=env, device="cpu", custom_objects=hp)
    _attach(model, env)
    saved_arch = (model.policy_kwargs or {}).get("net_arch")
    if saved_arch is not None and saved_arch != arch["net_arch"]:
        raise CheckpointError(
            f"checkpoint '{path}' has net_arch {saved_arch}, but the run config says"
            f" {arch['net_arch']}"
        )
    model._last_obs = None  # start fresh episodes (the env copies are new)
    return model


def _set_threads(cfg: TrainConfig) -> None:
    if cfg.torch_threads is not None:
        import torch as th

        th.set_num_threads(cfg.torch_threads)


def _progress_bar_available() -> bool:
    try:
        import rich  # noqa: F401
        import tqdm  # noqa: F401
    except ImportError:
        return False
    return sys.stderr.isatty()


# ====================================================================== starting and resuming


def train(
    cfg: TrainConfig, out: str | os.PathLike, argv: Sequence[str] | None = None
) -> TrainResult:
    """Train from scratch into the new run folder ``out``."""
    run_dir = new_run_folder(out)
    env_cfg = env_config(cfg)
    from carshare_agents.validation import resolve

    # a config built in code: the task's validation seeds, the primary metric
    cfg = resolve(cfg, env_cfg)
    _set_threads(cfg)
    if cfg.policy_sharing == "independent":
        return _train_independent(cfg, env_cfg, run_dir, argv)
    venv = _model_env(cfg, make_vec_env(cfg, env_cfg))
    model = _new_model(cfg, venv, cfg.seed)
    run_dir.mkdir(parents=True, exist_ok=True)
    write_run_files(run_dir, cfg, env_cfg, argv, resumed=False)
    return _SharedRun(cfg, env_cfg, run_dir, model, resumed=False).run()


def resume(
    run_dir: str | os.PathLike,
    total_timesteps: int | None = None,
    overrides: Mapping[str, Any] | None = None,
    argv: Sequence[str] | None = None,
) -> TrainResult:
    """Continue the run in ``run_dir`` from its latest checkpoint."""
    run_dir, extra = check_resume(run_dir, total_timesteps, overrides)
    cfg = load_train_config(run_dir / "config.yaml", extra)
    if cfg.policy_sharing == "independent":
        ckpt = latest_checkpoint(run_dir)
        if ckpt is None or not ckpt.is_dir():
            raise TrainingError(
                f"cannot resume: '{run_dir / 'checkpoints'}' holds no step_*/ checkpoint with"
                " cav_<k>.zip (policy_sharing: independent)"
            )
        env_cfg = env_config(cfg)
        _set_threads(cfg)
        return _train_independent(cfg, env_cfg, run_dir, argv, resume_from=ckpt)
    ckpt = latest_checkpoint(run_dir)
    if ckpt is None:
        raise TrainingError(
            f"cannot resume: '{run_dir / 'checkpoints'}' holds no step_*.zip checkpoint"
        )
    env_cfg = env_config(cfg)
    meta = read_meta(ckpt)
    _check_algorithm(cfg, ckpt, meta)
    seed = resume_seed(cfg.seed, meta["num_timesteps"])
    _set_threads(cfg)
    venv = _model_env(cfg, make_vec_env(cfg, env_cfg, seed=seed))
    check_spaces(meta, venv.observation_space, venv.action_space, "the env of this run config")
    final = run_dir / "final_model.zip"
    if meta["num_timesteps"] >= cfg.total_timesteps and final.is_file():
        return complete_result(
            run_dir,
            cfg.total_timesteps,
            meta["num_timesteps"],
            last_checkpoint=ckpt,
            final_model=final,
            best_model=run_dir / "best_model.zip",
        )
    model = _load_model(cfg, ckpt, venv)
    model.set_random_seed(seed)  # torch, numpy, the action space and the episode seeds
    write_run_files(run_dir, cfg, env_cfg, argv, resumed=True)
    return _SharedRun(cfg, env_cfg, run_dir, model, resumed=True).run()


# ====================================================================== one shared model


class _SharedRun(RunLoop):
    """One model for every CAV (``policy_sharing: shared | role_conditioned``): one
    ``model.learn`` over the remaining budget, the loop's periodic work after each env step."""

    best_name = "best_model.zip"

    def __init__(
        self, cfg: TrainConfig, env_cfg: CarShareConfig, run_dir: Path, model, resumed: bool
    ) -> None:
        from carshare_agents.callbacks import EpisodeStats, TimeShares

        self.bar = _progress_bar_available() and cfg.progress_every_steps > 0
        super().__init__(cfg, env_cfg, run_dir, progress_every=0 if self.bar else None)
        self.model, self.resumed = model, resumed
        model.set_logger(make_logger(run_dir))
        self.stats = EpisodeStats()
        self.shares = TimeShares(self)

    def steps(self) -> int:
        return int(self.model.num_timesteps)

    def learn(self) -> None:
        from carshare_agents.callbacks import RunLoopTick
        from stable_baselines3.common.callbacks import CallbackList

        remaining = self.cfg.total_timesteps - self.model.num_timesteps
        if remaining > 0:
            self.model.learn(
                total_timesteps=remaining,
                callback=CallbackList([self.stats, RunLoopTick(self), self.shares]),
                reset_num_timesteps=not self.resumed,
                tb_log_name="run",
                progress_bar=self.bar,
            )

    def save_checkpoint(self) -> Path:
        return save_atomic(self.model, checkpoint_path(self.run_dir, self.steps()))

    def save_final(self) -> Path:
        return save_atomic(self.model, self.run_dir / "final_model.zip")

    def save_candidate(self) -> Path:
        return save_atomic(self.model, self.run_dir / "eval" / "candidate.zip")

    def eval_logger(self, final: bool):
        return self.model.logger

    def progress_detail(self) -> str:
        s = self.shares.shares()
        return (
            f"  {s['steps_per_s']:.0f} steps/s  env {100 * s['env_step_fraction']:.0f}%"
            f" train {100 * s['train_fraction']:.0f}% eval {100 * s['eval_fraction']:.0f}%"
        )

    def last_stats(self) -> Mapping[str, float]:
        return self.stats.last

    def time_fractions(self, wall_s: float) -> dict[str, float]:
        env = self.model.get_env()
        env_s = env.unwrapped.env_step_time_s if env is not None else float("nan")
        return {
            "env_step_fraction": env_s / max(wall_s, 1e-9),
            "train_fraction": self.shares.train_s / max(wall_s, 1e-9),
        }

    def close_loggers(self) -> None:
        self.model.logger.close()

    def finish_logging(self) -> None:
        self.model.logger.record("time/total_timesteps", self.steps())
        self.model.logger.dump(self.model.num_timesteps)
        self.model.logger.close()


# ====================================================================== independent policies


def _train_independent(
    cfg: TrainConfig, env_cfg: CarShareConfig, run_dir: Path, argv, resume_from: Path | None = None
) -> TrainResult:
    """One model per CAV, trained in round-robin rounds (``policy_sharing: independent``).

    Round ``r`` trains CAV ``k = r mod n``: model ``k`` collects one rollout
    (``n_steps x n_envs`` steps) on :class:`SingleCavVecEnv` (its slots of every env copy)
    and runs its PPO update, while the other CAVs act with their own current models
    (stochastic, masked; weights frozen during the round). The env copies keep running
    across rounds. ``total_timesteps`` counts the steps of all models together;
    checkpoints (``checkpoints/step_<N>/cav_<k>.zip`` + ``state.json``: the next round),
    evaluations (the set of models together, ``best_model/``) and ``final_model/`` hold one
    zip per CAV.

    With ``resume_from`` (a checkpoint folder), the models are loaded from it (step
    counters kept, ``config.yaml``'s hyperparameters applied) and the round-robin goes on
    at the saved round; the env copies start fresh episodes seeded from
    :func:`resume_seed` (run seed, total step counter), which also re-seeds torch.
    """
    if resume_from is None:
        base, models, views, r = _new_model_set(cfg, env_cfg)
    else:
        loaded = _load_model_set(cfg, env_cfg, run_dir, resume_from)
        if isinstance(loaded, TrainResult):  # the run is complete
            return loaded
        base, models, views, r = loaded

    def actor(model):
        if cfg.algorithm == "maskable_ppo":
            return lambda obs, masks: model.predict(obs, action_masks=masks, deterministic=False)[0]
        # PPO: masked picks become no-ops
        return lambda obs, masks: model.predict(obs, deterministic=False)[0]

    for k, view in enumerate(views):
        view.others = {j: actor(models[j]) for j in range(len(models)) if j != k}
    run_dir.mkdir(parents=True, exist_ok=True)
    write_run_files(run_dir, cfg, env_cfg, argv, resumed=resume_from is not None)
    return _IndependentRun(cfg, env_cfg, run_dir, models, base, r).run()


def _new_model_set(cfg: TrainConfig, env_cfg: CarShareConfig):
    """The shared env copies, one new model per CAV (seed ``seed + k``) and their views."""
    from carshare_agents.vec_env import SingleCavVecEnv

    base = make_vec_env(cfg, env_cfg)
    models, views = [], []
    for k in range(base.n_agents):
        view = SingleCavVecEnv(base, k, {})
        models.append(_new_model(cfg, _model_env(cfg, view), (cfg.seed + k) % 2**32))
        views.append(view)
    return base, models, views, 0


def _load_model_set(cfg: TrainConfig, env_cfg: CarShareConfig, run_dir: Path, ckpt: Path):
    """The shared env copies, the models of the checkpoint folder ``ckpt``, their views and
    the next round; or the result of a run that is already complete."""
    from carshare_agents.vec_env import SingleCavVecEnv

    files = model_set_files(ckpt)
    metas = [read_meta(f) for f in files]
    done = sum(m["num_timesteps"] for m in metas)
    for f, meta in zip(files, metas):
        _check_algorithm(cfg, f, meta)
    state_path = ckpt / STATE_FILE
    if state_path.is_file():
        try:
            r = int(json.loads(state_path.read_text())["round"])
        except (ValueError, KeyError, TypeError) as exc:
            raise TrainingError(f"cannot resume: '{state_path}' is unreadable: {exc}") from None
    else:  # an older checkpoint: rounds of one rollout each
        r = done // max(cfg.hyperparameters.n_steps * cfg.n_envs, 1)
    seed = resume_seed(cfg.seed, done)
    base = make_vec_env(cfg, env_cfg, seed=seed)
    n = base.n_agents
    if len(files) != n:
        raise CheckpointError(
            f"checkpoint '{ckpt}' holds {len(files)} CAV models, but the env of this run"
            f" config has {n} CAVs (fleet.n_cavs)"
        )
    final = run_dir / "final_model"
    if done >= cfg.total_timesteps and model_set_files(final):
        return complete_result(
            run_dir,
            cfg.total_timesteps,
            done,
            last_checkpoint=ckpt,
            final_model=final,
            best_model=run_dir / "best_model",
        )
    models, views = [], []
    for k, (f, meta) in enumerate(zip(files, metas)):
        view = SingleCavVecEnv(base, k, {})
        check_spaces(meta, view.observation_space, view.action_space, "the env of this run config")
        models.append(_load_model(cfg, f, _model_env(cfg, view)))
        views.append(view)
    # torch / numpy / action spaces; the last call sets the global RNGs
    for k, model in enumerate(models):
        model.set_random_seed((seed + k) % 2**32)
    return base, models, views, r


class _IndependentRun(RunLoop):
    """One model per CAV in round-robin rounds (see :func:`_train_independent`); the loop's
    periodic work after each round."""

    def __init__(
        self, cfg: TrainConfig, env_cfg: CarShareConfig, run_dir: Path, models, base, r: int
    ) -> None:
        from carshare_agents.callbacks import EpisodeStats

        super().__init__(cfg, env_cfg, run_dir)
        self.models, self.base = models, base
        self.round = self.round0 = r
        for k, model in enumerate(models):
            model.set_logger(make_logger(run_dir, f"cav_{k}"))
        self.stats = [EpisodeStats() for _ in models]

    def steps(self) -> int:
        return sum(int(m.num_timesteps) for m in self.models)

    def state(self) -> dict[str, Any]:
        return {
            "round": self.round,
            "num_timesteps": self.steps(),
            "per_cav_timesteps": [int(m.num_timesteps) for m in self.models],
        }

    def learn(self) -> None:
        from carshare_agents.callbacks import StopOnRequest

        chunk = self.cfg.hyperparameters.n_steps * self.cfg.n_envs
        while self.running():
            k = self.round % len(self.models)
            model = self.models[k]
            model._last_obs = None  # the view hands over the running episodes' observations
            model.learn(
                total_timesteps=chunk,
                callback=[StopOnRequest(self.stop), self.stats[k]],
                reset_num_timesteps=False,
                tb_log_name=f"cav_{k}",
            )
            self.round += 1
            self.tick()

    def save_checkpoint(self) -> Path:
        folder = checkpoint_dir(self.run_dir, self.steps())
        return save_model_set(self.models, folder, self.state())

    def save_final(self) -> Path:
        return save_model_set(self.models, self.run_dir / "final_model")

    def save_candidate(self) -> Path:
        return save_model_set(self.models, self.run_dir / "eval" / "candidate")

    def eval_logger(self, final: bool):
        # periodic: the model of the round just trained; at the end: the first
        return self.models[0 if final else (self.round - 1) % len(self.models)].logger

    def progress_detail(self) -> str:
        wall = max(time.perf_counter() - self.t0, 1e-9)
        return (
            f" (round {self.round}, {len(self.models)} CAV models)"
            f"  {(self.steps() - self.n0) / wall:.0f} steps/s"
        )

    def time_fractions(self, wall_s: float) -> dict[str, float]:
        return {"env_step_fraction": self.base.env_step_time_s / max(wall_s, 1e-9)}

    def counters(self) -> dict[str, int]:
        return {"rounds": self.round - self.round0}

    def close_loggers(self) -> None:
        for m in self.models:
            m.logger.close()

    def finish_logging(self) -> None:
        for m in self.models:
            m.logger.record("time/total_timesteps", int(m.num_timesteps))
            m.logger.dump(m.num_timesteps)
            m.logger.close()
        self.base.close()

    def done_notes(self) -> tuple[str, str]:
        return f" ({len(self.models)} CAV models, {self.round} rounds)", ""

    def summary(self, result: TrainResult) -> dict[str, Any]:
        return {
            "num_timesteps": result.num_timesteps,
            "per_cav_timesteps": [int(m.num_timesteps) for m in self.models],
            "policy_sharing": "independent",
            "interrupted": result.interrupted,
            "best_metric": self.cfg.evaluation.metric,
            "best_value": finite(result.best_value),
            "last_session": result.timing,
        }
