"""PPO on RLlib's new API stack (RLModule + Learner + EnvRunner) on carshare-env.

**Config.** :class:`RLlibTrainConfig` (typed, frozen, unknown keys rejected with their
dotted path), the RLlib twin of :class:`carshare_agents.training.TrainConfig`: the same
``scenario`` / ``env_overrides`` / ``max_cycles``, ``total_timesteps`` (agent-steps, as
SB3's steps: one env step counts ``n_cavs``), ``seed``, ``evaluation``,
``checkpoint_every_steps``, ``progress_every_steps`` and ``torch_threads``; plus
``engine: rllib``, the Ray resources (``num_env_runners``, ``num_envs_per_env_runner``,
``num_cpus_per_env_runner``, ``num_learners``) and RLlib's own PPO ``hyperparameters``.

**Env and policies.** Every env runner builds
``ParallelPettingZooEnv(RLlibObservationKeys(CarShareParallelEnv))``
(:mod:`carshare_agents.rllib.env`, registered with ``register_env``). ``policy_sharing:
shared`` maps every CAV to one module ``shared``; ``independent`` gives each CAV its own
module ``cav_<i>`` (``.multi_agent(policies, policy_mapping_fn)``). Each module is a
:class:`~carshare_agents.rllib.module.MaskedPPOTorchRLModule` (RLlib's default PPO networks
with the env's action mask applied to the logits).

**Ray.** Without ``address`` a local Ray starts on this machine's cores; with one
(``host:port`` or ``ray://host:port``) the env runners run on that cluster, whose nodes need
carshare-env installed. The learner runs in the driver (``num_learners: 0``) unless
configured otherwise.

**Run folder** (as with SB3): ``config.yaml``, ``env_config.yaml``, ``command.txt``,
``versions.json``, ``tb/`` (TensorBoard: ``rollout/*``, ``train/*``, ``time/*``,
``carshare/*``, ``reward/*``, ``eval/*``), ``progress.csv`` (one row per iteration),
``checkpoints/step_<N>/`` (``Algorithm.save_to_path``, written in a temporary folder and
renamed; with ``carshare_state.json``: the step counter), ``evaluations.jsonl``,
``best_model/``, ``final_model/`` (algorithm checkpoints too), ``summary.json``. The
evaluator loads any of these folders, or the run folder itself. The loop that writes them
(periodic checkpoints, evaluation and progress lines after each ``Algorithm.train()``
iteration, signals, crash-save) is the one every engine shares
(:class:`carshare_agents.run_loop.RunLoop`).

**Interruptions and resume.** The first SIGINT / SIGTERM asks training to stop after the
current iteration, a second one raises ``KeyboardInterrupt``; either way the last
checkpoint is saved before exiting. :func:`resume` builds the algorithm from the run's
``config.yaml`` (``--set`` / ``--total-timesteps`` / ``--num-env-runners`` may change it),
seeded with ``SeedSequence([seed, step])``, restores the latest checkpoint
(``Algorithm.restore_from_path``: weights, optimizer, step counters) and continues the same
TensorBoard folder and CSV.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from carshare_agents.config import (
    EvaluationSettings,
    StrictModel,
    check_metric,
    env_config,
    read_run_config,
)
from carshare_agents.episodes import LOGGED_KEYS, PHASE_KEYS
from carshare_agents.rllib.checkpoint import STATE_FILE, latest_checkpoint
from carshare_agents.run_loop import (
    ResumableCSV,
    RunLoop,
    TrainingError,
    TrainResult,
    check_resume,
    checkpoint_dir,
    complete_result,
    finite,
    new_run_folder,
    resume_seed,
    swap_dir,
    write_run_files,
)
from pydantic import Field, model_validator

from carshare_env.config import CarShareConfig

Width = Annotated[int, Field(ge=1, le=65536)]
SHARED_MODULE = "shared"


# ====================================================================== config


class PPOHyperparameters(StrictModel):
    """RLlib's PPO settings we allow (``PPOConfig.training`` and the default model's
    ``model_config``)."""

    lr: float = Field(3e-4, gt=0.0, le=1.0, description="Adam step size")
    train_batch_size: int = Field(
        3072,
        ge=2,
        le=100_000_000,
        description="[agent steps] sampled per training iteration (train_batch_size_per_learner)",
    )
    minibatch_size: int = Field(
        256, ge=2, le=10_000_000, description="[samples] SGD minibatch size"
    )
    num_epochs: int = Field(10, ge=1, le=1000, description="passes over each train batch")
    gamma: float = Field(
        0.99, gt=0.0, le=1.0, description="discount per env step (event-driven, ~15 s)"
    )
    lambda_: float = Field(0.95, ge=0.0, le=1.0, description="GAE lambda")
    entropy_coeff: float = Field(0.01, ge=0.0, le=10.0, description="entropy bonus")
    vf_loss_coeff: float = Field(0.5, ge=0.0, le=100.0, description="value loss weight")
    clip_param: float = Field(0.2, gt=0.0, le=10.0, description="PPO clip range")
    vf_clip_param: float = Field(10.0, gt=0.0, le=1e6, description="value-loss clip range")
    grad_clip: float | None = Field(
        0.5, gt=0.0, le=1e6, description="gradient-norm clipping (None: off)"
    )
    kl_coeff: float = Field(
        0.0, ge=0.0, le=100.0, description="initial KL penalty weight (0: no KL term, as SB3's PPO)"
    )
    kl_target: float = Field(0.01, gt=0.0, le=10.0, description="KL target of the adaptive penalty")
    fcnet_hiddens: tuple[Width, ...] = Field(
        (64, 64), description="hidden layer widths of the policy and value nets"
    )
    fcnet_activation: Literal["tanh", "relu"] = Field("tanh", description="hidden activation")
    vf_share_layers: bool = Field(
        False, description="one trunk for policy and value (False: two nets, as SB3)"
    )

    def training_kwargs(self) -> dict[str, Any]:
        return {
            "lr": self.lr,
            "train_batch_size_per_learner": self.train_batch_size,
            "minibatch_size": self.minibatch_size,
            "num_epochs": self.num_epochs,
            "gamma": self.gamma,
            "lambda_": self.lambda_,
            "entropy_coeff": self.entropy_coeff,
            "vf_loss_coeff": self.vf_loss_coeff,
            "clip_param": self.clip_param,
            "vf_clip_param": self.vf_clip_param,
            "grad_clip": self.grad_clip,
            "use_kl_loss": self.kl_coeff > 0.0,
            "kl_coeff": self.kl_coeff,
            "kl_target": self.kl_target,
        }

    def rllib_model_config(self) -> dict[str, Any]:
        return {
            "fcnet_hiddens": list(self.fcnet_hiddens),
            "fcnet_activation": self.fcnet_activation,
            "head_fcnet_hiddens": [],
            "vf_share_layers": self.vf_share_layers,
        }


class RLlibTrainConfig(StrictModel):
    engine: Literal["rllib"] = Field(
        "rllib", description="the training engine (this config: RLlib)"
    )
    scenario: str = Field("paper_campus", description="shipped scenario name or YAML path")
    env_overrides: dict[str, Any] = Field(
        {}, description="nested env config overrides (as --set in the evaluator)"
    )
    max_cycles: int | None = Field(
        None, ge=1, description="[env steps] truncate training episodes (None: horizon)"
    )
    algorithm: Literal["ppo"] = Field(
        "ppo", description="RLlib PPO (new API stack) with masked logits"
    )
    total_timesteps: int = Field(
        150_000, ge=1, le=10**12, description="[agent steps] training budget"
    )
    seed: int = Field(
        0, ge=0, le=2**31 - 1, description="run seed (weights, env runners' episode seeds)"
    )
    num_env_runners: int = Field(
        1, ge=0, le=100_000, description="remote env runners (0: sample in the driver)"
    )
    num_envs_per_env_runner: int = Field(1, ge=1, le=1024, description="env copies per env runner")
    num_cpus_per_env_runner: float = Field(
        1.0, gt=0.0, le=1024, description="CPUs Ray reserves per env runner"
    )
    num_learners: int = Field(
        0, ge=0, le=4096, description="remote learners (0: learn in the driver)"
    )
    policy_sharing: Literal["shared", "independent"] = Field(
        "shared",
        description="shared: one module for all CAVs; independent: one module (own weights) per"
        " CAV",
    )
    hyperparameters: PPOHyperparameters = PPOHyperparameters()
    primary_metric: str | None = Field(
        None,
        description="the metric that selects checkpoints, declared before the run (sets"
        " evaluation.metric and"
        " its mode); required on a benchmark task",
    )
    evaluation: EvaluationSettings = EvaluationSettings()
    checkpoint_every_steps: int = Field(
        20_000, ge=0, description="[agent steps] checkpoint this often (0: end only)"
    )
    progress_every_steps: int = Field(
        5_000, ge=0, description="[agent steps] progress line on stderr (0: quiet)"
    )
    torch_threads: int | None = Field(
        1, ge=1, le=256, description="torch intra-op threads of the driver (None: torch's default)"
    )

    @model_validator(mode="after")
    def _check(self) -> RLlibTrainConfig:
        if not self.scenario.strip():
            raise ValueError("scenario must not be empty")
        hp = self.hyperparameters
        if hp.minibatch_size > hp.train_batch_size:
            raise ValueError(
                f"hyperparameters.minibatch_size ({hp.minibatch_size}) exceeds"
                f" hyperparameters.train_batch_size ({hp.train_batch_size})"
            )
        return self


def load_rllib_config(
    source: str | os.PathLike | Mapping[str, Any] | RLlibTrainConfig,
    overrides: Mapping[str, Any] | None = None,
) -> RLlibTrainConfig:
    """A validated :class:`RLlibTrainConfig` from a YAML path or a mapping, with ``overrides``
    deep-merged.

    Also validates the env config (``scenario`` + ``env_overrides``) and the evaluation metric.
    """
    from carshare_agents.validation import resolve

    cfg = read_run_config(RLlibTrainConfig, source, overrides, "RLlib training config")
    env_cfg = env_config(cfg)
    cfg = resolve(cfg, env_cfg)  # a task: validation seeds, the declared primary metric
    check_metric(cfg, env_cfg)
    return cfg


# ====================================================================== the algorithm


def module_ids(cfg: RLlibTrainConfig, n_cavs: int) -> list[str]:
    return (
        [SHARED_MODULE] if cfg.policy_sharing == "shared" else [f"cav_{i}" for i in range(n_cavs)]
    )


def map_to_shared(agent_id, episode=None, **kwargs) -> str:
    """``policy_mapping_fn`` of ``policy_sharing: shared``."""
    return SHARED_MODULE


def map_to_own(agent_id, episode=None, **kwargs) -> str:
    """``policy_mapping_fn`` of ``policy_sharing: independent`` (module ``cav_i`` for agent
    ``cav_i``)."""
    return str(agent_id)


def on_episode_end(*, episode, metrics_logger=None, **kwargs) -> None:
    """RLlib callback: the episode statistics the env wrapper put in the last infos -> the env
    runner's metrics."""
    if metrics_logger is None:
        return
    for info in episode.get_infos(-1).values():
        stats = info.get("carshare_episode") if isinstance(info, Mapping) else None
        if stats:
            for key, value in _flat_stats(stats).items():
                metrics_logger.log_value(("carshare", key), value, reduce="item_series")
            return


def _flat_stats(stats: Mapping[str, Any]) -> dict[str, float]:
    out: dict[str, float] = {}
    for key in LOGGED_KEYS:
        if key in stats and stats[key] is not None:
            out[key] = float(stats[key])
    for phase, values in (stats.get("phases") or {}).items():
        for key in PHASE_KEYS:
            if key in values:
                out[f"{phase}/{key}"] = float(values[key])
    for comp, value in (stats.get("reward_components") or {}).items():
        out[f"reward_{comp}"] = float(value)
    return out


def algorithm_config(cfg: RLlibTrainConfig, env_cfg: CarShareConfig, seed: int | None = None):
    """The ``PPOConfig`` of a training config (new API stack, masked modules, our env)."""
    from carshare_agents.rllib.env import env_config_mapping, register
    from carshare_agents.rllib.module import MaskedPPOTorchRLModule
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    name = register()
    ids = module_ids(cfg, env_cfg.fleet.n_cavs)
    hp = cfg.hyperparameters
    spec = MultiRLModuleSpec(
        rl_module_specs={
            mid: RLModuleSpec(
                module_class=MaskedPPOTorchRLModule, model_config=hp.rllib_model_config()
            )
            for mid in ids
        }
    )
    return (
        PPOConfig()
        .api_stack(enable_rl_module_and_learner=True, enable_env_runner_and_connector_v2=True)
        .framework("torch")
        .environment(name, env_config=env_config_mapping(env_cfg, cfg.max_cycles))
        .env_runners(
            num_env_runners=cfg.num_env_runners,
            num_envs_per_env_runner=cfg.num_envs_per_env_runner,
            num_cpus_per_env_runner=cfg.num_cpus_per_env_runner,
        )
        .learners(num_learners=cfg.num_learners)
        .multi_agent(
            policies=set(ids),
            policy_mapping_fn=map_to_shared if cfg.policy_sharing == "shared" else map_to_own,
            count_steps_by="agent_steps",
        )
        .rl_module(rl_module_spec=spec)
        .training(**hp.training_kwargs())
        .callbacks(on_episode_end=on_episode_end)
        .debugging(seed=int(cfg.seed if seed is None else seed) % 2**31, log_level="WARN")
    )


def agent_steps(result: Mapping[str, Any]) -> int:
    """The lifetime agent-step counter of an ``Algorithm.train()`` result."""
    per_agent = (result.get("env_runners") or {}).get("num_agent_steps_sampled_lifetime") or {}
    if isinstance(per_agent, Mapping):
        return int(sum(float(v) for v in per_agent.values()))
    return int(per_agent)


# ====================================================================== logging


class ScalarLogger:
    """TensorBoard (``tb/``) + ``progress.csv`` with SB3's ``record`` / ``dump`` interface."""

    def __init__(self, run_dir: Path) -> None:
        from torch.utils.tensorboard import SummaryWriter

        (run_dir / "tb").mkdir(parents=True, exist_ok=True)
        self.writer = SummaryWriter(str(run_dir / "tb"))
        self.csv = ResumableCSV(run_dir / "progress.csv")
        self.values: dict[str, float] = {}

    def record(self, key: str, value: Any) -> None:
        try:
            self.values[key] = float(value)
        except (TypeError, ValueError):
            pass

    def dump(self, step: int) -> None:
        for key, value in self.values.items():
            self.writer.add_scalar(key, value, int(step))
        self.writer.flush()
        self.csv.append(self.values)
        self.values = {}

    def close(self) -> None:
        self.writer.close()


LEARNER_KEYS = (
    ("policy_loss", "policy_gradient_loss"),
    ("vf_loss", "value_loss"),
    ("entropy", "entropy"),
    ("mean_kl_loss", "approx_kl"),
    ("vf_explained_var", "explained_variance"),
    ("total_loss", "loss"),
    ("default_optimizer_learning_rate", "learning_rate"),
)


def record_result(
    logger: ScalarLogger, result: Mapping[str, Any], steps: int, shares: Mapping[str, float]
) -> dict:
    """One iteration's scalars, under SB3's names where the meaning is the same."""
    runners = result.get("env_runners") or {}
    returns = runners.get("agent_episode_returns_mean")
    if isinstance(returns, Mapping) and returns:
        logger.record("rollout/ep_rew_mean", float(np.mean([float(v) for v in returns.values()])))
    if "episode_len_mean" in runners:
        logger.record("rollout/ep_len_mean", runners["episode_len_mean"])
    if "num_episodes" in runners:
        logger.record("rollout/episodes", runners["num_episodes"])
    for mid, stats in (result.get("learners") or {}).items():
        if mid == "__all_modules__" or not isinstance(stats, Mapping):
            continue
        prefix = "train" if mid == SHARED_MODULE else f"train/{mid}"
        for src, dst in LEARNER_KEYS:
            if src in stats:
                value = -float(stats[src]) if dst == "entropy" else stats[src]
                logger.record(f"{prefix}/{'entropy_loss' if dst == 'entropy' else dst}", value)
    summary: dict[str, float] = {}
    for key, values in (runners.get("carshare") or {}).items():
        vals = [
            float(v)
            for v in (values if isinstance(values, (list, tuple)) else [values])
            if v is not None
        ]
        vals = [v for v in vals if math.isfinite(v)]
        if not vals:
            continue
        mean = float(np.mean(vals))
        summary[key] = mean
        if key.startswith("reward_"):
            logger.record(f"reward/{key[len('reward_') :]}", mean)
        else:
            logger.record(f"carshare/{key}", mean)
    logger.record("time/total_timesteps", steps)
    logger.record("time/iterations", result.get("training_iteration", 0))
    for key, value in shares.items():
        logger.record(f"time/{key}", value)
    return summary


# ====================================================================== run


def save_checkpoint(algo, folder: Path, state: Mapping[str, Any]) -> Path:
    """``algo.save_to_path`` into a temporary folder, plus ``carshare_state.json``, then
    renamed to ``folder``."""
    folder = Path(folder).resolve()
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = folder.with_name(f".{folder.name}.{os.getpid()}.tmp")
    if tmp.exists():
        import shutil

        shutil.rmtree(tmp)
    algo.save_to_path(str(tmp))
    (tmp / STATE_FILE).write_text(json.dumps(dict(state), indent=2) + "\n")
    swap_dir(tmp, folder)
    return folder


def read_state(ckpt: Path) -> dict[str, Any]:
    path = Path(ckpt) / STATE_FILE
    if not path.is_file():
        raise TrainingError(
            f"cannot resume: '{ckpt}' has no {STATE_FILE} (not a checkpoint of this trainer)"
        )
    try:
        return json.loads(path.read_text())
    except ValueError as exc:
        raise TrainingError(f"cannot resume: '{path}' is unreadable: {exc}") from None


def train(
    cfg: RLlibTrainConfig,
    out: str | os.PathLike,
    argv: Sequence[str] | None = None,
    address: str | None = None,
) -> TrainResult:
    """Train from scratch into the new run folder ``out``."""
    run_dir = new_run_folder(out)
    env_cfg = env_config(cfg)
    return _run(cfg, env_cfg, run_dir, argv, address=address, resume_from=None)


def resume(
    run_dir: str | os.PathLike,
    total_timesteps: int | None = None,
    overrides: Mapping[str, Any] | None = None,
    argv: Sequence[str] | None = None,
    address: str | None = None,
) -> TrainResult:
    """Continue the RLlib run in ``run_dir`` from its latest checkpoint."""
    run_dir, extra = check_resume(run_dir, total_timesteps, overrides)
    cfg = load_rllib_config(run_dir / "config.yaml", extra)
    ckpt = latest_checkpoint(run_dir)
    if ckpt is None:
        raise TrainingError(
            f"cannot resume: '{run_dir / 'checkpoints'}' holds no step_*/ RLlib checkpoint"
        )
    env_cfg = env_config(cfg)
    done = int(read_state(ckpt).get("num_timesteps", 0))
    final = run_dir / "final_model"
    if done >= cfg.total_timesteps and final.is_dir():
        return complete_result(
            run_dir,
            cfg.total_timesteps,
            done,
            last_checkpoint=ckpt,
            final_model=final,
            best_model=run_dir / "best_model",
        )
    return _run(cfg, env_cfg, run_dir, argv, address=address, resume_from=ckpt)


def _check_checkpoint_modules(cfg: RLlibTrainConfig, env_cfg: CarShareConfig, ckpt: Path) -> None:
    from carshare_agents.rllib.checkpoint import MODULE_SUBDIR

    saved = sorted(p.name for p in (ckpt / MODULE_SUBDIR).iterdir() if p.is_dir())
    wanted = sorted(module_ids(cfg, env_cfg.fleet.n_cavs))
    if saved != wanted:
        raise TrainingError(
            f"cannot resume: checkpoint '{ckpt}' holds the modules {saved}, but the run config"
            f" (policy_sharing: {cfg.policy_sharing}, fleet.n_cavs: {env_cfg.fleet.n_cavs})"
            f" needs {wanted}"
        )


def _run(
    cfg: RLlibTrainConfig,
    env_cfg: CarShareConfig,
    run_dir: Path,
    argv,
    address: str | None,
    resume_from: Path | None,
) -> TrainResult:
    from carshare_env.evaluation.ray_engine import ray_session

    done0 = int(read_state(resume_from).get("num_timesteps", 0)) if resume_from is not None else 0
    seed = resume_seed(cfg.seed, done0) % 2**31 if resume_from is not None else cfg.seed
    if cfg.torch_threads is not None:
        import torch

        torch.set_num_threads(cfg.torch_threads)
    with ray_session(address) as ray:
        algo = algorithm_config(cfg, env_cfg, seed=seed).build_algo()
        try:
            if resume_from is not None:
                _check_checkpoint_modules(cfg, env_cfg, resume_from)
                algo.restore_from_path(str(resume_from.resolve()))
            run_dir.mkdir(parents=True, exist_ok=True)
            write_run_files(run_dir, cfg, env_cfg, argv, resumed=resume_from is not None)
            return _RLlibRun(cfg, env_cfg, run_dir, algo, done0, ray).run()
        finally:
            algo.stop()


class _RLlibRun(RunLoop):
    """An RLlib run: one ``Algorithm.train()`` iteration per unit, the loop's periodic work
    after each; checkpoints and evaluation candidates are algorithm checkpoints."""

    writes_learning_curve = False

    def __init__(
        self,
        cfg: RLlibTrainConfig,
        env_cfg: CarShareConfig,
        run_dir: Path,
        algo,
        done0: int,
        ray,
    ) -> None:
        super().__init__(cfg, env_cfg, run_dir)
        self.logger = ScalarLogger(run_dir)
        self.algo, self.ray = algo, ray
        self.n = done0  # the lifetime agent-step counter after the last iteration
        self.sample_s = 0.0  # [s] wall time of the iterations spent sampling
        self.learn_s = 0.0  # [s] ... and learning
        self.last: dict[str, float] = {}  # the latest episode statistics

    def steps(self) -> int:
        return self.n

    def state(self) -> dict[str, Any]:
        return {
            "num_timesteps": self.n,
            "training_iteration": int(self.algo.iteration),
            "engine": "rllib",
            "policy_sharing": self.cfg.policy_sharing,
        }

    def learn(self) -> None:
        while self.running():
            t_it = time.perf_counter()
            result = self.algo.train()
            self._add_times(result, time.perf_counter() - t_it)
            self.n = agent_steps(result)
            shares = self.fractions()
            self.last = record_result(self.logger, result, self.n, shares) or self.last
            self.tick()
            self.logger.dump(self.n)

    def _add_times(self, result: Mapping[str, Any], iteration_s: float) -> None:
        """One iteration's wall time, split between sampling and learning by RLlib's timers."""
        timers = result.get("timers") or {}
        sample = float(timers.get("env_runner_sampling_timer", 0.0) or 0.0)
        learn = float(timers.get("learner_update_timer", 0.0) or 0.0)
        if sample + learn > 0:
            self.sample_s += iteration_s * sample / (sample + learn)
            self.learn_s += iteration_s * learn / (sample + learn)

    def fractions(self) -> dict[str, float]:
        wall = max(time.perf_counter() - self.t0, 1e-9)
        return {
            "steps_per_s": (self.n - self.n0) / wall,
            "sample_fraction": self.sample_s / wall,
            "train_fraction": self.learn_s / wall,
            "eval_fraction": self.eval_s / wall,
        }

    def save_checkpoint(self) -> Path:
        return save_checkpoint(self.algo, checkpoint_dir(self.run_dir, self.n), self.state())

    def save_final(self) -> Path:
        return save_checkpoint(self.algo, self.run_dir / "final_model", self.state())

    def save_candidate(self) -> Path:
        folder = self.run_dir / "eval" / "candidate"
        return save_checkpoint(self.algo, folder, {"num_timesteps": self.n})

    def eval_logger(self, final: bool) -> ScalarLogger:
        return self.logger

    def progress_detail(self) -> str:
        f = self.fractions()
        return (
            f"  {f['steps_per_s']:.0f} steps/s  sample {100 * f['sample_fraction']:.0f}%"
            f" train {100 * f['train_fraction']:.0f}% eval {100 * f['eval_fraction']:.0f}%"
        )

    def last_stats(self) -> Mapping[str, float]:
        return self.last

    def time_fractions(self, wall_s: float) -> dict[str, float]:
        return {
            "sample_fraction": self.sample_s / max(wall_s, 1e-9),
            "train_fraction": self.learn_s / max(wall_s, 1e-9),
        }

    def counters(self) -> dict[str, int]:
        return {"iterations": int(self.algo.iteration)}

    def close_loggers(self) -> None:
        self.logger.close()

    def finish_logging(self) -> None:
        if self.logger.values:  # the final evaluation's scalars: a row of their own
            self.logger.dump(self.n)
        self.logger.close()

    def done_notes(self) -> tuple[str, str]:
        return "", f", {self.cfg.num_env_runners} env runners"

    def summary(self, result: TrainResult) -> dict[str, Any]:
        resources = self.ray.cluster_resources()
        return {
            "engine": "rllib",
            "num_timesteps": result.num_timesteps,
            "policy_sharing": self.cfg.policy_sharing,
            "interrupted": result.interrupted,
            "best_metric": self.cfg.evaluation.metric,
            "best_value": finite(result.best_value),
            "last_session": result.timing,
            "ray": {
                "cpus": resources.get("CPU"),
                "nodes": len(self.ray.nodes()),
                "num_env_runners": self.cfg.num_env_runners,
            },
        }
