"""Training of shared routing policies with SB3 (MaskablePPO or PPO) on carshare-env.

**Config.** :class:`TrainConfig` (typed, frozen, unknown keys rejected with their dotted
path): the scenario (shipped name or YAML path) plus ``env_overrides`` (validated by
loading the env config), the algorithm, ``n_envs`` env copies, ``total_timesteps`` (SB3
steps, i.e. agent-steps: one env step of one copy counts ``n_cavs``), the seed, the SB3
``hyperparameters`` (a closed set of keys, nothing evaluated), periodic ``evaluation`` on
held-out seeds through the evaluator, ``checkpoint_every_steps`` and ``policy_sharing``.

**Benchmark tasks** (a scenario with a ``task:`` section): episode seeds come only from
``task.seeds.train`` (:mod:`carshare_agents.seeds`), evaluations use validation seeds, the
declared ``primary_metric`` selects ``best_model``, and every evaluation is paired against
``evaluation.baseline`` on the same seeds (:mod:`carshare_agents.validation`);
``learning_curve.png`` plots it (:mod:`carshare_agents.curves`). ``hyperparameters.gamma_per_s``
discounts per simulated second (:mod:`carshare_agents.discount`).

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
``learning_curve.png``.

**Interruptions.** The first SIGINT / SIGTERM asks training to stop after the current env
step (the model is then in a consistent state); a second one raises ``KeyboardInterrupt``
at once. Either way the last checkpoint is saved atomically before exiting.
:func:`resume` continues from the latest checkpoint with the same step counter,
TensorBoard folder and CSV; its episodes take seeds derived from the run seed and the
step counter (``SeedSequence([seed, num_timesteps])``), and torch is re-seeded the same
way, so resuming a given checkpoint is reproducible.
"""

from __future__ import annotations

import csv
import json
import math
import os
import platform
import random
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from carshare_agents.checkpoint import (
    CheckpointError,
    algorithm_class,
    check_spaces,
    latest_checkpoint,
    model_set_files,
    read_meta,
)
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from carshare_env.config import (
    CarShareConfig,
    ConfigError,
    deep_merge,
    load_config,
    parse_yaml_mapping,
    wrap_validation_error,
)


class TrainingError(ValueError):
    """A run folder is missing or unusable, or a run cannot start or resume."""


# ====================================================================== config


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


Width = Annotated[int, Field(ge=1, le=65536)]


class NetArch(_Strict):
    pi: tuple[Width, ...] = Field(description="hidden layers of the policy head")
    vf: tuple[Width, ...] = Field(description="hidden layers of the value head")


class PolicyKwargs(_Strict):
    net_arch: tuple[Width, ...] | NetArch = Field(
        (64, 64),
        description="hidden layer widths (shared by both heads), or {pi: [...], vf: [...]}",
    )


class Hyperparameters(_Strict):
    """The SB3 constructor arguments we allow (plain values only)."""

    learning_rate: float = Field(3e-4, gt=0.0, le=1.0, description="Adam step size")
    n_steps: int = Field(
        256, ge=2, le=1_000_000, description="[steps] rollout length per VecEnv slot"
    )
    batch_size: int = Field(256, ge=2, le=10_000_000, description="[samples] minibatch size")
    n_epochs: int = Field(10, ge=1, le=1000, description="passes over each rollout")
    gamma: float = Field(
        0.99, gt=0.0, le=1.0, description="discount per env step (event-driven, ~15 s)"
    )
    gamma_per_s: float | None = Field(
        None,
        gt=0.0,
        le=1.0,
        description="[1/s] discount per simulated second: step t counts gamma_per_s ** dt_s(t)"
        " in GAE and returns instead of gamma (carshare_agents.discount); null: gamma per env step",
    )
    gae_lambda: float = Field(0.95, ge=0.0, le=1.0, description="GAE lambda")
    ent_coef: float = Field(0.0, ge=0.0, le=10.0, description="entropy bonus")
    vf_coef: float = Field(0.5, ge=0.0, le=100.0, description="value loss weight")
    max_grad_norm: float = Field(0.5, gt=0.0, le=1e6, description="gradient clipping")
    clip_range: float = Field(0.2, gt=0.0, le=10.0, description="PPO clip range")
    policy_kwargs: PolicyKwargs = PolicyKwargs()

    def sb3_kwargs(self, algorithm: str = "maskable_ppo") -> dict[str, Any]:
        kw = self.model_dump(exclude={"policy_kwargs", "gamma_per_s"})
        if (
            self.gamma_per_s is not None
        ):  # SB3's own hooks: our rollout buffer reads each step's dt_s
            from carshare_agents.discount import buffer_class

            kw["rollout_buffer_class"] = buffer_class(algorithm)
            kw["rollout_buffer_kwargs"] = {"gamma_per_s": self.gamma_per_s}
        arch = self.policy_kwargs.net_arch
        kw["policy_kwargs"] = {
            "net_arch": dict(pi=list(arch.pi), vf=list(arch.vf))
            if isinstance(arch, NetArch)
            else list(arch)
        }
        return kw


PHASE_METRIC_KEYS = ("throughput_tasks_per_min", "peak_mean_aoi_s", "mean_aoi_s")
TOP_METRIC_KEYS = ("total_tasks", "mean_task_time_s", "mean_travel_time_s", "empty_km")


class EvaluationSettings(_Strict):
    every_steps: int = Field(
        20_000, ge=0, description="[steps] evaluate this often (0: only at the end)"
    )
    seeds: tuple[Annotated[int, Field(ge=0)], ...] = Field(
        (100, 101, 102),
        description="held-out episode seeds (empty: no evaluation, no best_model.zip)",
    )
    metric: str = Field(
        "congestion.peak_mean_aoi_s",
        description="PHASE.throughput_tasks_per_min|peak_mean_aoi_s|mean_aoi_s, total_tasks, mean_task_time_s,"
        " mean_travel_time_s, empty_km or service.KEY (mean over the seeds)",
    )
    mode: Literal["min", "max"] = Field(
        "min", description="whether a lower or a higher metric is better"
    )
    validation_seeds: int = Field(
        10,
        ge=1,
        le=100_000,
        description="on a task: evaluate on the first N seeds of task.seeds.validation"
        " (unless seeds is given, which must then lie in that range)",
    )
    baseline: str | None = Field(
        "aoi_shortest_path",
        description="rule paired against every evaluation on the same seeds (its mean and the"
        " paired difference of the metric in evaluations.jsonl); null: none",
    )
    guard_metric: str | None = Field(
        None,
        description="non-inferiority guard on checkpoint selection: a checkpoint becomes best_model only"
        " if the worse end of the paired relative CI of this metric against the baseline is within"
        " guard_margin (e.g. total_tasks); null: no guard",
    )
    guard_margin: float = Field(
        0.02,
        ge=0.0,
        le=1.0,
        description="[-] the guard's margin: relative loss allowed at the CI's worse end (0.02 = -2 %)",
    )


class TrainConfig(_Strict):
    scenario: str = Field("paper_campus", description="shipped scenario name or YAML path")
    env_overrides: dict[str, Any] = Field(
        {}, description="nested env config overrides (as --set in the evaluator)"
    )
    max_cycles: int | None = Field(
        None, ge=1, description="[env steps] truncate training episodes (None: horizon)"
    )
    algorithm: Literal["maskable_ppo", "ppo"] = Field(
        "maskable_ppo", description="sb3-contrib MaskablePPO or SB3 PPO"
    )
    n_envs: int = Field(4, ge=1, le=256, description="env copies (VecEnv slots = n_envs x n_cavs)")
    total_timesteps: int = Field(
        150_000, ge=1, le=10**12, description="[SB3 steps] training budget"
    )
    seed: int = Field(0, ge=0, le=2**32 - 1, description="run seed (weights, episode seeds)")
    hyperparameters: Hyperparameters = Hyperparameters()
    primary_metric: str | None = Field(
        None,
        description="the metric that selects checkpoints, declared before the run (sets evaluation.metric and"
        " its mode from the metric's direction); required on a benchmark task",
    )
    evaluation: EvaluationSettings = EvaluationSettings()
    checkpoint_every_steps: int = Field(
        20_000, ge=0, description="[steps] checkpoint this often (0: end only)"
    )
    policy_sharing: Literal["shared", "role_conditioned", "independent"] = Field(
        "shared",
        description="shared: one network for all CAVs; role_conditioned: one network, the CAV one-hot joins"
        " the observation; independent: one model (own weights) per CAV, trained in round-robin rounds",
    )
    progress_every_steps: int = Field(
        5_000, ge=0, description="[steps] progress line on stderr (0: quiet)"
    )
    torch_threads: int | None = Field(
        1,
        ge=1,
        le=256,
        description="torch intra-op threads (1: best for these small nets next to the env; None: torch's default)",
    )

    @model_validator(mode="before")
    @classmethod
    def _independent_alias(cls, data: Any) -> Any:
        """Older configs' ``independent: true / false`` = ``policy_sharing: role_conditioned / shared``.

        Given with ``policy_sharing: shared | role_conditioned`` (e.g. ``--set independent=true`` on a
        newer YAML), the alias decides; with ``policy_sharing: independent``, ``true`` is an error.
        """
        if not isinstance(data, Mapping) or "independent" not in data:
            return data
        data = dict(data)
        flag = data.pop("independent")
        if not isinstance(flag, bool):
            raise ValueError(
                f"independent must be true or false (got {flag!r}); prefer policy_sharing"
            )
        sharing = data.get("policy_sharing")
        if sharing == "independent":  # false only says "not role-conditioned"
            if flag:
                raise ValueError(
                    "independent: true (= policy_sharing: role_conditioned) contradicts"
                    " policy_sharing: independent; drop independent"
                )
            return data
        data["policy_sharing"] = (
            "role_conditioned" if flag else "shared"
        )  # the alias picks between the two
        return data

    @model_validator(mode="after")
    def _check(self) -> TrainConfig:
        if not self.scenario.strip():
            raise ValueError("scenario must not be empty")
        return self


def read_yaml(path: str | os.PathLike, what: str = "training config") -> dict[str, Any]:
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{what} '{p}' does not exist")
    return parse_yaml_mapping(p.read_text(), f"{what} '{p}'")


def read_run_config(
    model: type[BaseModel],
    source: Any,
    overrides: Mapping[str, Any] | None,
    title: str,
    tags: tuple[str, ...] = (),
) -> BaseModel:
    """A run config of ``model`` (either engine's) from a YAML path, a mapping or an instance,
    with ``overrides`` deep-merged; a scenario given as a file becomes an absolute path
    (looked up next to the YAML when relative), so the run folder's copy still finds it."""
    base_dir = None
    if isinstance(source, model):
        data = source.model_dump(mode="python")
    elif isinstance(source, Mapping):
        data = dict(source)
    else:
        data = read_yaml(source)
        base_dir = Path(source).resolve().parent
    if overrides:
        data = deep_merge(data, overrides)
    try:
        cfg = model.model_validate(data)
    except ValidationError as err:
        raise wrap_validation_error(err, title=title, tags=tags, model=model) from None
    scen = cfg.scenario
    if (
        scen.endswith((".yaml", ".yml")) or os.sep in scen
    ):  # a file: make it absolute for the run folder
        p = Path(scen)
        if (
            not p.is_absolute()
            and not p.exists()
            and base_dir is not None
            and (base_dir / p).exists()
        ):
            p = base_dir / p
        cfg = cfg.model_copy(update={"scenario": str(p.resolve())})
    return cfg


def load_train_config(
    source: str | os.PathLike | Mapping[str, Any] | TrainConfig,
    overrides: Mapping[str, Any] | None = None,
) -> TrainConfig:
    """A validated :class:`TrainConfig` from a YAML path or a mapping, with ``overrides`` deep-merged.

    Also validates the env config (``scenario`` + ``env_overrides``), the evaluation metric
    against the scenario's phases, and the batch size against the rollout size.
    """
    from carshare_agents.validation import resolve

    cfg = read_run_config(TrainConfig, source, overrides, "training config", tags=("NetArch",))
    env_cfg = env_config(cfg)
    cfg = resolve(cfg, env_cfg)
    _check_metric(cfg, env_cfg)
    independent = cfg.policy_sharing == "independent"
    rollout = (
        cfg.hyperparameters.n_steps * cfg.n_envs * (1 if independent else env_cfg.fleet.n_cavs)
    )
    if cfg.hyperparameters.batch_size > rollout:
        raise ConfigError(
            f"invalid training config: hyperparameters.batch_size ({cfg.hyperparameters.batch_size}) exceeds the"
            f" rollout size hyperparameters.n_steps x n_envs"
            + (
                " (per CAV model, policy_sharing: independent)"
                if independent
                else " x fleet.n_cavs"
            )
            + f" = {rollout}"
        )
    if cfg.algorithm == "ppo" and env_cfg.env.invalid_action == "raise":
        raise ConfigError(
            "invalid training config: algorithm 'ppo' samples masked actions (the env turns them into no-ops);"
            " env_overrides.env.invalid_action: raise would stop training (use maskable_ppo)"
        )
    return cfg


def env_config(cfg: TrainConfig) -> CarShareConfig:
    """The env config of a training config (``ConfigError`` names ``env_overrides`` fields)."""
    try:
        return load_config(cfg.scenario, cfg.env_overrides or None)
    except ConfigError as exc:
        import re

        def named(
            m: re.Match,
        ) -> str:  # a field set through env_overrides is named by its path here
            path = m.group(2)
            head = re.split(r"[.\[]", path, maxsplit=1)[0]
            return (
                f"{m.group(1)} 'env_overrides.{path}'" if head in cfg.env_overrides else m.group(0)
            )

        msg = str(exc).replace(
            "invalid carshare-env config:",
            f"invalid env config (scenario '{cfg.scenario}' + env_overrides):",
        )
        raise ConfigError(re.sub(r"(unknown key|field) '([^']*)'", named, msg)) from None


def _check_metric(cfg: TrainConfig, env_cfg: CarShareConfig) -> None:
    metric = cfg.evaluation.metric
    phases = [p.name for p in env_cfg.traffic.phases]
    head, _, tail = metric.partition(".")
    if metric in TOP_METRIC_KEYS or (
        head == "service" and tail and env_cfg.demand.mode == "on_demand"
    ):
        return
    if head in phases and tail in PHASE_METRIC_KEYS:
        start = next(p.start_s for p in env_cfg.traffic.phases if p.name == head)
        if start >= env_cfg.horizon_s:
            raise ConfigError(
                f"invalid training config: evaluation.metric '{metric}': phase '{head}' starts at"
                f" {start:g} s, after the horizon ({env_cfg.horizon_s:g} s)"
            )
        return
    raise ConfigError(
        f"invalid training config: evaluation.metric '{metric}' is not a metric; use PHASE.KEY with a phase of"
        f" {phases} and KEY in {list(PHASE_METRIC_KEYS)}, or one of {list(TOP_METRIC_KEYS)}"
        + (" or service.KEY" if env_cfg.demand.mode == "on_demand" else "")
    )


def metric_value(entry: Mapping[str, Any], metric: str) -> float:
    """The mean over seeds of ``metric`` in one policy's ``metrics.json`` entry (nan if absent)."""
    head, _, tail = metric.partition(".")
    try:
        if metric in entry:
            node = entry[metric]
        elif head == "service":
            node = entry["service"][tail]
        else:
            node = entry["phases"][head][tail]
        value = node["mean"] if isinstance(node, Mapping) else node
        return float("nan") if value is None else float(value)
    except (KeyError, TypeError):
        return float("nan")


def is_better(value: float, best: float | None, mode: str) -> bool:
    if not math.isfinite(value):
        return False
    if best is None or not math.isfinite(best):
        return True
    return value < best if mode == "min" else value > best


# ====================================================================== run folder


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def save_atomic(model, path: Path) -> Path:
    """``model.save`` to a temporary file in the same folder, then ``os.replace``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        model.save(tmp, exclude=["_last_obs", "_last_episode_starts", "_last_original_obs"])
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def copy_atomic(src: Path, dst: Path) -> None:
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.tmp")
    shutil.copyfile(src, tmp)
    os.replace(tmp, dst)


def checkpoint_path(run_dir: Path, step: int) -> Path:
    return run_dir / "checkpoints" / f"step_{int(step):09d}.zip"


def checkpoint_dir(run_dir: Path, step: int) -> Path:
    """The model-set checkpoint folder (independent policies: ``cav_<k>.zip`` inside)."""
    return run_dir / "checkpoints" / f"step_{int(step):09d}"


def _swap_dir(src: Path, dst: Path) -> None:
    """Put the folder ``src`` at ``dst`` (replacing it) with renames only."""
    old = None
    if dst.exists():
        old = dst.with_name(f".{dst.name}.{os.getpid()}.old")
        if old.exists():
            shutil.rmtree(old)
        os.replace(dst, old)
    os.replace(src, dst)
    if old is not None:
        shutil.rmtree(old)


STATE_FILE = "state.json"


def save_model_set(
    models: Sequence[Any], folder: Path, state: Mapping[str, Any] | None = None
) -> Path:
    """One ``cav_<k>.zip`` per model into ``folder``, written in a temporary folder that is then renamed.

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
            model.save(
                tmp / f"cav_{k}.zip",
                exclude=["_last_obs", "_last_episode_starts", "_last_original_obs"],
            )
        if state is not None:
            (tmp / STATE_FILE).write_text(json.dumps(dict(state), indent=2) + "\n")
        _swap_dir(tmp, folder)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return folder


def copy_dir_atomic(src: Path, dst: Path) -> None:
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    shutil.copytree(src, tmp)
    _swap_dir(tmp, dst)


def versions() -> dict[str, Any]:
    from importlib.metadata import PackageNotFoundError, version

    out: dict[str, Any] = {"python": platform.python_version(), "platform": platform.platform()}
    for dist, key in (
        ("numpy", "numpy"),
        ("scipy", "scipy"),
        ("torch", "torch"),
        ("stable-baselines3", "stable_baselines3"),
        ("sb3-contrib", "sb3_contrib"),
        ("gymnasium", "gymnasium"),
        ("pettingzoo", "pettingzoo"),
        ("pydantic", "pydantic"),
        ("ray", "ray"),
        ("carshare-env", "carshare_env"),
    ):
        try:
            out[key] = version(dist)
        except PackageNotFoundError:
            out[key] = None
    import carshare_env

    out["carshare_env"] = out["carshare_env"] or carshare_env.__version__
    root = Path(carshare_env.__file__).resolve().parent.parent
    out["git_revision"] = out["git_dirty"] = None
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10
        )
        if rev.returncode == 0:
            out["git_revision"] = rev.stdout.strip()
            st = subprocess.run(
                ["git", "status", "--porcelain", "--untracked-files=no"],
                cwd=root,
                capture_output=True,
                text=True,
                timeout=10,
            )
            out["git_dirty"] = bool(st.stdout.strip()) if st.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        pass
    return out


def _command_line(argv: Sequence[str] | None) -> str:
    args = list(argv) if argv is not None else ["carshare-train", *sys.argv[1:]]
    return shlex.join(args)


class ResumableCSV:
    """SB3 ``KVWriter`` for ``progress.csv`` that keeps earlier rows on resume (and new columns)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.keys: list[str] = []
        self.rows: list[dict[str, str]] = []
        if self.path.is_file():
            with self.path.open(newline="") as f:
                reader = csv.DictReader(f)
                self.keys = list(reader.fieldnames or [])
                self.rows = [dict(r) for r in reader]

    def write(
        self, key_values: dict[str, Any], key_excluded: dict[str, tuple[str, ...]], step: int = 0
    ) -> None:
        from stable_baselines3.common.logger import filter_excluded_keys

        self.append(filter_excluded_keys(key_values, key_excluded, "csv"))

    def append(self, key_values: Mapping[str, Any]) -> None:
        """One row (plain numbers and strings; other values are dropped), new columns added."""
        row = {
            k: str(v)
            for k, v in key_values.items()
            if isinstance(v, (int, float, str, np.integer, np.floating))
        }
        new = [k for k in row if k not in self.keys]
        self.rows.append(row)
        if new or not self.path.exists():
            self.keys.extend(sorted(new))
            tmp = self.path.with_name(f".{self.path.name}.tmp")
            with tmp.open("w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=self.keys)
                w.writeheader()
                w.writerows(self.rows)
            os.replace(tmp, self.path)
        else:
            with self.path.open("a", newline="") as f:
                csv.DictWriter(f, fieldnames=self.keys).writerow(row)

    def close(self) -> None:
        pass


def make_logger(run_dir: Path, name: str | None = None):
    """TensorBoard (``tb/``) + ``progress.csv``; with ``name`` (one model of a set): ``tb/<name>/``, ``progress_<name>.csv``."""
    from stable_baselines3.common.logger import KVWriter, Logger, TensorBoardOutputFormat

    class _CSV(ResumableCSV, KVWriter):
        pass

    tb = run_dir / "tb" / name if name else run_dir / "tb"
    tb.mkdir(parents=True, exist_ok=True)
    csv_path = run_dir / (f"progress_{name}.csv" if name else "progress.csv")
    return Logger(str(run_dir), [TensorBoardOutputFormat(str(tb)), _CSV(csv_path)])


# ====================================================================== callbacks


def _callbacks():
    """The callback classes (defined lazily: SB3 is imported only when training)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class StopOnSignal(BaseCallback):
        """Ends ``learn`` at the next env step once a stop was requested (SIGINT / SIGTERM)."""

        def __init__(self, stop: _StopRequest) -> None:
            super().__init__()
            self.stop = stop

        def _on_step(self) -> bool:
            return self.stop.signum is None

    class EpisodeStats(BaseCallback):
        """Per-episode env statistics and reward components -> TensorBoard (``carshare/*``, ``reward/*``)."""

        def __init__(self) -> None:
            super().__init__()
            self.episodes: list[dict] = []
            self.components: dict[str, list[float]] = {}
            self.last: dict[str, float] = {}

        def _on_step(self) -> bool:
            for info in self.locals.get("infos", ()):
                ep = info.get("episode")
                if ep:
                    for k, v in ep.items():
                        if k.startswith("reward_"):
                            self.components.setdefault(k[len("reward_") :], []).append(float(v))
                st = info.get("carshare_episode")
                if st:
                    self.episodes.append(st)
            return True

        def _on_rollout_end(self) -> None:
            if not self.episodes:
                return
            rec = self.logger.record

            def mean(key, rows):
                vals = [
                    r[key]
                    for r in rows
                    if key in r and r[key] is not None and math.isfinite(r[key])
                ]
                return float(np.mean(vals)) if vals else float("nan")

            summary = {}
            for key in (
                "delivery_rate_tasks_per_min",
                "mean_aoi_s",
                "peak_mean_aoi_s",
                "twin_error",
                "total_tasks",
                "invalid_actions",
                "empty_km",
            ):
                summary[key] = mean(key, self.episodes)
                rec(f"carshare/{key}", summary[key])
            phases = sorted({p for e in self.episodes for p in e["phases"]})
            for p in phases:
                rows = [e["phases"][p] for e in self.episodes if p in e["phases"]]
                for key in ("tasks_per_min", "mean_aoi_s", "peak_mean_aoi_s"):
                    rec(f"carshare/{p}/{key}", mean(key, rows))
            for comp, vals in self.components.items():
                rec(f"reward/{comp}", float(np.mean(vals)))
            rec("carshare/episodes", len(self.episodes))
            self.last = summary
            self.episodes, self.components = [], {}

    class AtomicCheckpoints(BaseCallback):
        """``checkpoints/step_<N>.zip`` every ``every`` steps, written atomically."""

        def __init__(self, run_dir: Path, every: int) -> None:
            super().__init__()
            self.run_dir, self.every, self.next_at = run_dir, every, None

        def _on_training_start(self) -> None:
            if self.every:
                self.next_at = (self.num_timesteps // self.every + 1) * self.every

        def _on_step(self) -> bool:
            if self.next_at is not None and self.num_timesteps >= self.next_at:
                save_atomic(self.model, checkpoint_path(self.run_dir, self.num_timesteps))
                self.next_at = (self.num_timesteps // self.every + 1) * self.every
            return True

    class PeriodicEval(BaseCallback):
        """Every ``every_steps``: the current model through the evaluator on held-out seeds; keeps best_model.zip."""

        def __init__(self, run: _Run) -> None:
            super().__init__()
            self.run = run
            self.every = run.cfg.evaluation.every_steps
            self.next_at = None
            self.time_s = 0.0
            self.last_step = None

        def _on_training_start(self) -> None:
            if self.every and self.run.cfg.evaluation.seeds:
                self.next_at = (self.num_timesteps // self.every + 1) * self.every

        def _on_step(self) -> bool:
            if self.next_at is not None and self.num_timesteps >= self.next_at:
                self.evaluate()
                self.next_at = (self.num_timesteps // self.every + 1) * self.every
            return True

        def evaluate(self) -> dict:
            t0 = time.perf_counter()
            out = self.run.evaluate(self.model, self.logger)
            self.time_s += time.perf_counter() - t0
            self.last_step = self.model.num_timesteps
            return out

    class Progress(BaseCallback):
        """A progress line on stderr every ``every`` steps; wall-time shares in TensorBoard (``time/*``)."""

        def __init__(self, run: _Run, every: int, stats, evals, total: int) -> None:
            super().__init__()
            self.run, self.every, self.stats, self.evals, self.total = (
                run,
                every,
                stats,
                evals,
                total,
            )
            self.next_at = None
            self.train_s = 0.0
            self._rollout_end = None

        def _on_training_start(self) -> None:
            self.t0 = time.perf_counter()
            self.n0 = self.num_timesteps
            self.env0 = self.training_env.unwrapped.env_step_time_s
            if self.every:
                self.next_at = (self.num_timesteps // self.every + 1) * self.every

        def _on_rollout_start(self) -> None:
            if self._rollout_end is not None:
                self.train_s += time.perf_counter() - self._rollout_end
                self._rollout_end = None

        def _on_rollout_end(self) -> None:
            self._rollout_end = time.perf_counter()
            shares = self.shares()
            for k, v in shares.items():
                self.logger.record(f"time/{k}", v)

        def _on_training_end(self) -> None:
            self._on_rollout_start()

        def shares(self) -> dict[str, float]:
            wall = max(time.perf_counter() - self.t0, 1e-9)
            env = self.training_env.unwrapped.env_step_time_s - self.env0
            return {
                "steps_per_s": (self.num_timesteps - self.n0) / wall,
                "env_step_fraction": env / wall,
                "train_fraction": self.train_s / wall,
                "eval_fraction": self.evals.time_s / wall,
            }

        def _on_step(self) -> bool:
            if self.next_at is not None and self.num_timesteps >= self.next_at:
                s = self.shares()
                last = self.stats.last
                msg = (
                    f"[carshare-train] step {self.num_timesteps:,}/{self.total:,}  {s['steps_per_s']:.0f} steps/s"
                    f"  env {100 * s['env_step_fraction']:.0f}% train {100 * s['train_fraction']:.0f}%"
                    f" eval {100 * s['eval_fraction']:.0f}%"
                )
                if last:
                    msg += (
                        f"  delivery {last['delivery_rate_tasks_per_min']:.2f} tasks/min"
                        f"  mean AoI {last['mean_aoi_s']:.1f} s"
                    )
                if self.run.best is not None:
                    msg += f"  best {self.run.cfg.evaluation.metric} {self.run.best:.3g}"
                print(msg, file=sys.stderr, flush=True)
                self.next_at = (self.num_timesteps // self.every + 1) * self.every
            return True

    return StopOnSignal, EpisodeStats, AtomicCheckpoints, PeriodicEval, Progress


# ====================================================================== signals


class _StopRequest:
    """SIGINT / SIGTERM: the first asks for a stop at the next step, the second raises KeyboardInterrupt."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict[int, Any] = {}

    def _handle(self, signum, frame) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum
        try:
            print(
                f"[carshare-train] {signal.Signals(signum).name}: stopping after this step and saving a checkpoint"
                " (again to stop at once)",
                file=sys.stderr,
                flush=True,
            )
        except RuntimeError:  # re-entrant write: the signal arrived while stderr was being written
            pass

    def __enter__(self) -> _StopRequest:
        self._old = _install_signal_handler(self._handle)
        return self

    def __exit__(self, *exc) -> None:
        _restore_signal_handlers(self._old)
        self._old = {}


class _SignalsIgnored:
    """Ignore SIGINT / SIGTERM while the last checkpoint is written."""

    def __enter__(self):
        self._old = _install_signal_handler(signal.SIG_IGN)
        return self

    def __exit__(self, *exc) -> None:
        _restore_signal_handlers(self._old)


def _install_signal_handler(handler) -> dict[int, Any]:
    """Set ``handler`` for SIGINT and SIGTERM (main thread only); returns the previous handlers."""
    old: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, handler)
    return old


def _restore_signal_handlers(old: dict[int, Any]) -> None:
    for sig, handler in old.items():
        signal.signal(sig, handler)


# ====================================================================== training


@dataclass
class TrainResult:
    run_dir: Path
    num_timesteps: int
    interrupted: bool = False
    signum: int | None = None
    last_checkpoint: Path | None = None
    final_model: Path | None = None
    best_model: Path | None = None
    best_value: float | None = None
    timing: dict[str, float] = field(default_factory=dict)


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
    """The VecEnv the model trains on: with ``gamma_per_s``, wrapped to record each step's ``dt_s``."""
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


def resume_seed(seed: int, num_timesteps: int) -> int:
    """The seed of a run resumed at ``num_timesteps`` (torch, and the base of the episode seeds)."""
    return int(np.random.SeedSequence([int(seed), int(num_timesteps)]).generate_state(1)[0])


class _Run:
    """One start or resume of a run folder: evaluation bookkeeping shared by the callbacks."""

    def __init__(self, cfg: TrainConfig, env_cfg: CarShareConfig, run_dir: Path) -> None:
        self.cfg, self.env_cfg, self.run_dir = cfg, env_cfg, run_dir
        self.best: float | None = None
        self._baseline_results: list | None = (
            None  # the rule's episodes on the evaluation seeds (run once)
        )
        self.history_path = run_dir / "evaluations.jsonl"
        if self.history_path.is_file():
            for line in self.history_path.read_text().splitlines():
                if line.strip():
                    row = json.loads(line)
                    if row.get("best") is not None:
                        self.best = float(row["best"])

    def save_candidate(self, model) -> tuple[Path, int]:
        """The model (or the list of per-CAV models) saved under ``eval/``, and its step counter."""
        if isinstance(model, (list, tuple)):
            return (
                save_model_set(list(model), self.run_dir / "eval" / "candidate"),
                sum(int(m.num_timesteps) for m in model),
            )
        return save_atomic(model, self.run_dir / "eval" / "candidate.zip"), int(model.num_timesteps)

    def promote(self, cand: Path) -> None:
        """The evaluated candidate becomes the run's best model."""
        if cand.is_dir():
            copy_dir_atomic(cand, self.run_dir / "best_model")
        else:
            copy_atomic(cand, self.run_dir / "best_model.zip")

    def baseline_results(self) -> list:
        """The rule's (``evaluation.baseline``) episodes on the evaluation seeds, run once per session."""
        from carshare_env.evaluation.runner import run_jobs

        ev = self.cfg.evaluation
        if ev.baseline is None:
            return []
        if self._baseline_results is None:
            self._baseline_results = run_jobs(
                self.env_cfg, [ev.baseline], list(ev.seeds), workers=1
            )
        return self._baseline_results

    def evaluate(self, model, logger=None) -> dict:
        """The model (or the list of per-CAV models) through the evaluator (``run_jobs``, in process) on the
        held-out seeds, paired against ``evaluation.baseline`` on the same seeds."""
        import torch as th
        from carshare_agents.validation import paired_entry

        from carshare_env.evaluation.policy import policy_label
        from carshare_env.evaluation.runner import aggregate, run_jobs

        ev = self.cfg.evaluation
        cand, step = self.save_candidate(model)
        rng = (th.get_rng_state(), np.random.get_state(), random.getstate())
        try:
            results = run_jobs(self.env_cfg, [str(cand)], list(ev.seeds), workers=1)
            rule = self.baseline_results()
        finally:
            th.set_rng_state(rng[0])
            np.random.set_state(rng[1])
            random.setstate(rng[2])
        label = policy_label(str(cand))
        metrics = aggregate(
            self.env_cfg,
            self.env_cfg.name,
            list(ev.seeds),
            rule + results,
            baseline=ev.baseline if rule else None,
        )
        entry = metrics["policies"][label]
        value = metric_value(entry, ev.metric)
        guard = None
        if ev.guard_metric is not None and rule:
            from carshare_agents.validation import guard_verdict

            guard = guard_verdict(
                paired_entry(metrics.get("paired"), label, ev.guard_metric),
                ev.guard_metric,
                ev.guard_margin,
            )
        improved = is_better(value, self.best, ev.mode) and (guard is None or guard["passed"])
        if improved:
            self.promote(cand)
            self.best = value
        row = {
            "step": step,
            "metric": ev.metric,
            "value": _finite(value),
            "best": _finite(self.best),
            "improved": improved,
            "seeds": list(ev.seeds),
            "total_tasks": metric_value(entry, "total_tasks"),
            "phases": {p: {k: v["mean"] for k, v in d.items()} for p, d in entry["phases"].items()},
        }
        if rule:
            pair = paired_entry(metrics.get("paired"), label, ev.metric) or {}
            row["baseline"] = ev.baseline
            row["baseline_value"] = _finite(
                metric_value(metrics["policies"][ev.baseline], ev.metric)
            )
            row["paired"] = {
                k: pair.get(k)
                for k in (
                    "n",
                    "mean_diff",
                    "ci95",
                    "relative_change",
                    "relative_ci95",
                    "wins",
                    "ties",
                    "losses",
                    "prob_improvement",
                    "note",
                )
            }
            if guard is not None:
                row["guard"] = guard
        with self.history_path.open("a") as f:
            f.write(json.dumps(row) + "\n")
        if logger is not None:
            logger.record(f"eval/{ev.metric}", value)
            if self.best is not None:
                logger.record(f"eval/best_{ev.metric}", self.best)
            logger.record("eval/total_tasks", row["total_tasks"])
            if rule:
                logger.record(f"eval/{ev.baseline}/{ev.metric}", _nan(row["baseline_value"]))
                logger.record(f"eval/paired_diff/{ev.metric}", _nan(row["paired"]["mean_diff"]))
                ci = row["paired"]["ci95"] or (None, None)
                logger.record(f"eval/paired_diff_lo/{ev.metric}", _nan(ci[0]))
                logger.record(f"eval/paired_diff_hi/{ev.metric}", _nan(ci[1]))
            for p, d in row["phases"].items():
                for k, v in d.items():
                    logger.record(f"eval/{p}/{k}", float("nan") if v is None else v)
        return row


def _finite(x: float | None) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def _write_learning_curve(run_dir: Path) -> None:
    """``learning_curve.png`` from ``evaluations.jsonl`` (skipped without evaluations or matplotlib)."""
    from carshare_agents.curves import CurveError, learning_curve

    try:
        learning_curve(run_dir)
    except (ImportError, CurveError):
        pass


def _nan(x: float | None) -> float:
    return float("nan") if x is None else float(x)


def _write_run_files(
    run_dir: Path, cfg: TrainConfig, env_cfg: CarShareConfig, argv, resumed: bool
) -> None:
    _atomic_write_text(
        run_dir / "config.yaml", yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False)
    )
    _atomic_write_text(
        run_dir / "env_config.yaml",
        yaml.safe_dump(env_cfg.model_dump(mode="json"), sort_keys=False),
    )
    with (run_dir / "command.txt").open("a") as f:
        if resumed:
            f.write(f"# resumed {time.strftime('%Y-%m-%d %H:%M:%S')} in {os.getcwd()}\n")
        else:
            f.write(f"# started {time.strftime('%Y-%m-%d %H:%M:%S')} in {os.getcwd()}\n")
        f.write(_command_line(argv) + "\n")
    name = (
        "versions.json" if not resumed else f"versions_resume_{time.strftime('%Y%m%d_%H%M%S')}.json"
    )
    _atomic_write_text(run_dir / name, json.dumps(versions(), indent=2) + "\n")


def train(
    cfg: TrainConfig, out: str | os.PathLike, argv: Sequence[str] | None = None
) -> TrainResult:
    """Train from scratch into the new run folder ``out``."""
    run_dir = Path(out)
    if run_dir.exists() and (not run_dir.is_dir() or any(run_dir.iterdir())):
        raise TrainingError(
            f"run folder '{run_dir}' already exists; continue it with --resume {run_dir},"
            " or choose another --out"
        )
    env_cfg = env_config(cfg)
    from carshare_agents.validation import resolve

    cfg = resolve(
        cfg, env_cfg
    )  # a config built in code: the task's validation seeds, the primary metric
    _set_threads(cfg)
    if cfg.policy_sharing == "independent":
        return _train_independent(cfg, env_cfg, run_dir, argv)
    venv = _model_env(cfg, make_vec_env(cfg, env_cfg))
    cls = algorithm_class(cfg.algorithm)
    model = cls(
        "MultiInputPolicy",
        venv,
        seed=cfg.seed,
        device="cpu",
        verbose=0,
        **cfg.hyperparameters.sb3_kwargs(cfg.algorithm),
    )
    _attach(model, venv)
    run_dir.mkdir(parents=True, exist_ok=True)
    _write_run_files(run_dir, cfg, env_cfg, argv, resumed=False)
    return _learn(cfg, env_cfg, run_dir, model, resumed=False)


def resume(
    run_dir: str | os.PathLike,
    total_timesteps: int | None = None,
    overrides: Mapping[str, Any] | None = None,
    argv: Sequence[str] | None = None,
) -> TrainResult:
    """Continue the run in ``run_dir`` from its latest checkpoint."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise TrainingError(f"cannot resume: run folder '{run_dir}' does not exist")
    if not (run_dir / "config.yaml").is_file():
        raise TrainingError(
            f"cannot resume: '{run_dir}' is not a training run folder (no config.yaml)"
        )
    extra = dict(overrides or {})
    if total_timesteps is not None:
        extra["total_timesteps"] = int(total_timesteps)
    if "seed" in extra:
        raise TrainingError("cannot resume with another seed: the seed belongs to the run")
    cfg = load_train_config(run_dir / "config.yaml", extra or None)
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
    if meta["algorithm"] != cfg.algorithm:
        raise CheckpointError(
            f"checkpoint '{ckpt}' is {meta['algorithm']}, but the run config says {cfg.algorithm}"
        )
    seed = resume_seed(cfg.seed, meta["num_timesteps"])
    _set_threads(cfg)
    venv = _model_env(cfg, make_vec_env(cfg, env_cfg, seed=seed))
    check_spaces(meta, venv.observation_space, venv.action_space, "the env of this run config")
    if meta["num_timesteps"] >= cfg.total_timesteps and (run_dir / "final_model.zip").is_file():
        print(
            f"[carshare-train] '{run_dir}' is complete ({meta['num_timesteps']:,} >= total_timesteps"
            f" {cfg.total_timesteps:,}); extend it with --total-timesteps N",
            file=sys.stderr,
            flush=True,
        )
        best = run_dir / "best_model.zip"
        return TrainResult(
            run_dir=run_dir,
            num_timesteps=meta["num_timesteps"],
            last_checkpoint=ckpt,
            final_model=run_dir / "final_model.zip",
            best_model=best if best.is_file() else None,
            best_value=_Run(cfg, env_cfg, run_dir).best,
        )
    cls = algorithm_class(cfg.algorithm)
    hp = cfg.hyperparameters.sb3_kwargs(cfg.algorithm)
    arch = hp.pop("policy_kwargs")
    model = cls.load(
        str(ckpt), env=venv, device="cpu", custom_objects=hp
    )  # config.yaml's hyperparameters apply
    _attach(model, venv)
    saved_arch = (model.policy_kwargs or {}).get("net_arch")
    if saved_arch is not None and saved_arch != arch["net_arch"]:
        raise CheckpointError(
            f"checkpoint '{ckpt}' has net_arch {saved_arch}, but the run config says {arch['net_arch']}"
        )
    model._last_obs = None  # start fresh episodes (the env copies are new)
    model.set_random_seed(seed)  # torch, numpy, the action space and the episode seeds
    _write_run_files(run_dir, cfg, env_cfg, argv, resumed=True)
    return _learn(cfg, env_cfg, run_dir, model, resumed=True)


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


def _learn(
    cfg: TrainConfig, env_cfg: CarShareConfig, run_dir: Path, model, resumed: bool
) -> TrainResult:
    from stable_baselines3.common.callbacks import CallbackList

    StopOnSignal, EpisodeStats, AtomicCheckpoints, PeriodicEval, Progress = _callbacks()
    model.set_logger(make_logger(run_dir))
    run = _Run(cfg, env_cfg, run_dir)
    stop = _StopRequest()
    stats = EpisodeStats()
    evals = PeriodicEval(run)
    bar = _progress_bar_available() and cfg.progress_every_steps > 0
    progress = Progress(
        run, 0 if bar else cfg.progress_every_steps, stats, evals, cfg.total_timesteps
    )
    callbacks = CallbackList(
        [
            StopOnSignal(stop),
            stats,
            AtomicCheckpoints(run_dir, cfg.checkpoint_every_steps),
            evals,
            progress,
        ]
    )
    remaining = cfg.total_timesteps - model.num_timesteps
    t0 = time.perf_counter()
    n0 = model.num_timesteps
    interrupted, signum = False, None
    try:
        with stop:
            if remaining > 0:
                model.learn(
                    total_timesteps=remaining,
                    callback=callbacks,
                    reset_num_timesteps=not resumed,
                    tb_log_name="run",
                    progress_bar=bar,
                )
            signum = stop.signum
            interrupted = signum is not None
    except KeyboardInterrupt:
        interrupted, signum = True, stop.signum or signal.SIGINT
    except Exception:  # a crash: keep what was learned, then re-raise
        with _SignalsIgnored():
            try:
                path = save_atomic(model, checkpoint_path(run_dir, model.num_timesteps))
                print(
                    f"[carshare-train] training failed at step {model.num_timesteps:,}; checkpoint {path};"
                    f" continue with --resume {run_dir}",
                    file=sys.stderr,
                    flush=True,
                )
            except Exception:  # noqa: BLE001  the original error matters more
                pass
            model.logger.close()
        raise
    wall = time.perf_counter() - t0
    result = TrainResult(
        run_dir=run_dir,
        num_timesteps=int(model.num_timesteps),
        interrupted=interrupted,
        signum=int(signum) if signum is not None else None,
    )
    with _SignalsIgnored():
        result.last_checkpoint = save_atomic(model, checkpoint_path(run_dir, model.num_timesteps))
        if interrupted:
            print(
                f"[carshare-train] interrupted at step {model.num_timesteps:,}; checkpoint"
                f" {result.last_checkpoint}; continue with --resume {run_dir}",
                file=sys.stderr,
                flush=True,
            )
        else:
            result.final_model = save_atomic(model, run_dir / "final_model.zip")
            if cfg.evaluation.seeds and evals.last_step != model.num_timesteps:
                t_ev = time.perf_counter()
                run.evaluate(model, model.logger)
                evals.time_s += time.perf_counter() - t_ev
        env_s = (
            model.get_env().unwrapped.env_step_time_s
            if model.get_env() is not None
            else float("nan")
        )
        result.timing = {
            "wall_s": wall,
            "steps": int(model.num_timesteps - n0),
            "steps_per_s": (model.num_timesteps - n0) / max(wall, 1e-9),
            "env_step_fraction": env_s / max(wall, 1e-9),
            "train_fraction": progress.train_s / max(wall, 1e-9),
            "eval_fraction": evals.time_s / max(wall, 1e-9),
        }
        model.logger.record("time/total_timesteps", int(model.num_timesteps))
        model.logger.dump(model.num_timesteps)
        model.logger.close()
        best = run_dir / "best_model.zip"
        result.best_model = best if best.is_file() else None
        result.best_value = run.best
        summary = {
            "num_timesteps": result.num_timesteps,
            "interrupted": interrupted,
            "best_metric": cfg.evaluation.metric,
            "primary_metric": cfg.primary_metric,
            "best_value": _finite(run.best) if run.best is not None else None,
            "last_session": result.timing,
        }
        _atomic_write_text(run_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
        _write_learning_curve(run_dir)
    if not interrupted:
        print(
            f"[carshare-train] done: {model.num_timesteps:,} steps in {wall:.0f} s"
            f" ({result.timing['steps_per_s']:.0f} steps/s); outputs in {run_dir}/",
            file=sys.stderr,
            flush=True,
        )
    return result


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
    from carshare_agents.vec_env import SingleCavVecEnv

    cls = algorithm_class(cfg.algorithm)
    chunk = cfg.hyperparameters.n_steps * cfg.n_envs
    r = 0
    if resume_from is None:
        base = make_vec_env(cfg, env_cfg)
        n = base.n_agents
        models, views = [], []
        for k in range(n):
            view = SingleCavVecEnv(base, k, {})
            env = _model_env(cfg, view)
            model = cls(
                "MultiInputPolicy",
                env,
                seed=(cfg.seed + k) % 2**32,
                device="cpu",
                verbose=0,
                **cfg.hyperparameters.sb3_kwargs(cfg.algorithm),
            )
            _attach(model, env)
            models.append(model)
            views.append(view)
    else:
        files = model_set_files(resume_from)
        metas = [read_meta(f) for f in files]
        done = sum(m["num_timesteps"] for m in metas)
        for f, meta in zip(files, metas):
            if meta["algorithm"] != cfg.algorithm:
                raise CheckpointError(
                    f"checkpoint '{f}' is {meta['algorithm']}, but the run config says {cfg.algorithm}"
                )
        state_path = resume_from / STATE_FILE
        if state_path.is_file():
            try:
                r = int(json.loads(state_path.read_text())["round"])
            except (ValueError, KeyError, TypeError) as exc:
                raise TrainingError(f"cannot resume: '{state_path}' is unreadable: {exc}") from None
        else:  # an older checkpoint: rounds of one rollout each
            r = done // max(chunk, 1)
        seed = resume_seed(cfg.seed, done)
        base = make_vec_env(cfg, env_cfg, seed=seed)
        n = base.n_agents
        if len(files) != n:
            raise CheckpointError(
                f"checkpoint '{resume_from}' holds {len(files)} CAV models, but the env of this run"
                f" config has {n} CAVs (fleet.n_cavs)"
            )
        final = run_dir / "final_model"
        if done >= cfg.total_timesteps and model_set_files(final):
            print(
                f"[carshare-train] '{run_dir}' is complete ({done:,} >= total_timesteps {cfg.total_timesteps:,});"
                " extend it with --total-timesteps N",
                file=sys.stderr,
                flush=True,
            )
            best = run_dir / "best_model"
            return TrainResult(
                run_dir=run_dir,
                num_timesteps=done,
                last_checkpoint=resume_from,
                final_model=final,
                best_model=best if best.is_dir() else None,
                best_value=_Run(cfg, env_cfg, run_dir).best,
            )
        hp = cfg.hyperparameters.sb3_kwargs(cfg.algorithm)
        arch = hp.pop("policy_kwargs")
        models, views = [], []
        for k, (f, meta) in enumerate(zip(files, metas)):
            view = SingleCavVecEnv(base, k, {})
            check_spaces(
                meta, view.observation_space, view.action_space, "the env of this run config"
            )
            env = _model_env(cfg, view)
            model = cls.load(
                str(f), env=env, device="cpu", custom_objects=hp
            )  # config.yaml's hyperparameters apply
            _attach(model, env)
            saved_arch = (model.policy_kwargs or {}).get("net_arch")
            if saved_arch is not None and saved_arch != arch["net_arch"]:
                raise CheckpointError(
                    f"checkpoint '{f}' has net_arch {saved_arch}, but the run config says"
                    f" {arch['net_arch']}"
                )
            model._last_obs = None  # start fresh episodes (the env copies are new)
            models.append(model)
            views.append(view)
        for k, model in enumerate(
            models
        ):  # torch / numpy / action spaces; the last call sets the global RNGs
            model.set_random_seed((seed + k) % 2**32)

    def actor(model):
        if cfg.algorithm == "maskable_ppo":
            return lambda obs, masks: model.predict(obs, action_masks=masks, deterministic=False)[0]
        return lambda obs, masks: model.predict(obs, deterministic=False)[
            0
        ]  # masked picks become no-ops

    for k, view in enumerate(views):
        view.others = {j: actor(models[j]) for j in range(n) if j != k}
    run_dir.mkdir(parents=True, exist_ok=True)
    _write_run_files(run_dir, cfg, env_cfg, argv, resumed=resume_from is not None)
    for k, model in enumerate(models):
        model.set_logger(make_logger(run_dir, f"cav_{k}"))

    StopOnSignal, EpisodeStats, *_ = _callbacks()
    run = _Run(cfg, env_cfg, run_dir)
    stop = _StopRequest()
    stats = [EpisodeStats() for _ in models]

    def total() -> int:
        return sum(int(m.num_timesteps) for m in models)

    def state() -> dict[str, Any]:
        return {
            "round": r,
            "num_timesteps": total(),
            "per_cav_timesteps": [int(m.num_timesteps) for m in models],
        }

    def next_mark(every: int) -> int | None:
        return (total() // every + 1) * every if every else None

    ck_every = cfg.checkpoint_every_steps
    ev_every = cfg.evaluation.every_steps if cfg.evaluation.seeds else 0
    pr_every = cfg.progress_every_steps
    next_ck, next_ev, next_pr = next_mark(ck_every), next_mark(ev_every), next_mark(pr_every)
    eval_s, last_eval = 0.0, None
    interrupted, signum = False, None
    t0 = time.perf_counter()
    r0, n0 = r, total()
    try:
        with stop:
            while total() < cfg.total_timesteps and stop.signum is None:
                k = r % n
                model = models[k]
                model._last_obs = (
                    None  # the view hands over the running episodes' current observations
                )
                model.learn(
                    total_timesteps=chunk,
                    callback=[StopOnSignal(stop), stats[k]],
                    reset_num_timesteps=False,
                    tb_log_name=f"cav_{k}",
                )
                r += 1
                if stop.signum is not None:
                    break
                if next_ck is not None and total() >= next_ck:
                    save_model_set(models, checkpoint_dir(run_dir, total()), state())
                    next_ck = next_mark(ck_every)
                if next_ev is not None and total() >= next_ev:
                    t_ev = time.perf_counter()
                    run.evaluate(models, model.logger)
                    eval_s += time.perf_counter() - t_ev
                    last_eval = total()
                    next_ev = next_mark(ev_every)
                if next_pr is not None and total() >= next_pr:
                    wall = max(time.perf_counter() - t0, 1e-9)
                    msg = (
                        f"[carshare-train] step {total():,}/{cfg.total_timesteps:,} (round {r}, {n} CAV models)"
                        f"  {(total() - n0) / wall:.0f} steps/s"
                    )
                    if run.best is not None:
                        msg += f"  best {cfg.evaluation.metric} {run.best:.3g}"
                    print(msg, file=sys.stderr, flush=True)
                    next_pr = next_mark(pr_every)
            signum = stop.signum
            interrupted = signum is not None
    except KeyboardInterrupt:
        interrupted, signum = True, stop.signum or signal.SIGINT
    except Exception:  # a crash: keep what was learned, then re-raise
        with _SignalsIgnored():
            try:
                path = save_model_set(models, checkpoint_dir(run_dir, total()), state())
                print(
                    f"[carshare-train] training failed at step {total():,}; checkpoint {path};"
                    f" continue with --resume {run_dir}",
                    file=sys.stderr,
                    flush=True,
                )
            except Exception:  # noqa: BLE001  the original error matters more
                pass
            for m in models:
                m.logger.close()
        raise
    wall = time.perf_counter() - t0
    result = TrainResult(
        run_dir=run_dir,
        num_timesteps=total(),
        interrupted=interrupted,
        signum=int(signum) if signum is not None else None,
    )
    with _SignalsIgnored():
        result.last_checkpoint = save_model_set(models, checkpoint_dir(run_dir, total()), state())
        if interrupted:
            print(
                f"[carshare-train] interrupted at step {total():,}; checkpoint {result.last_checkpoint};"
                f" continue with --resume {run_dir}",
                file=sys.stderr,
                flush=True,
            )
        else:
            result.final_model = save_model_set(models, run_dir / "final_model")
            if cfg.evaluation.seeds and last_eval != total():
                t_ev = time.perf_counter()
                run.evaluate(models, models[0].logger)
                eval_s += time.perf_counter() - t_ev
        result.timing = {
            "wall_s": wall,
            "steps": total() - n0,
            "steps_per_s": (total() - n0) / max(wall, 1e-9),
            "env_step_fraction": base.env_step_time_s / max(wall, 1e-9),
            "eval_fraction": eval_s / max(wall, 1e-9),
            "rounds": r - r0,
        }
        for m in models:
            m.logger.record("time/total_timesteps", int(m.num_timesteps))
            m.logger.dump(m.num_timesteps)
            m.logger.close()
        base.close()
        best = run_dir / "best_model"
        result.best_model = best if best.is_dir() else None
        result.best_value = run.best
        summary = {
            "num_timesteps": result.num_timesteps,
            "per_cav_timesteps": [int(m.num_timesteps) for m in models],
            "policy_sharing": "independent",
            "interrupted": interrupted,
            "best_metric": cfg.evaluation.metric,
            "best_value": _finite(run.best) if run.best is not None else None,
            "last_session": result.timing,
        }
        _atomic_write_text(run_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
        _write_learning_curve(run_dir)
    if not interrupted:
        print(
            f"[carshare-train] done: {total():,} steps ({n} CAV models, {r} rounds) in {wall:.0f} s"
            f" ({result.timing['steps_per_s']:.0f} steps/s); outputs in {run_dir}/",
            file=sys.stderr,
            flush=True,
        )
    return result
