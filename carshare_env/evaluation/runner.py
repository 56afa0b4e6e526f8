"""Run policies over seeds on one scenario and aggregate the paper's metrics.

One episode = one (policy, seed) pair: the env is reset with the seed, so every policy sees
the same background traffic for a given seed (common random numbers: traffic draws come
from their own generator, independent of what the CAVs do, until their routes differ).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import stats

from carshare_env.config import CarShareConfig
from carshare_env.envs.parallel import CarShareParallelEnv
from carshare_env.evaluation.policy import PolicyError, make_policy, policy_label


@dataclass
class EpisodeResult:
    policy: str
    seed: int
    summary: dict  # Simulator.summary()
    timeseries: dict[str, list]  # time_s, phase, mean_aoi_s, tasks_completed
    tasks: dict[str, list]  # one row per completed task
    travel_times_s: list[float] = field(default_factory=list)  # pickup -> drop-off of the travel_time_cavs
    requests: dict[str, list] | None = None  # on demand: every request's fate (RequestBook.table())


def policy_assignment(cfg: CarShareConfig, policy: str) -> dict[str, str]:
    """Agent -> policy spec: ``evaluation.policy_map`` first, ``policy`` for the others."""
    agents = [f"cav_{i}" for i in range(cfg.fleet.n_cavs)]
    return {a: cfg.evaluation.policy_map.get(a, policy) for a in agents}


def run_episode(cfg: CarShareConfig, policy: str, seed: int, plugins: Sequence[str] = ()) -> EpisodeResult:
    """One episode of ``policy`` (for the CAVs the policy map leaves out) on ``seed``."""
    for module in plugins:  # worker processes import the policy plugins again
        __import__(module)
    env = CarShareParallelEnv(config=cfg)
    assignment = policy_assignment(cfg, policy)
    instances = {spec: make_policy(spec) for spec in set(assignment.values())}
    groups: dict[str, list[str]] = {}
    for agent, spec in assignment.items():
        groups.setdefault(spec, []).append(agent)
    obs, _ = env.reset(seed=seed)
    for p in instances.values():
        if hasattr(p, "reset"):
            p.reset(seed)
    first = True
    while env.agents:
        actions = {}
        for spec, agents in groups.items():
            deciding = [a for a in agents if obs[a]["action_mask"][1:].any()]
            if not deciding:
                continue
            batch = {
                "observation": np.stack([obs[a]["observation"] for a in deciding]),
                "action_mask": np.stack([obs[a]["action_mask"] for a in deciding]),
            }
            acts, _ = instances[spec].predict(
                batch, None, np.full(len(deciding), first), True, env=env, agents=deciding
            )
            actions.update({a: int(x) for a, x in zip(deciding, np.asarray(acts).reshape(-1))})
        first = False
        obs, _, _, _, _ = env.step(actions)
    sim = env.sim
    tasks = sim.task_log.table()
    tt_cavs = cfg.evaluation.travel_time_cavs
    sel = np.ones(len(tasks["cav"]), bool) if tt_cavs is None else np.isin(tasks["cav"], tt_cavs)
    travel = (tasks["dropoff_s"] - tasks["pickup_s"])[sel]
    m = sim.metrics.as_dict()
    return EpisodeResult(
        policy=policy_label(policy), seed=int(seed), summary=sim.summary(),
        timeseries={k: v.tolist() for k, v in m.items()},
        tasks={k: v.tolist() for k, v in tasks.items()},
        travel_times_s=travel.tolist(),
        requests={k: v.tolist() for k, v in sim.service.book.table().items()} if sim.service is not None else None,
    )


def _run_job(args: tuple) -> EpisodeResult:
    return run_episode(*args)


def run_jobs(
    cfg: CarShareConfig, policies: Sequence[str], seeds: Sequence[int], workers: int | None = None,
    plugins: Sequence[str] = (), progress: Callable[[int, int], None] | None = None,
) -> list[EpisodeResult]:
    """Every (policy, seed) pair, in parallel worker processes (``workers=1``: in process)."""
    labels = [policy_label(p) for p in policies]
    dup = sorted({x for x in labels if labels.count(x) > 1})
    if dup:
        raise PolicyError(f"duplicate policy name(s) {dup}: each policy may appear once")
    for p in policies:  # fail early, in this process, on unknown names
        make_policy(p)
    jobs = [(cfg, p, s, tuple(plugins)) for p in policies for s in seeds]
    workers = min(len(jobs), workers or os.cpu_count() or 1)
    results: list[EpisodeResult] = []
    if workers <= 1:
        for i, job in enumerate(jobs):
            results.append(_run_job(job))
            if progress:
                progress(i + 1, len(jobs))
        return results
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for i, res in enumerate(pool.map(_run_job, jobs)):
            results.append(res)
            if progress:
                progress(i + 1, len(jobs))
    return results


# ---------------------------------------------------------------------- aggregation


def mean_ci95(values: Sequence[float]) -> dict[str, Any]:
    """Mean and the 95 % t-interval over seeds (``[mean, mean]`` with one value)."""
    x = np.asarray([v for v in values if v is not None and np.isfinite(v)], dtype=np.float64)
    if len(x) == 0:
        return {"mean": None, "ci95": [None, None]}
    mean = float(x.mean())
    if len(x) == 1 or np.allclose(x, mean):
        return {"mean": mean, "ci95": [mean, mean]}
    half = float(stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / np.sqrt(len(x)))
    return {"mean": mean, "ci95": [mean - half, mean + half]}


PHASE_METRICS = (("throughput_tasks_per_min", "tasks_per_min"), ("peak_mean_aoi_s", "peak_mean_aoi_s"),
                 ("mean_aoi_s", "mean_aoi_s"))
SERVICE_KEYS = ("requests", "served", "dropped", "waiting", "pickup_wait_mean_s", "pickup_wait_p95_s",
                "in_vehicle_mean_s", "in_vehicle_p95_s")


def aggregate(cfg: CarShareConfig, scenario: str, seeds: Sequence[int], results: Sequence[EpisodeResult]) -> dict:
    """The ``metrics.json`` document (see ``metrics.schema.json``)."""
    phase_rows = []
    starts = [p.start_s for p in cfg.traffic.phases] + [cfg.horizon_s]
    for i, p in enumerate(cfg.traffic.phases):
        if starts[i] < cfg.horizon_s:
            phase_rows.append({"name": p.name, "start_s": float(starts[i]), "end_s": float(min(starts[i + 1], cfg.horizon_s))})
    out: dict[str, Any] = {"scenario": scenario, "seeds": [int(s) for s in seeds], "phases": phase_rows, "policies": {}}
    by_policy: dict[str, list[EpisodeResult]] = {}
    for r in results:
        by_policy.setdefault(r.policy, []).append(r)
    for name, runs in by_policy.items():
        runs = sorted(runs, key=lambda r: r.seed)
        entry: dict[str, Any] = {"phases": {}}
        for ph in phase_rows:
            pname = ph["name"]
            entry["phases"][pname] = {
                key: mean_ci95([r.summary["phases"].get(pname, {}).get(src, float("nan")) for r in runs])
                for key, src in PHASE_METRICS
            }
        entry["total_tasks"] = mean_ci95([r.summary["total_tasks"] for r in runs])
        task_times = [np.mean(np.subtract(r.tasks["dropoff_s"], r.tasks["start_s"])) if r.tasks["cav"] else np.nan
                      for r in runs]
        entry["mean_task_time_s"] = mean_ci95(task_times)
        entry["mean_travel_time_s"] = mean_ci95([np.mean(r.travel_times_s) if r.travel_times_s else np.nan for r in runs])
        entry["empty_km"] = mean_ci95([r.summary["empty_km"] for r in runs])
        if "service" in runs[0].summary:
            entry["service"] = {k: mean_ci95([r.summary["service"][k] for r in runs]) for k in SERVICE_KEYS}
        entry["per_seed"] = []
        for r in runs:
            row = {"seed": r.seed, "total_tasks": int(r.summary["total_tasks"]), "phases": {}}
            for ph in phase_rows:
                src = r.summary["phases"].get(ph["name"], {})
                row["phases"][ph["name"]] = {key: _plain(src.get(s)) for key, s in PHASE_METRICS}
            row["mean_travel_time_s"] = _plain(np.mean(r.travel_times_s)) if r.travel_times_s else None
            if "service" in r.summary:
                row["service"] = {k: _plain(r.summary["service"][k]) for k in SERVICE_KEYS}
            entry["per_seed"].append(row)
        out["policies"][name] = entry
    return out


def _plain(x: Any) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if np.isfinite(x) else None
