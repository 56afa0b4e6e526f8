"""Benchmark suites: named, versioned lists of task scenarios.

A task is a shipped scenario with a ``task:`` section (:class:`carshare_env.config.TaskConfig`):
its registry id, version, the three disjoint seed ranges (train / validation / test) and the
beta tuned for ``aoi_shortest_path`` on train seeds. A suite is a tuple of such scenario names.
"""

from __future__ import annotations

from carshare_env.config import CarShareConfig, ConfigError, load_config

# suite name -> task scenario names (each a shipped scenario with a `task:` section)
SUITES: dict[str, tuple[str, ...]] = {
    # the tasks whose headroom was confirmed on test seeds (README, "The benchmark"), then the
    # held-out map (the large city is configs/benchmark/large_city_incidents.yaml, run by path)
    "carshare-v0": ("campus_incidents", "grid_incidents", "city_incidents", "campus_on_demand_incidents",
                    "city_incidents_heldout"),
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
            gymnasium.register(id=task_id, entry_point="carshare_env.envs.single_agent:CarShareSingleAgentEnv",
                               kwargs={"scenario": name})
        if reg is None:  # pettingzoo < 1.27 has no registry
            continue
        if task_id not in pettingzoo.parallel_registry:
            reg("parallel", task_id, entry_point="carshare_env:parallel_env", kwargs={"scenario": name})
        if task_id not in pettingzoo.aec_registry:
            reg("aec", task_id, entry_point="carshare_env:env", kwargs={"scenario": name})


# ---------------------------------------------------------------------- headroom

# the reference rows of the headroom table, in order (registry names of carshare_baselines)
REFERENCES = ("random", "shortest_path", "aoi_shortest_path", "perfect_info_aoi_shortest_path",
              "oracle_shortest_path", "aoi_patrol")
TUNED_RULE = "aoi_shortest_path"  # normalised score 0
CEILING = "perfect_info_aoi_shortest_path"  # normalised score 1
HEADROOM_MIN = 0.08  # a task needs the ceiling >= 8 % above the tuned rule in total deliveries, CI excluding 0


def paired_gap(base, other, n_resamples: int = 10_000, seed: int = 0) -> dict:
    """Paired comparison of ``other`` against ``base`` over the same seeds (one value each).

    ``diff``: mean of ``other - base`` with its 95 % bootstrap CI; ``rel``: the relative change
    ``mean(other) / mean(base) - 1`` with its CI (the seeds resampled jointly). BCa intervals,
    10k resamples, generator seed ``seed`` (so the same inputs give the same numbers); equal
    differences on every seed give the point value as the interval. (The statistics module of
    the evaluator replaces this at merge.)
    """
    import numpy as np
    from scipy import stats

    a, b = np.asarray(base, np.float64), np.asarray(other, np.float64)
    if a.shape != b.shape or a.ndim != 1 or len(a) < 2:
        raise ValueError(f"paired_gap needs two equal-length series of >= 2 seeds, got {a.shape} and {b.shape}")
    d = b - a
    out = {"n": len(a), "method": "BCa bootstrap, 10k resamples" if n_resamples == 10_000 else
           f"BCa bootstrap, {n_resamples} resamples", "seed": seed,
           "base_mean": float(a.mean()), "other_mean": float(b.mean()), "diff": float(d.mean()),
           "rel": float(b.mean() / a.mean() - 1.0) if a.mean() else float("nan")}
    if np.all(d == d[0]):
        out["diff_ci95"] = [float(d[0])] * 2
        out["rel_ci95"] = [out["rel"]] * 2
        out["note"] = "the same difference on every seed: the interval is the point value"
        return out
    rng = np.random.default_rng(seed)
    ci = stats.bootstrap((d,), np.mean, n_resamples=n_resamples, method="BCa", random_state=rng).confidence_interval
    out["diff_ci95"] = [float(ci.low), float(ci.high)]
    rel = stats.bootstrap((a, b), lambda x, y: np.mean(y) / np.mean(x) - 1.0, paired=True, vectorized=False,
                          n_resamples=n_resamples, method="BCa", random_state=np.random.default_rng(seed))
    out["rel_ci95"] = [float(rel.confidence_interval.low), float(rel.confidence_interval.high)]
    return out


def headroom_row(metrics: dict, references=REFERENCES) -> dict:
    """One task's headroom from its evaluator ``metrics.json``: each reference's mean total
    deliveries, the paired gaps against the tuned rule, and whether the task passes the
    criterion (ceiling >= ``HEADROOM_MIN`` above the tuned rule, CI of the difference excluding 0)."""
    pol = metrics["policies"]
    per_seed = {name: {r["seed"]: r["total_tasks"] for r in pol[name]["per_seed"]} for name in references if name in pol}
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
