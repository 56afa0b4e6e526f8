"""Validation during training: the declared primary metric, validation seeds, the paired rule.

**Primary metric.** ``primary_metric`` in a training config names the one metric that
selects checkpoints (``best_model``), declared before the run starts: ``total_tasks``,
``PHASE.peak_mean_aoi_s`` and the other keys of :data:`carshare_agents.config.TOP_METRIC_KEYS`
/ ``PHASE_METRIC_KEYS``, or ``service.KEY`` on demand. It sets ``evaluation.metric``, and
``evaluation.mode`` follows the metric's direction in the evaluator's statistics (lower AoI
is better, more deliveries are better). On a benchmark task it is required.

**Validation seeds.** On a task (a scenario with a ``task:`` section), periodic evaluation
uses ``task.seeds.validation`` only: the first ``evaluation.validation_seeds`` of it unless
``evaluation.seeds`` lists seeds, which must then lie in that range. Train and test seeds
are refused. The resolved seeds are written into the run's ``config.yaml``.

**The rule on the same seeds.** Each evaluation is paired against ``evaluation.baseline``
(default ``aoi_shortest_path``, the tuned rule on a task) on the same seeds, with the
evaluator's paired statistics (:func:`carshare_env.evaluation.stats.paired_difference`):
the row of ``evaluations.jsonl`` gets the rule's mean (``baseline_value``) and the paired
difference of the primary metric (``paired``: mean, 95 % bootstrap interval, relative
change, wins / ties / losses). The rule runs once per start or resume of a run (its episodes
do not depend on the policy), and its per-seed results are kept in memory.

**Non-inferiority guard.** ``evaluation.guard_metric`` (e.g. ``total_tasks``) with
``evaluation.guard_margin`` (default 0.02) makes checkpoint selection constrained: a checkpoint
becomes ``best_model`` only if its primary metric is the best so far *and* the worse end of the
paired relative 95 % interval of the guard metric against the rule is within the margin (for
deliveries: the lower bound ≥ −2 %). Each row of ``evaluations.jsonl`` then holds ``guard``:
the metric, its relative change and interval, the margin and ``passed``. This is how a policy
that lowers the peak AoI is kept from buying it with deliveries.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from carshare_agents.seeds import range_of, validation_seeds

from carshare_env.config import CarShareConfig, ConfigError
from carshare_env.evaluation.stats import DIRECTIONS


def metric_direction(metric: str) -> str:
    """``higher``, ``lower`` or ``none`` for a training metric name (``PHASE.KEY``, ``service.KEY``
    or a total)."""
    return DIRECTIONS.get(metric.rpartition(".")[2], "none")


def resolve(cfg, env_cfg: CarShareConfig):
    """The training config with ``primary_metric`` applied and, on a task, the validation seeds
    resolved (``ConfigError`` for a missing primary metric on a task or seeds outside
    validation)."""
    from carshare_agents.config import check_metric_name, metric_example

    ev = cfg.evaluation
    update: dict[str, Any] = {}
    if cfg.primary_metric is not None:
        check_metric_name(cfg.primary_metric, env_cfg, "primary_metric")
        direction = metric_direction(cfg.primary_metric)
        if direction == "none":
            raise ConfigError(
                f"invalid training config: primary_metric '{cfg.primary_metric}' has no direction"
                " (better is neither higher nor lower); choose another metric"
            )
        mode = "max" if direction == "higher" else "min"
        if "metric" in ev.model_fields_set and ev.metric != cfg.primary_metric:
            raise ConfigError(
                f"invalid training config: evaluation.metric '{ev.metric}' differs from"
                " primary_metric"
                f" '{cfg.primary_metric}'; give only primary_metric"
            )
        if "mode" in ev.model_fields_set and ev.mode != mode:
            raise ConfigError(
                f"invalid training config: evaluation.mode '{ev.mode}' contradicts primary_metric"
                f" '{cfg.primary_metric}' (better is {direction}: mode {mode})"
            )
        update.update(metric=cfg.primary_metric, mode=mode)
    if ev.guard_metric is not None:
        check_metric_name(ev.guard_metric, env_cfg, "evaluation.guard_metric")
        if metric_direction(ev.guard_metric) == "none":
            raise ConfigError(
                f"invalid training config: evaluation.guard_metric '{ev.guard_metric}' has no"
                " direction (better is neither higher nor lower); choose another metric"
            )
        if ev.baseline is None:
            raise ConfigError(
                "invalid training config: evaluation.guard_metric needs evaluation.baseline"
                " (the guard is a paired comparison with the rule)"
            )
    if ev.baseline is not None:
        from carshare_env.evaluation.policy import PolicyError, make_policy

        try:
            make_policy(ev.baseline)
        except PolicyError as exc:
            raise ConfigError(f"invalid training config: evaluation.baseline: {exc}") from None
    task = env_cfg.task
    if task is not None:
        if cfg.primary_metric is None:
            raise ConfigError(
                f"invalid training config: scenario '{cfg.scenario}' is the benchmark task"
                f" {task.id}; declare primary_metric (e.g. {metric_example(env_cfg)}) before"
                " training"
            )
        val = task.seeds.validation
        if "seeds" in ev.model_fields_set:
            outside = [s for s in ev.seeds if range_of(env_cfg, s) != "validation"]
            if outside:
                names = sorted({range_of(env_cfg, s) or "no range" for s in outside})
                raise ConfigError(
                    f"invalid training config: evaluation.seeds {outside[:5]} lie outside"
                    f" task.seeds.validation [{val.start}, {val.stop}) ({', '.join(names)}); on a"
                    " task"
                    " checkpoints are selected on validation seeds only"
                )
        else:
            update["seeds"] = tuple(validation_seeds(env_cfg, ev.validation_seeds))
    if not update:
        return cfg
    evaluation = type(ev).model_validate({**ev.model_dump(), **update})
    return cfg.model_copy(update={"evaluation": evaluation})


def paired_entry(paired: Mapping[str, Any] | None, label: str, metric: str) -> dict | None:
    """The paired difference of ``metric`` for policy ``label`` in a ``metrics.json`` ``paired``
    block."""
    if not paired:
        return None
    node: Any = (paired.get("policies") or {}).get(label)
    head, _, tail = metric.partition(".")
    if node is None:
        return None
    if tail:
        node = (
            node.get("service") if head == "service" else (node.get("phases") or {}).get(head)
        ) or {}
        return node.get(tail)
    return node.get(metric)


def guard_verdict(pair: Mapping[str, Any] | None, metric: str, margin: float) -> dict:
    """Whether a checkpoint is non-inferior to the rule in ``metric``: the worse end of the paired
    relative 95 % interval (lower bound for a higher-is-better metric, upper bound otherwise) is
    within ``margin``. No interval (fewer than 2 seeds, a zero baseline) fails the guard."""
    pair = pair or {}
    ci = pair.get("relative_ci95")
    higher = metric_direction(metric) == "higher"
    worse = None if not ci or ci[0] is None else (ci[0] if higher else ci[1])
    passed = worse is not None and (worse >= -margin if higher else worse <= margin)
    return {
        "metric": metric,
        "relative_change": pair.get("relative_change"),
        "relative_ci95": ci,
        "margin": margin,
        "passed": bool(passed),
    }
