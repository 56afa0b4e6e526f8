r"""The evaluator's command line (``evaluate.py`` and the ``carshare-evaluate`` script).

    python evaluate.py --scenario paper_campus --policies aoi_shortest_path,shortest_path \
        --seeds 5 --seed-offset 0 --out runs/eval_paper
    python evaluate.py --scenario paper_campus --policies aoi_shortest_path \
        --sweep routing.beta=0,0.01,0.02,0.05,0.1,0.2 --out runs/sweep_beta
    python evaluate.py --suite carshare-v0 --policies random,shortest_path --out runs/suite \
        [--quick] [--resume]
    python evaluate.py --scenario paper_campus --policies aoi_shortest_path,shortest_path \
        --seeds 1 --video 1 --side-by-side --out runs/video     # MP4s in runs/video/videos/
    python evaluate.py --engine ray [--address HOST:PORT | ray://HOST:PORT] ...
        # (policy, seed) jobs as Ray tasks
    python evaluate.py --scenario campus_incidents --tune routing.beta=0,0.01,0.02,0.05,0.1 \
        --out runs/tune
        # aoi_shortest_path on >= 20 TRAIN seeds of the task; most deliveries, ties: lower peak AoI
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import yaml

from carshare_env.config import (
    ConfigError,
    SeedRange,
    check_seed,
    deep_merge,
    load_config,
    parse_set,
)
from carshare_env.evaluation.outputs import plot_sweep, side_by_side_stem, video_stem, write_all
from carshare_env.evaluation.policy import PolicyError, load_plugins, policy_label, policy_names
from carshare_env.evaluation.run_folder import EpisodeStore, add_out_arguments, prepare_out_dir
from carshare_env.evaluation.runner import EpisodeResult, aggregate, run_jobs, run_side_by_side_jobs
from carshare_env.evaluation.suite import add_suite_arguments, suite_main

DEFAULT_PLUGINS = ("carshare_baselines", "carshare_agents")
MIN_TUNE_SEEDS = 20  # the benchmark's rule: beta is tuned on at least this many train seeds
DEFAULT_TRAIN_START = 1000  # train seeds of a scenario without a task section (TaskSeeds' default)


def _progress(done: int, total: int) -> None:
    """Episodes done, on stderr: a bar redrawn in place on a terminal, one line per episode
    when stderr is a pipe or a file (so a log shows progress as it happens)."""
    stream = sys.stderr
    if getattr(stream, "isatty", lambda: False)():
        bar = "#" * int(30 * done / total)
        print(
            f"\r[{bar:<30}] {done}/{total} episodes",
            end="\n" if done == total else "",
            file=stream,
            flush=True,
        )
    else:
        print(f"carshare-evaluate: {done}/{total} episodes done", file=stream, flush=True)


def _policy_map(arg: str | None) -> dict[str, str]:
    if not arg:
        return {}
    out = {}
    for item in arg.split(","):
        if "=" not in item:
            raise ConfigError(f"--policy-map expects cav_i=NAME[,cav_j=NAME], got '{item}'")
        agent, name = item.split("=", 1)
        out[agent.strip()] = name.strip()
    return out


def check_baseline(policies: Sequence[str], baseline: str | None) -> str | None:
    """The baseline's label in outputs (None: the first policy); an error if it is not evaluated."""
    if baseline is None:
        return None
    labels = [policy_label(p) for p in policies]
    if baseline in labels:
        return baseline
    if policy_label(baseline) in labels:
        return policy_label(baseline)
    raise ConfigError(f"--baseline {baseline!r} is not one of the evaluated policies {labels}")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="carshare-evaluate", description="Evaluate routing policies over seeds."
    )
    ap.add_argument("--scenario", default="paper_campus", help="shipped scenario name or YAML path")
    ap.add_argument(
        "--policies",
        default="aoi_shortest_path,shortest_path",
        help="comma-separated registry names or checkpoint paths",
    )
    ap.add_argument("--seeds", type=int, default=5, help="number of seeds")
    ap.add_argument("--seed-offset", type=int, default=0, help="first seed")
    add_out_arguments(ap, default="runs/eval")
    ap.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="override a config field"
    )
    ap.add_argument(
        "--policy-map", default=None, help="cav_0=NAME,... (overrides evaluation.policy_map)"
    )
    ap.add_argument(
        "--sweep", default=None, metavar="KEY=V1,V2,...", help="evaluate once per value of a field"
    )
    ap.add_argument(
        "--tune",
        default=None,
        metavar="KEY=V1,V2,...",
        help="tune a field of aoi_shortest_path (or of the one policy of --policies) on train"
        " seeds: most total deliveries, ties broken by lower peak mean AoI; writes <out>/tune.json",
    )
    ap.add_argument(
        "--tune-seeds",
        type=int,
        default=MIN_TUNE_SEEDS,
        help=f"train seeds of --tune (at least {MIN_TUNE_SEEDS}), from the task's train range"
        " (seeds 1000+ for a scenario without a task section)",
    )
    ap.add_argument(
        "--workers",
        type=int,
        default=None,
        help="worker processes, or the CPUs of a local Ray with --engine ray (default: all cores)",
    )
    ap.add_argument(
        "--engine",
        choices=("process", "ray"),
        default="process",
        help="process: a local process pool; ray: one Ray task per (policy, seed) (the rllib"
        " extra)",
    )
    ap.add_argument(
        "--address",
        default=None,
        metavar="ADDR",
        help="with --engine ray: a running Ray cluster (HOST:PORT or ray://HOST:PORT); default: a"
        " local Ray",
    )
    ap.add_argument(
        "--baseline",
        default=None,
        metavar="NAME",
        help="the policy the others are compared with, seed by seed (default: the first policy)",
    )
    ap.add_argument("--no-plots", action="store_true", help="skip the figures")
    ap.add_argument(
        "--list-policies", action="store_true", help="print the registered policies and exit"
    )
    ap.add_argument(
        "--video",
        type=int,
        default=0,
        metavar="N",
        help="record the first N seeds of each policy to <out>/videos/ (MP4; GIF without ffmpeg)",
    )
    ap.add_argument(
        "--side-by-side",
        action="store_true",
        help="with --video N and exactly two policies: also one two-panel video per seed",
    )
    add_suite_arguments(ap)
    return ap


def evaluate(
    scenario: str,
    policies: Sequence[str],
    seeds: Sequence[int],
    out: Path,
    overrides: dict | None = None,
    workers: int | None = None,
    plots: bool = True,
    argv: Sequence[str] | None = None,
    plugins: Sequence[str] = DEFAULT_PLUGINS,
    progress=_progress,
    video: int = 0,
    side_by_side: bool = False,
    engine: str = "process",
    address: str | None = None,
    baseline: str | None = None,
    resume: bool = False,
) -> dict:
    """Run and write one evaluation; returns the metrics.json document.

    ``video``: record the first ``video`` seeds of each policy to
    ``<out>/videos/<policy>_seed<k>.mp4``;
    ``side_by_side`` (exactly two policies): also ``<out>/videos/side_by_side_seed<k>.mp4``.
    ``engine``: ``"process"`` (a local process pool) or ``"ray"`` (Ray tasks, locally or on the
    cluster at ``address``), with the same outputs. ``baseline``: the policy (name or checkpoint
    path, as given) the others are paired with (default: the first).
    ``resume``: episodes already finished in ``<out>/episodes/`` (each is saved there as it
    ends) are read instead of run again; the folder must have been started with the same config.
    """
    policies, seeds = list(policies), list(seeds)
    if not policies:
        raise ConfigError("no policy to evaluate (--policies names none)")
    if not seeds:
        raise ConfigError("no seed to evaluate (--seeds must be >= 1)")
    for s in seeds:
        try:
            check_seed(s, "a seed")
        except ValueError as exc:
            raise ConfigError(f"{exc} (--seeds / --seed-offset)") from None
    baseline_label = check_baseline(policies, baseline)
    if video < 0:
        raise ConfigError(f"--video expects a number of seeds >= 0, got {video}")
    if side_by_side and (video <= 0 or len(policies) != 2):
        raise ConfigError(
            f"--side-by-side needs --video N (N >= 1) and exactly two policies, got --video {video}"
            f" and {len(policies)} policies"
        )
    cfg = load_config(scenario, overrides)
    plugins = _importable(plugins)
    out = Path(out)
    recorded = list(seeds)[:video]
    videos = {(p, s): str(video_stem(out, p, s)) for p in policies for s in recorded}
    store = EpisodeStore(out, cfg)
    store.start(resume)
    finished = {}
    if resume:
        for p in policies:
            for s in seeds:
                if (p, s) in videos:
                    continue  # a recorded episode runs again for its video
                data = store.load(policy_label(p), s)
                if data is not None:
                    finished[(p, s)] = EpisodeResult(**data)
    results = run_jobs(
        cfg,
        policies,
        seeds,
        workers=workers,
        plugins=plugins,
        progress=progress,
        videos=videos,
        engine=engine,
        address=address,
        finished=finished,
        on_result=store.save,
    )
    if side_by_side:
        run_side_by_side_jobs(
            cfg,
            policies,
            {s: str(side_by_side_stem(out, s)) for s in recorded},
            workers,
            plugins,
            engine=engine,
            address=address,
        )
    metrics = aggregate(cfg, Path(str(scenario)).stem, seeds, results, baseline=baseline_label)
    write_all(out, cfg, metrics, results, argv=argv, plots=plots)
    return metrics


def tune(
    scenario: str,
    key: str,
    values: Sequence,
    n_seeds: int = MIN_TUNE_SEEDS,
    policy: str = "aoi_shortest_path",
    overrides: dict | None = None,
    workers: int | None = None,
    plugins: Sequence[str] = DEFAULT_PLUGINS,
    progress=_progress,
) -> dict:
    """Evaluate ``policy`` once per value of ``key`` on the first ``n_seeds`` train seeds and
    choose the value with the most mean total deliveries; ties (equal means) go to the lower
    mean peak spatial mean AoI (the largest per-phase peak of an episode), then to the earlier
    value. Only the task's train range is drawn (``task.seeds.train``; 1000+ without a task)."""
    if not values:
        raise ConfigError(f"--tune {key}: no values")
    overrides = dict(overrides or {})
    base = load_config(scenario, overrides)
    train = (
        base.task.seeds.train
        if base.task is not None
        else SeedRange(start=DEFAULT_TRAIN_START, stop=2**31)
    )
    seeds = list(train.seeds(n_seeds))
    if (
        base.task is not None and key == "routing.beta"
    ):  # the task pins its tuned beta; free it while tuning
        overrides = deep_merge(overrides, {"task": {"tuned_beta": None}})
    plugins = _importable(plugins)
    rows = []
    for v in values:
        cfg = load_config(scenario, deep_merge(overrides, parse_set([f"{key}={v}"])))
        results = run_jobs(
            cfg, [policy], seeds, workers=workers, plugins=plugins, progress=progress
        )
        totals = [float(r.summary["total_tasks"]) for r in results]
        peaks = [
            max((ph["peak_mean_aoi_s"] for ph in r.summary["phases"].values()), default=0.0)
            for r in results
        ]
        rows.append(
            {
                "value": v,
                "total_tasks": float(np.mean(totals)),
                "peak_mean_aoi_s": float(np.mean(peaks)),
                "per_seed_total_tasks": totals,
            }
        )
    best = min(
        range(len(rows)),
        key=lambda i: (-round(rows[i]["total_tasks"], 9), round(rows[i]["peak_mean_aoi_s"], 9), i),
    )
    return {
        "key": key,
        "policy": policy,
        "seed_range": "train",
        "seeds": seeds,
        "values": list(values),
        "objective": "max mean total_tasks, ties: min mean peak spatial mean AoI [s]",
        "results": rows,
        "chosen": rows[best]["value"],
    }


def _importable(plugins: Sequence[str]) -> tuple[str, ...]:
    ok = []
    for name in plugins:
        try:
            __import__(name)
            ok.append(name)
        except ImportError:
            continue
    return tuple(ok)


def _check_args(args: argparse.Namespace) -> None:
    """Flag values that argparse's types let through; ConfigError names the flag."""
    if args.seeds < 1:
        raise ConfigError(f"--seeds must be >= 1 (the number of seeds), got {args.seeds}")
    if args.seed_offset < 0:
        raise ConfigError(
            f"--seed-offset must be >= 0 (seeds are non-negative), got {args.seed_offset}"
        )
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {args.workers}")
    if not [p for p in args.policies.split(",") if p.strip()]:
        raise ConfigError(
            f"--policies names no policy (got {args.policies!r}); e.g. --policies aoi_shortest_path"
        )


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    full_argv = ["carshare-evaluate", *(argv if argv is not None else sys.argv[1:])]
    load_plugins()
    _importable(DEFAULT_PLUGINS)
    if args.list_policies:
        print("\n".join(policy_names()))
        return 0
    if args.suite:
        return suite_main(args, full_argv, _importable(DEFAULT_PLUGINS))
    if args.quick or args.policies_file or args.references:
        print(
            "carshare-evaluate: error: --quick, --policies-file and --references need --suite",
            file=sys.stderr,
        )
        return 2
    try:
        _check_args(args)
        overrides = parse_set(args.set)
        pmap = _policy_map(args.policy_map)
        if pmap:
            overrides = deep_merge(overrides, {"evaluation": {"policy_map": pmap}})
        policies = [p.strip() for p in args.policies.split(",") if p.strip()]
        seeds = list(range(args.seed_offset, args.seed_offset + args.seeds))
        load_config(
            args.scenario, overrides
        )  # a bad scenario or --set fails before the folder is touched
        if args.tune:
            key, _, raw = args.tune.partition("=")
            values = [yaml.safe_load(v) for v in raw.split(",") if v.strip()]
            if not key or not values:
                raise ConfigError(f"--tune expects dotted.key=v1,v2,..., got '{args.tune}'")
            if args.tune_seeds < MIN_TUNE_SEEDS:
                raise ConfigError(
                    f"--tune-seeds must be at least {MIN_TUNE_SEEDS}, got {args.tune_seeds}"
                )
            given = "--policies" in full_argv or any(a.startswith("--policies=") for a in full_argv)
            if given and len(policies) != 1:
                raise ConfigError(f"--tune tunes one policy, got --policies {args.policies}")
            out = prepare_out_dir(args.out, overwrite=args.overwrite, resume=args.resume)
            doc = tune(
                args.scenario,
                key,
                values,
                args.tune_seeds,
                policies[0] if given else "aoi_shortest_path",
                overrides,
                args.workers,
            )
            (out / "tune.json").write_text(json.dumps(doc, indent=2))
            for row in doc["results"]:
                print(
                    f"{key}={row['value']}: total tasks {row['total_tasks']:.2f},"
                    f" peak mean AoI {row['peak_mean_aoi_s']:.1f} s"
                )
            print(
                f"chosen on train seeds {doc['seeds'][0]}..{doc['seeds'][-1]}:"
                f" {key}={doc['chosen']} ({out / 'tune.json'})"
            )
            return 0
        out = prepare_out_dir(args.out, overwrite=args.overwrite, resume=args.resume)
        if args.sweep:
            key, _, raw = args.sweep.partition("=")
            values = [yaml.safe_load(v) for v in raw.split(",") if v.strip()]
            if not key or not values:
                raise ConfigError(f"--sweep expects dotted.key=v1,v2,..., got '{args.sweep}'")
            entries = []
            for v in values:
                sub = deep_merge(overrides, parse_set([f"{key}={v}"]))
                m = evaluate(
                    args.scenario,
                    policies,
                    seeds,
                    out / f"{key}={v}",
                    sub,
                    args.workers,
                    not args.no_plots,
                    full_argv,
                    video=args.video,
                    side_by_side=args.side_by_side,
                    engine=args.engine,
                    address=args.address,
                    baseline=args.baseline,
                    resume=args.resume,
                )
                entries.append({"value": v, **m})
            (out / "sweep.json").write_text(
                json.dumps({"key": key, "values": values, "entries": entries}, indent=2)
            )
            if not args.no_plots:
                plot_sweep(out, key, values, entries)
            print(f"sweep of {key} over {values}: {out / 'sweep.json'}")
        else:
            evaluate(
                args.scenario,
                policies,
                seeds,
                out,
                overrides,
                args.workers,
                not args.no_plots,
                full_argv,
                video=args.video,
                side_by_side=args.side_by_side,
                engine=args.engine,
                address=args.address,
                baseline=args.baseline,
                resume=args.resume,
            )
            print((out / "summary.md").read_text())
            if args.video:
                print(
                    "videos:",
                    *sorted(
                        str(p) for p in (out / "videos").glob("*") if p.suffix in (".mp4", ".gif")
                    ),
                    sep="\n  ",
                )
            print(f"outputs in {out}/")
    except (ConfigError, PolicyError) as exc:
        print(f"carshare-evaluate: error: {exc}", file=sys.stderr)
        return 2
    except ImportError as exc:  # --engine ray without ray
        from carshare_env.evaluation.ray_engine import RayUnavailableError

        if not isinstance(exc, RayUnavailableError):
            raise
        print(f"carshare-evaluate: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
