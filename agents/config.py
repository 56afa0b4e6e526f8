"""Typed training configs: SB3's :class:`TrainConfig`, and the pieces every engine's config shares.

:class:`StrictModel` (frozen, unknown keys rejected), :class:`EvaluationSettings` (periodic
evaluation on held-out seeds, the paired rule and the guard), :func:`read_run_config` (a
YAML path, a mapping or an instance, with overrides deep-merged), :func:`env_config` (the env
config of a training config, ``env_overrides`` named in errors) and :func:`check_metric` (the
evaluation metric against the scenario) serve the SB3 config here and RLlib's
(:mod:`carshare_agents.rllib.training`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from carshare_env.config import (
    CarShareConfig,
    ConfigError,
    deep_merge,
    load_config,
    parse_yaml_mapping,
    wrap_validation_error,
)


class StrictModel(BaseModel):
    """A frozen config model that rejects unknown keys and validates its defaults."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


Width = Annotated[int, Field(ge=1, le=65536)]


class NetArch(StrictModel):
    pi: tuple[Width, ...] = Field(description="hidden layers of the policy head")
    vf: tuple[Width, ...] = Field(description="hidden layers of the value head")


class PolicyKwargs(StrictModel):
    net_arch: tuple[Width, ...] | NetArch = Field(
        (64, 64),
        description="hidden layer widths (shared by both heads), or {pi: [...], vf: [...]}",
    )


class Hyperparameters(StrictModel):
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


class EvaluationSettings(StrictModel):
    every_steps: int = Field(
        20_000, ge=0, description="[steps] evaluate this often (0: only at the end)"
    )
    seeds: tuple[Annotated[int, Field(ge=0)], ...] = Field(
        (100, 101, 102),
        description="held-out episode seeds (empty: no evaluation, no best_model.zip)",
    )
    metric: str = Field(
        "congestion.peak_mean_aoi_s",
        description="PHASE.throughput_tasks_per_min|peak_mean_aoi_s|mean_aoi_s, total_tasks,"
        " mean_task_time_s,"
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
        description="non-inferiority guard on checkpoint selection: a checkpoint becomes best_model"
        " only"
        " if the worse end of the paired relative CI of this metric against the baseline is within"
        " guard_margin (e.g. total_tasks); null: no guard",
    )
    guard_margin: float = Field(
        0.02,
        ge=0.0,
        le=1.0,
        description="[-] the guard's margin: relative loss allowed at the CI's worse end (0.02 = -2"
        " %)",
    )


class TrainConfig(StrictModel):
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
        description="the metric that selects checkpoints, declared before the run (sets"
        " evaluation.metric and"
        " its mode from the metric's direction); required on a benchmark task",
    )
    evaluation: EvaluationSettings = EvaluationSettings()
    checkpoint_every_steps: int = Field(
        20_000, ge=0, description="[steps] checkpoint this often (0: end only)"
    )
    policy_sharing: Literal["shared", "role_conditioned", "independent"] = Field(
        "shared",
        description="shared: one network for all CAVs; role_conditioned: one network, the CAV"
        " one-hot joins"
        " the observation; independent: one model (own weights) per CAV, trained in round-robin"
        " rounds",
    )
    progress_every_steps: int = Field(
        5_000, ge=0, description="[steps] progress line on stderr (0: quiet)"
    )
    torch_threads: int | None = Field(
        1,
        ge=1,
        le=256,
        description="torch intra-op threads (1: best for these small nets next to the env; None:"
        " torch's default)",
    )

    @model_validator(mode="before")
    @classmethod
    def _independent_alias(cls, data: Any) -> Any:
        """Older configs' ``independent: true / false`` = ``policy_sharing: role_conditioned /
        shared``.

        Given with ``policy_sharing: shared | role_conditioned`` (e.g. ``--set
        independent=true`` on a newer YAML), the alias decides; with ``policy_sharing:
        independent``, ``true`` is an error.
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
    """A validated :class:`TrainConfig` from a YAML path or a mapping, with ``overrides``
    deep-merged.

    Also validates the env config (``scenario`` + ``env_overrides``), the evaluation metric
    against the scenario's phases, and the batch size against the rollout size.
    """
    from carshare_agents.validation import resolve

    cfg = read_run_config(TrainConfig, source, overrides, "training config", tags=("NetArch",))
    env_cfg = env_config(cfg)
    cfg = resolve(cfg, env_cfg)
    check_metric(cfg, env_cfg)
    independent = cfg.policy_sharing == "independent"
    rollout = (
        cfg.hyperparameters.n_steps * cfg.n_envs * (1 if independent else env_cfg.fleet.n_cavs)
    )
    if cfg.hyperparameters.batch_size > rollout:
        raise ConfigError(
            "invalid training config: hyperparameters.batch_size"
            f" ({cfg.hyperparameters.batch_size}) exceeds the"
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
            "invalid training config: algorithm 'ppo' samples masked actions (the env turns them"
            " into no-ops);"
            " env_overrides.env.invalid_action: raise would stop training (use maskable_ppo)"
        )
    return cfg


def env_config(cfg: TrainConfig) -> CarShareConfig:
    """The env config of a training config (``ConfigError`` names ``env_overrides`` fields).
    On a scenario that is a benchmark task, ``env_overrides`` may not drop or change its
    ``task:`` section (only ``task.tuned_beta``); on another scenario they may add one."""
    try:
        env_cfg = load_config(cfg.scenario, cfg.env_overrides or None)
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
    if "task" in cfg.env_overrides:
        from carshare_env.benchmark import check_task_overrides

        base = load_config(cfg.scenario).task
        if base is not None:
            check_task_overrides(
                base.id,
                {"task": cfg.env_overrides["task"]},
                f"invalid training config (scenario '{cfg.scenario}')",
                prefix="env_overrides.",
            )
    return env_cfg


def metric_names(env_cfg: CarShareConfig) -> list[str]:
    """Every metric a training config may name on ``env_cfg``: the totals, ``PHASE.KEY`` for
    its phases that start before the horizon, and ``service.KEY`` on demand."""
    phases = [p.name for p in env_cfg.traffic.phases if p.start_s < env_cfg.horizon_s]
    names = list(TOP_METRIC_KEYS) + [f"{p}.{k}" for p in phases for k in PHASE_METRIC_KEYS]
    if env_cfg.demand.mode == "on_demand":
        from carshare_env.evaluation.runner import SERVICE_KEYS

        names += [f"service.{k}" for k in SERVICE_KEYS]
    return names


def metric_example(env_cfg: CarShareConfig) -> str:
    """Two metrics of ``env_cfg`` for a message: ``total_tasks`` and the peak AoI of its first
    phase after ``normal`` (or of its only phase)."""
    phases = [p.name for p in env_cfg.traffic.phases if p.start_s < env_cfg.horizon_s]
    return f"total_tasks or {phases[min(1, len(phases) - 1)]}.peak_mean_aoi_s"


def check_metric_name(
    metric: str, env_cfg: CarShareConfig, field: str, default: bool = False
) -> None:
    """Raise :class:`ConfigError` unless ``metric`` (the training config's ``field``; ``default``:
    not written, its default) is a metric of ``env_cfg`` (:func:`metric_names`); the message
    lists the valid forms and suggests the nearest valid names of this scenario."""
    import difflib

    from carshare_env.evaluation.runner import SERVICE_KEYS

    names = metric_names(env_cfg)
    if metric in names:
        return
    phases = env_cfg.traffic.phases
    head, _, tail = metric.partition(".")
    shown = f"'{metric}'" + (" (the default)" if default else "")
    start = next((p.start_s for p in phases if p.name == head), None)
    if start is not None and tail in PHASE_METRIC_KEYS:
        raise ConfigError(
            f"invalid training config: {field} {shown}: phase '{head}' starts at {start:g} s,"
            f" after the horizon ({env_cfg.horizon_s:g} s)"
        )
    if tail in PHASE_METRIC_KEYS:  # an unknown phase: the same key in this scenario's phases
        close = [n for n in names if n.endswith(f".{tail}") and not n.startswith("service.")]
    else:
        close = difflib.get_close_matches(metric, names, n=1, cutoff=0.6)
    on_demand = env_cfg.demand.mode == "on_demand"
    raise ConfigError(
        f"invalid training config: {field} {shown} is not a metric of this scenario; use"
        f" PHASE.KEY with a phase of {[p.name for p in phases]} and KEY in"
        f" {list(PHASE_METRIC_KEYS)}, or one of {list(TOP_METRIC_KEYS)}"
        + (f", or service.KEY with KEY in {list(SERVICE_KEYS)}" if on_demand else "")
        + (f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else "")
    )


def check_metric(cfg: TrainConfig, env_cfg: CarShareConfig) -> None:
    """The evaluation metric (set by ``primary_metric`` or written, or its default) and the
    guard metric are metrics of the scenario."""
    ev = cfg.evaluation
    check_metric_name(
        ev.metric, env_cfg, "evaluation.metric", default="metric" not in ev.model_fields_set
    )
    if ev.guard_metric is not None:
        check_metric_name(ev.guard_metric, env_cfg, "evaluation.guard_metric")
