"""Benchmark suites: named, versioned lists of task scenarios.

A task is a shipped scenario with a ``task:`` section (:class:`carshare_env.config.TaskConfig`):
its registry id, version, the three disjoint seed ranges (train / validation / test) and the
beta tuned for ``aoi_shortest_path`` on train seeds. A suite is a tuple of such scenario names.
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import partial
from typing import Any

from carshare_env.config import CarShareConfig, ConfigError, load_config

# suite name -> task scenario names (each a shipped scenario with a `task:` section)
SUITES: dict[str, tuple[str, ...]] = {
    # the tasks whose headroom was confirmed on test seeds (docs/benchmark.md), then the
    # held-out map (the large city is configs/benchmark/large_city_incidents.yaml, run by path)
    "carshare-v0": (
        "campus_incidents",
        "grid_incidents",
        "city_incidents",
        "campus_on_demand_incidents",
        "city_incidents_heldout",
    ),
    # the same five tasks where the policy routes every CAV, empty or loaded
    # (env.transport_control: policy), and the vector observation carries each exit route's
    # prior risk, AoI, density and jam age (observation.features: route_risk); docs/benchmark.md
    "carshare-v1": (
        "campus_incidents_v1",
        "grid_incidents_v1",
        "city_incidents_v1",
        "campus_on_demand_incidents_v1",
        "city_incidents_heldout_v1",
    ),
}

# task id -> scenario name, of every shipped task (registered on import; see register_tasks)
TASKS: dict[str, str] = {}


def suite_names() -> list[str]:
    return sorted(SUITES)


def suite_tasks(suite: str) -> list[tuple[str, CarShareConfig]]:
    """The (scenario name, config) of every task of ``suite``, in suite order."""
    if suite not in SUITES:
        raise ConfigError(f"unknown benchmark suite {suite!r}; known: {suite_names()}")
    out = []
    for name in SUITES[suite]:
        cfg = load_config(name)
        if cfg.task is None:
            raise ConfigError(f"scenario {name!r} of suite {suite!r} has no 'task:' section")
        out.append((name, cfg))
    return out


def task_scenarios() -> dict[str, str]:
    """Task id -> scenario name of every shipped scenario with a ``task:`` section."""
    from carshare_env.config import scenario_names

    out = {}
    for name in scenario_names():
        cfg = load_config(name)
        if cfg.task is not None:
            out[cfg.task.id] = name
    return out


# what a task's `task:` section lets overrides change: the tuned beta alone (null, to try
# another routing.beta); its id, version, seeds and the rest stay the task's
TASK_OVERRIDABLE = ("tuned_beta",)


def check_task_overrides(
    task_id: str, overrides: Mapping[str, Any] | None, where: str, prefix: str = ""
) -> None:
    """Raise :class:`ConfigError` if config ``overrides`` (``where`` names them, and ``prefix``
    their keys) would change the ``task:`` section of task ``task_id``: drop it, or set
    anything but ``task.tuned_beta``."""
    if not overrides or "task" not in overrides:
        return
    task = overrides["task"]
    fixed = (
        f"the task section of {task_id} is fixed, except task.tuned_beta (null, to try another"
        " routing.beta)"
    )
    if not isinstance(task, Mapping):
        raise ConfigError(f"{where}: {prefix}task = {task!r} would drop the task; {fixed}")
    bad = [k for k in task if k not in TASK_OVERRIDABLE]
    if bad:
        raise ConfigError(
            f"{where}: {prefix}task.{bad[0]} = {task[bad[0]]!r} would change it; {fixed}"
        )


def make_task(kind: str, task_id: str, task_scenario: str, /, **kwargs: Any):
    """A task id's entry point (as a ``functools.partial``, so specs pickle): builds ``kind``
    (``parallel``, ``aec`` or ``single``) of the task's scenario ``task_scenario``. It takes
    env arguments (``render_mode``, ``max_cycles``) and config overrides
    (``env={"infos": "flat"}``, ``traffic={"n_vehicles": 80}``), but refuses what would replace
    the task: another ``scenario=``, a whole ``config=``, or a change of its ``task:`` section
    (:func:`check_task_overrides`)."""
    given = kwargs.pop("scenario", task_scenario)
    if given != task_scenario:
        raise ConfigError(
            f"{task_id} builds the task's scenario '{task_scenario}'; scenario={given!r} would"
            f" replace it: make that one with the id carshare_env/CarShare-v1"
            f" (scenario={given!r}), or pass config overrides to the task id (e.g."
            " env={'infos': 'flat'})"
        )
    if kwargs.get("config") is not None:
        raise ConfigError(
            f"{task_id} builds the task's scenario '{task_scenario}'; config= would replace it:"
            " pass config overrides instead (e.g. env={'infos': 'flat'}), or make the config"
            " with carshare_env.parallel_env(config=...)"
        )
    kwargs.pop("config", None)
    check_task_overrides(task_id, kwargs, f"make({task_id!r})")
    import carshare_env

    if kind == "parallel":
        return carshare_env.parallel_env(task_scenario, **kwargs)
    if kind == "aec":
        return carshare_env.env(task_scenario, **kwargs)
    from carshare_env.envs.single_agent import CarShareSingleAgentEnv

    return CarShareSingleAgentEnv(task_scenario, **kwargs)


def register_tasks() -> None:
    """Register every shipped task id (e.g. ``carshare_env/Campus-Incidents-v0``) in Gymnasium's
    registry (the single-agent view) and PettingZoo's (parallel and AEC), idempotently; each id
    makes its scenario through :func:`make_task`: ``pettingzoo.make("parallel", task_id)`` is
    ``parallel_env(scenario)``, and a ``scenario=`` that is not the task's is refused."""
    import gymnasium

    TASKS.update(task_scenarios())
    try:
        import pettingzoo
    except ImportError:  # pragma: no cover - pettingzoo is a core dependency
        pettingzoo = None
    reg = getattr(pettingzoo, "register", None)
    for task_id, name in TASKS.items():
        spec = {"kwargs": {"scenario": name}}
        if task_id not in gymnasium.registry:
            gymnasium.register(
                id=task_id, entry_point=partial(make_task, "single", task_id, name), **spec
            )
        if reg is None:  # pettingzoo < 1.27 has no registry
            continue
        if task_id not in pettingzoo.parallel_registry:
            reg(
                "parallel",
                task_id,
                entry_point=partial(make_task, "parallel", task_id, name),
                **spec,
            )
        if task_id not in pettingzoo.aec_registry:
            reg("aec", task_id, entry_point=partial(make_task, "aec", task_id, name), **spec)


# ---------------------------------------------------------------------- headroom

# the reference rows of the headroom table, in order (registry names of carshare_baselines)
REFERENCES = (
    "random",
    "shortest_path",
    "aoi_shortest_path",
    "perfect_info_aoi_shortest_path",
    "oracle_shortest_path",
    "aoi_patrol",
    "informed_aoi_shortest_path",
)
PARTIAL_INFO = "informed_aoi_shortest_path"  # the partial-information reference (twin + config)
TUNED_RULE = "aoi_shortest_path"  # normalised score 0
CEILING = "perfect_info_aoi_shortest_path"  # normalised score 1
HEADROOM_MIN = (
    0.08  # a task needs the ceiling >= 8 % above the tuned rule in total deliveries, CI excluding 0
)


def paired_gap(base, other) -> dict:
    """Paired comparison of ``other`` against ``base`` over the same seeds (one value each),
    through the evaluator's statistics (:func:`carshare_env.evaluation.stats.paired_difference`:
    95 % percentile bootstrap over seeds, 10k resamples, fixed generator seed).

    ``diff``: mean of ``other - base`` with its CI; ``rel``: ``mean(other) / mean(base) - 1``
    with its CI (the seeds resampled jointly)."""
    from carshare_env.evaluation import stats

    if len(base) != len(other) or len(base) < 2:
        raise ValueError(
            f"paired_gap needs two equal-length series of >= 2 seeds, got {len(base)} and"
            f" {len(other)}"
        )
    d = stats.paired_difference(base, other, "higher")
    return {
        "n": d["n"],
        "method": stats.method(),
        "base_mean": d["baseline_mean"],
        "other_mean": d["policy_mean"],
        "diff": d["mean_diff"],
        "diff_ci95": d["ci95"],
        "rel": d["relative_change"],
        "rel_ci95": d["relative_ci95"],
        "note": d["note"],
    }


def headroom_row(metrics: dict, references=REFERENCES) -> dict:
    """One task's headroom from its evaluator ``metrics.json``: each reference's mean total
    deliveries, the paired gaps against the tuned rule, each other reference's share of the
    perfect-information gap (``share_of_gap``: the normalised score
    ``(mean - rule) / (perfect - rule)`` with its joint-resample CI), and whether the task
    passes the criterion (ceiling >= ``HEADROOM_MIN`` above the tuned rule, CI of the
    difference excluding 0). References missing from ``metrics`` are left out."""
    from carshare_env.evaluation import stats

    pol = metrics["policies"]
    per_seed = {
        name: {r["seed"]: r["total_tasks"] for r in pol[name]["per_seed"]}
        for name in references
        if name in pol
    }
    seeds = sorted(per_seed[TUNED_RULE])
    base = [per_seed[TUNED_RULE][s] for s in seeds]
    row = {"scenario": metrics["scenario"], "seeds": seeds, "total_tasks": {}, "vs_tuned_rule": {}}
    for name, vals in per_seed.items():
        row["total_tasks"][name] = float(sum(vals[s] for s in seeds) / len(seeds))
        if name != TUNED_RULE:
            row["vs_tuned_rule"][name] = paired_gap(base, [vals[s] for s in seeds])
    gap = row["vs_tuned_rule"][CEILING]
    row["passes"] = bool(gap["rel"] >= HEADROOM_MIN and gap["diff_ci95"][0] > 0)
    row["share_of_gap"] = {}
    for name in per_seed:
        if name not in (TUNED_RULE, CEILING):
            row["share_of_gap"][name] = stats.normalised_score(
                [per_seed[name][s] for s in seeds],
                base,
                [per_seed[CEILING][s] for s in seeds],
            )
    return row
