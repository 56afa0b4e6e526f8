"""Run policies over seeds on one scenario and aggregate the paper's metrics.

One episode = one (policy, seed) pair: the env is reset with the seed, so every policy sees
the same background traffic for a given seed (common random numbers: traffic draws come
from their own generator, independent of what the CAVs do, until their routes differ).
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import stats

from carshare_env.config import CarShareConfig, ConfigError, deep_merge
from carshare_env.envs.masks import with_mask
from carshare_env.envs.parallel import CarShareParallelEnv
from carshare_env.evaluation.policy import PolicyError, make_policy, policy_label
from carshare_env.evaluation.stats import SCHEMA_VERSION, add_statistics


@dataclass
class EpisodeResult:
    policy: str
    seed: int
    summary: dict  # Simulator.summary()
    timeseries: dict[str, list]  # time_s, phase, mean_aoi_s, tasks_completed
    tasks: dict[str, list]  # one row per completed task
    travel_times_s: list[float] = field(
        default_factory=list
    )  # pickup -> drop-off of the travel_time_cavs
    requests: dict[str, list] | None = None  # on demand: every request's fate (RequestBook.table())
    video: str | None = None  # the episode's video file (--video)
    disruptions: list[dict] = field(
        default_factory=list
    )  # what the seed drew (Simulator.disruptions_table())


def policy_assignment(cfg: CarShareConfig, policy: str) -> dict[str, str]:
    """Agent -> policy spec: ``evaluation.policy_map`` first, ``policy`` for the others."""
    agents = [f"cav_{i}" for i in range(cfg.fleet.n_cavs)]
    return {a: cfg.evaluation.policy_map.get(a, policy) for a in agents}


def with_policy_overrides(cfg: CarShareConfig, instances: dict[str, Any]) -> CarShareConfig:
    """``cfg`` with the env overrides the policies declare (an ``env_overrides`` attribute, a
    nested dict, e.g. ``{"sensing": {"full_information": True}}`` for the perfect-information
    reference), applied for that policy's episodes only. Policies of one episode (through the
    policy map) that declare different overrides are an error. The seed's draws are untouched."""
    declared = {spec: getattr(p, "env_overrides", None) or {} for spec, p in instances.items()}
    distinct = {repr(sorted(d.items())) for d in declared.values()}
    if len(distinct) > 1:
        raise PolicyError(f"policies of one episode declare different env overrides: {declared}")
    overrides = next(iter(declared.values()), {})
    if not overrides:
        return cfg
    return CarShareConfig.model_validate(deep_merge(cfg.model_dump(), overrides))


# Videos: at most VIDEO_MAX_FRAMES frames per episode (a frame after an env step, once a
# horizon / VIDEO_MAX_FRAMES of simulated time has passed since the last one), VIDEO_FPS.
VIDEO_MAX_FRAMES = 300
VIDEO_FPS = 10
# the β of the empty CAVs' drawn routes for policies that do not follow routing.beta
# (a policy may also say so itself with a ``route_beta`` attribute)
ROUTE_BETA = {"shortest_path": 0.0}


class _Episode:
    """One policy driving one env through an episode, step by step."""

    def __init__(
        self, cfg: CarShareConfig, policy: str, seed: int, render_mode: str | None = None
    ) -> None:
        assignment = policy_assignment(cfg, policy)
        self.instances = {spec: make_policy(spec) for spec in set(assignment.values())}
        cfg = with_policy_overrides(cfg, self.instances)
        env = CarShareParallelEnv(config=cfg, render_mode=render_mode)
        self.groups: dict[str, list[str]] = {}
        for agent, spec in assignment.items():
            self.groups.setdefault(spec, []).append(agent)
        self.env, self.cfg, self.policy, self.seed = env, cfg, policy, seed
        self.obs, self.infos = env.reset(seed=seed)
        for p in self.instances.values():
            if hasattr(p, "reset"):
                p.reset(seed)
        self.first = True
        if render_mode is not None:
            env.render_title = f"{policy_label(policy)}  ·  {cfg.name}  ·  seed {seed}"
            env.render_route_beta = np.array(
                [
                    _route_beta(self.instances[assignment[a]], assignment[a], cfg)
                    for a in env.possible_agents
                ]
            )

    def step(self) -> None:
        env = self.env
        obs = {
            a: with_mask(o, self.infos.get(a)) for a, o in self.obs.items()
        }  # wherever env.action_mask puts it
        actions = {}
        for spec, agents in self.groups.items():
            deciding = [a for a in agents if obs[a]["action_mask"][1:].any()]
            if not deciding:
                continue
            batch = {
                key: np.stack([obs[a][key] for a in deciding]) for key in obs[deciding[0]]
            }  # vector or graph
            acts, _ = self.instances[spec].predict(
                batch, None, np.full(len(deciding), self.first), True, env=env, agents=deciding
            )
            actions.update({a: int(x) for a, x in zip(deciding, np.asarray(acts).reshape(-1))})
        self.first = False
        self.obs, _, _, _, self.infos = env.step(actions)

    def result(self, video: str | None = None) -> EpisodeResult:
        cfg, sim = self.cfg, self.env.sim
        tasks = sim.task_log.table()
        tt_cavs = cfg.evaluation.travel_time_cavs
        sel = (
            np.ones(len(tasks["cav"]), bool) if tt_cavs is None else np.isin(tasks["cav"], tt_cavs)
        )
        travel = (tasks["dropoff_s"] - tasks["pickup_s"])[sel]
        m = sim.metrics.as_dict()
        return EpisodeResult(
            policy=policy_label(self.policy),
            seed=int(self.seed),
            summary=sim.summary(),
            timeseries={k: v.tolist() for k, v in m.items()},
            tasks={k: v.tolist() for k, v in tasks.items()},
            travel_times_s=travel.tolist(),
            requests={k: v.tolist() for k, v in sim.service.table().items()}
            if sim.service is not None
            else None,
            video=video,
            disruptions=sim.disruptions_table(),
        )


def _route_beta(instance: Any, spec: str, cfg: CarShareConfig) -> float:
    beta = getattr(instance, "route_beta", None)
    if beta is None:
        beta = ROUTE_BETA.get(policy_label(spec))
    return float(cfg.routing.beta if beta is None else beta)


class _FrameClock:
    """Frame times: one frame per ``gap`` [s] of simulated time at most."""

    def __init__(self, horizon_s: float, max_frames: int = VIDEO_MAX_FRAMES) -> None:
        self.gap = horizon_s / max(1, max_frames)
        self.next_t = self.gap

    def due(self, t: float) -> bool:
        if t < self.next_t - 1e-9:
            return False
        self.next_t = (np.floor(t / self.gap + 1e-9) + 1.0) * self.gap
        return True


def run_episode(
    cfg: CarShareConfig,
    policy: str,
    seed: int,
    plugins: Sequence[str] = (),
    video: str | None = None,
) -> EpisodeResult:
    """One episode of ``policy`` (for the CAVs the policy map leaves out) on ``seed``.

    ``video``: a file path without suffix; the episode's frames are written there (MP4, or
    GIF without an encoder), at most :data:`VIDEO_MAX_FRAMES` of them.
    """
    for module in plugins:  # worker processes import the policy plugins again
        __import__(module)
    ep = _Episode(cfg, policy, seed, render_mode="rgb_array" if video else None)
    if not video:
        while ep.env.agents:
            ep.step()
        return ep.result()
    from carshare_env.envs.render import VideoWriter

    writer = VideoWriter(video, fps=VIDEO_FPS)
    clock = _FrameClock(cfg.horizon_s)
    try:
        writer.append(ep.env.render())
        while ep.env.agents:
            ep.step()
            if clock.due(ep.env.sim.t) or not ep.env.agents:
                writer.append(ep.env.render())
    finally:
        path = writer.close()
        ep.env.close()
    return ep.result(str(path))


def run_side_by_side(
    cfg: CarShareConfig,
    policies: Sequence[str],
    seed: int,
    plugins: Sequence[str] = (),
    video: str = "side_by_side",
) -> str:
    """One video of two (or more) policies on the same seed, one panel each, in lockstep by
    simulated time: before each frame every env steps until its clock reaches the frame's
    time (so the panels are at most one env step apart). Returns the file written."""
    for module in plugins:
        __import__(module)
    from carshare_env.envs.render import VideoWriter

    eps = [_Episode(cfg, p, seed, render_mode="rgb_array") for p in policies]
    writer = VideoWriter(video, fps=VIDEO_FPS)
    gap = cfg.horizon_s / VIDEO_MAX_FRAMES
    t_frame = 0.0
    try:
        writer.append(np.hstack([ep.env.render() for ep in eps]))
        while any(ep.env.agents for ep in eps):
            t_frame += gap
            moved = False
            for ep in eps:
                while ep.env.agents and ep.env.sim.t < t_frame - 1e-9:
                    ep.step()
                    moved = True
            if moved:
                writer.append(np.hstack([ep.env.render() for ep in eps]))
    finally:
        path = writer.close()
        for ep in eps:
            ep.env.close()
    return str(path)


def _run_job(args: tuple) -> EpisodeResult:
    return run_episode(*args)


ENGINES = ("process", "ray")


def _check_engine(engine: str, address: str | None) -> None:
    if engine not in ENGINES:
        raise ConfigError(f"unknown engine '{engine}' (one of {', '.join(ENGINES)})")
    if address and engine != "ray":
        raise ConfigError(f"a Ray address ('{address}') needs engine 'ray' (--engine ray)")
    if engine == "ray":
        from carshare_env.evaluation.ray_engine import import_ray

        import_ray()  # RayUnavailableError (an ImportError) without the rllib extra


def check_policies(
    cfg: CarShareConfig,
    policies: Sequence[str],
    engine: str = "process",
    address: str | None = None,
) -> None:
    """What :func:`run_jobs` checks before any episode runs, in this process: the engine, one
    entry per policy name, and that every policy, and every one that ``evaluation.policy_map``
    assigns beside it, resolves (a registry name or a loadable checkpoint) and that the policies
    of one episode declare the same env overrides. Raises ConfigError / PolicyError."""
    _check_engine(engine, address)
    labels = [policy_label(p) for p in policies]
    dup = sorted({x for x in labels if labels.count(x) > 1})
    if dup:
        raise PolicyError(f"duplicate policy name(s) {dup}: each policy may appear once")
    made: dict[str, Any] = {}
    for p in policies:
        specs = set(policy_assignment(cfg, p).values())
        for spec in [p, *sorted(specs - {p})]:
            if spec not in made:
                made[spec] = make_policy(spec)
        with_policy_overrides(cfg, {spec: made[spec] for spec in specs})


def _map(
    fn: Callable,
    jobs: list,
    workers: int | None,
    engine: str,
    address: str | None,
    progress: Callable[[int, int], None] | None = None,
    on_result: Callable[[Any], None] | None = None,
) -> list:
    """``fn`` over ``jobs`` in order: in process, in a spawned process pool, or as Ray tasks
    (``on_result`` sees each result as it is collected)."""
    if not jobs:
        return []
    if engine == "ray":
        from carshare_env.evaluation.ray_engine import ray_map

        results = ray_map(
            fn, jobs, address=address, num_cpus=None if address else workers, progress=progress
        )
        for res in results if on_result else ():
            on_result(res)
        return results
    workers = min(len(jobs), workers or os.cpu_count() or 1)
    results = []
    if workers <= 1:
        for i, job in enumerate(jobs):
            results.append(fn(job))
            if on_result:
                on_result(results[-1])
            if progress:
                progress(i + 1, len(jobs))
        return results
    # spawn, not fork: a forked child of a process that has run torch (a checkpoint policy)
    # can deadlock in torch's thread pool
    with ProcessPoolExecutor(
        max_workers=workers, mp_context=multiprocessing.get_context("spawn")
    ) as pool:
        for i, res in enumerate(pool.map(fn, jobs)):
            results.append(res)
            if on_result:
                on_result(res)
            if progress:
                progress(i + 1, len(jobs))
    return results


def run_jobs(
    cfg: CarShareConfig,
    policies: Sequence[str],
    seeds: Sequence[int],
    workers: int | None = None,
    plugins: Sequence[str] = (),
    progress: Callable[[int, int], None] | None = None,
    videos: dict[tuple[str, int], str] | None = None,
    engine: str = "process",
    address: str | None = None,
    finished: dict[tuple[str, int], EpisodeResult] | None = None,
    on_result: Callable[[EpisodeResult], None] | None = None,
) -> list[EpisodeResult]:
    """Every (policy, seed) pair, in parallel worker processes (``workers=1``: in process).

    ``finished`` maps (policy spec, seed) to results already at hand (a resumed run): those
    pairs do not run again. ``on_result`` sees each new result as it is collected.

    ``videos`` maps (policy spec, seed) to a video path (without suffix) for the episodes to record.
    ``engine="ray"`` runs every pair as a Ray task instead (a local Ray on ``workers`` CPUs, by
    default all cores, or the cluster at ``address``); the results are the same.
    """
    check_policies(cfg, policies, engine, address)  # fail early, in this process
    videos, finished = videos or {}, finished or {}
    pairs = [(p, s) for p in policies for s in seeds]
    jobs = [
        (cfg, p, s, tuple(plugins), videos.get((p, s))) for p, s in pairs if (p, s) not in finished
    ]
    new = iter(_map(_run_job, jobs, workers, engine, address, progress, on_result))
    return [finished[pair] if pair in finished else next(new) for pair in pairs]


def _run_side_by_side_job(args: tuple) -> str:
    return run_side_by_side(*args)


def run_side_by_side_jobs(
    cfg: CarShareConfig,
    policies: Sequence[str],
    videos: dict[int, str],
    workers: int | None = None,
    plugins: Sequence[str] = (),
    engine: str = "process",
    address: str | None = None,
) -> list[str]:
    """:func:`run_side_by_side` for each seed of ``videos`` (seed -> path without suffix)."""
    _check_engine(engine, address)
    jobs = [(cfg, tuple(policies), s, tuple(plugins), stem) for s, stem in videos.items()]
    if not jobs:
        return []
    return _map(_run_side_by_side_job, jobs, workers, engine, address)


# ---------------------------------------------------------------------- aggregation


def mean_ci95(values: Sequence[float]) -> dict[str, Any]:
    """Mean and the 95 % t-interval over seeds (``[None, None]``, no interval, with one value)."""
    x = np.asarray([v for v in values if v is not None and np.isfinite(v)], dtype=np.float64)
    if len(x) == 0:
        return {"mean": None, "ci95": [None, None]}
    mean = float(x.mean())
    if len(x) == 1:
        return {"mean": mean, "ci95": [None, None]}
    if np.allclose(x, mean):
        return {"mean": mean, "ci95": [mean, mean]}
    half = float(stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / np.sqrt(len(x)))
    return {"mean": mean, "ci95": [mean - half, mean + half]}


PHASE_METRICS = (
    ("throughput_tasks_per_min", "tasks_per_min"),
    ("peak_mean_aoi_s", "peak_mean_aoi_s"),
    ("mean_aoi_s", "mean_aoi_s"),
)
SERVICE_KEYS = (
    "requests",
    "served",
    "dropped",
    "waiting",
    "pickup_wait_mean_s",
    "pickup_wait_p95_s",
    "in_vehicle_mean_s",
    "in_vehicle_p95_s",
)


def aggregate(
    cfg: CarShareConfig,
    scenario: str,
    seeds: Sequence[int],
    results: Sequence[EpisodeResult],
    baseline: str | None = None,
    references: tuple[str, str] | None = None,
) -> dict:
    """The ``metrics.json`` document (see ``metrics.schema.json``), with the paired statistics
    against ``baseline`` (default: the first policy of ``results``) and the normalised score
    between ``references`` (default: the tuned rule and the perfect-information rule)."""
    phase_rows = []
    starts = [p.start_s for p in cfg.traffic.phases] + [cfg.horizon_s]
    for i, p in enumerate(cfg.traffic.phases):
        if starts[i] < cfg.horizon_s:
            phase_rows.append(
                {
                    "name": p.name,
                    "start_s": float(starts[i]),
                    "end_s": float(min(starts[i + 1], cfg.horizon_s)),
                }
            )
    out: dict[str, Any] = {
        "schema_version": SCHEMA_VERSION,
        "scenario": scenario,
        "seeds": [int(s) for s in seeds],
        "phases": phase_rows,
        "policies": {},
    }
    by_policy: dict[str, list[EpisodeResult]] = {}
    for r in results:
        by_policy.setdefault(r.policy, []).append(r)
    for name, runs in by_policy.items():
        runs = sorted(runs, key=lambda r: r.seed)
        entry: dict[str, Any] = {"phases": {}}
        for ph in phase_rows:
            pname = ph["name"]
            entry["phases"][pname] = {
                key: mean_ci95(
                    [r.summary["phases"].get(pname, {}).get(src, float("nan")) for r in runs]
                )
                for key, src in PHASE_METRICS
            }
        entry["total_tasks"] = mean_ci95([r.summary["total_tasks"] for r in runs])
        task_times = [
            np.mean(np.subtract(r.tasks["dropoff_s"], r.tasks["start_s"]))
            if r.tasks["cav"]
            else np.nan
            for r in runs
        ]
        entry["mean_task_time_s"] = mean_ci95(task_times)
        entry["mean_travel_time_s"] = mean_ci95(
            [np.mean(r.travel_times_s) if r.travel_times_s else np.nan for r in runs]
        )
        entry["empty_km"] = mean_ci95([r.summary["empty_km"] for r in runs])
        if "service" in runs[0].summary:
            entry["service"] = {
                k: mean_ci95([r.summary["service"][k] for r in runs]) for k in SERVICE_KEYS
            }
        entry["per_seed"] = []
        for i, r in enumerate(runs):
            row = {"seed": r.seed, "total_tasks": int(r.summary["total_tasks"]), "phases": {}}
            for ph in phase_rows:
                src = r.summary["phases"].get(ph["name"], {})
                row["phases"][ph["name"]] = {key: _plain(src.get(s)) for key, s in PHASE_METRICS}
            row["mean_travel_time_s"] = (
                _plain(np.mean(r.travel_times_s)) if r.travel_times_s else None
            )
            row["mean_task_time_s"] = _plain(task_times[i])
            row["empty_km"] = _plain(r.summary["empty_km"])
            if "service" in r.summary:
                row["service"] = {k: _plain(r.summary["service"][k]) for k in SERVICE_KEYS}
            entry["per_seed"].append(row)
        out["policies"][name] = entry
    return add_statistics(out, baseline, *(references or ()))


def _plain(x: Any) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if np.isfinite(x) else None
