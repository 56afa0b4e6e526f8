"""Benchmark suites: named, versioned lists of task scenarios.

A task is a shipped scenario with a ``task:`` section (:class:`carshare_env.config.TaskConfig`):
its registry id, version, the three disjoint seed ranges (train / validation / test) and the
beta tuned for ``aoi_shortest_path`` on train seeds. A suite is a tuple of such scenario names.
"""

from __future__ import annotations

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


def register_tasks() -> None:
    """Register every shipped task id (e.g. ``carshare_env/Campus-Incidents-v0``) in Gymnasium's
    registry (the single-agent view) and PettingZoo's (parallel and AEC), idempotently; each id
    makes its scenario: ``pettingzoo.make("parallel", task_id)`` is ``parallel_env(scenario)``."""
    import gymnasium

    TASKS.update(task_scenarios())
    try:
        import pettingzoo
    except ImportError:  # pragma: no cover - pettingzoo is a core dependency
        pettingzoo = None
    reg = getattr(pettingzoo, "register", None)
    for task_id, name in TASKS.items():
        if task_id not in gymnasium.registry:
            gymnasium.register(
                id=task_id,
                entry_point="carshare_env.envs.single_agent:CarShareSingleAgentEnv",
                kwargs={"scenario": name},
            )
        if reg is None:  # pettingzoo < 1.27 has no registry
            continue
        if task_id not in pettingzoo.parallel_registry:
            reg(
                "parallel",
                task_id,
                entry_point="carshare_env:parallel_env",
                kwargs={"scenario": name},
            )
        if task_id not in pettingzoo.aec_registry:
            reg("aec", task_id, entry_point="carshare_env:env", kwargs={"scenario": name})


# ---------------------------------------------------------------------- headroom

# the reference rows of the headroom table, in order (registry names of carshare_baselines)
REFERENCES = (
    "random",
    "shortest_path",
    "aoi_shortest_path",
    "perfect_info_aoi_shortest_path",
    "oracle_shortest_path",
    "aoi_patrol",
)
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
    deliveries, the paired gaps against the tuned rule, and whether the task passes the
    criterion (ceiling >= ``HEADROOM_MIN`` above the tuned rule, CI of the difference
    excluding 0)."""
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
    return row
