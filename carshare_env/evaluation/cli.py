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

Every flag, every ``--sweep``/``--tune`` value (applied to the config), every policy (and the
ones ``--policy-map`` assigns) and the engine are checked before ``--out`` is created or
touched: a refused command line exits 2 with one line on stderr, runs no episode and leaves
no folder behind. ``--seeds`` is a number of seeds and ``--seed-offset`` the first one.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from carshare_env.config import (
    CarShareConfig,
    ConfigError,
    SeedRange,
    check_seed,
    deep_merge,
    load_config,
    parse_set,
)
from carshare_env.evaluation.arguments import (
    CommandParser,
    count,
    first_seed,
    given,
    one_line,
    parse_args,
    seed_count,
)
from carshare_env.evaluation.outputs import plot_sweep, side_by_side_stem, video_stem, write_all
from carshare_env.evaluation.policy import PolicyError, load_plugins, policy_label, policy_names
from carshare_env.evaluation.progress import print_progress
from carshare_env.evaluation.ray_engine import RayUnavailableError
from carshare_env.evaluation.run_folder import EpisodeStore, add_out_arguments, prepare_out_dir
from carshare_env.evaluation.runner import (
    EpisodeResult,
    aggregate,
    check_policies,
    run_jobs,
    run_side_by_side_jobs,
)
from carshare_env.evaluation.suite import SUITE_DEFAULT_POLICIES, add_suite_arguments, suite_main

DEFAULT_PLUGINS = ("carshare_baselines", "carshare_agents")
DEFAULT_OUT = "runs/eval"  # --out when none is given
MIN_TUNE_SEEDS = 20  # the benchmark's rule: beta is tuned on at least this many train seeds
DEFAULT_TRAIN_START = 1000  # train seeds of a scenario without a task section (TaskSeeds' default)


def _progress(done: int, total: int) -> None:
    """Episodes done, on stderr (:func:`~carshare_env.evaluation.progress.print_progress`: a bar
    on a terminal, one line per episode when stderr is a pipe or a file)."""
    print_progress(done, total)


def _policy_map(arg: str | None) -> dict[str, str]:
    if not arg:
        return {}
    out = {}
    for item in arg.split(","):
        if "=" not in item:
            raise ConfigError(f"--policy-map expects cav_i=NAME[,cav_j=NAME], got '{item}'")
        agent, name = (part.strip() for part in item.split("=", 1))
        if not agent or not name:
            raise ConfigError(f"--policy-map expects cav_i=NAME[,cav_j=NAME], got '{item}'")
        if agent in out:
            raise ConfigError(f"--policy-map assigns {agent} twice ('{arg}')")
        out[agent] = name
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
    ap = CommandParser(
        prog="carshare-evaluate", description="Evaluate routing policies over seeds."
    )
    ap.add_argument("--scenario", default="paper_campus", help="shipped scenario name or YAML path")
    ap.add_argument(
        "--policies",
        default="aoi_shortest_path,shortest_path",
        help="comma-separated registry names or checkpoint paths (default: %(default)s; with"
        " --suite: " + ",".join(SUITE_DEFAULT_POLICIES) + " beside the score's references)",
    )
    ap.add_argument(
        "--seeds",
        default=5,
        metavar="N",
        help="how many seeds: --seed-offset, --seed-offset + 1, ... (default: %(default)s; with"
        " --suite: each task's test_episodes)",
    )
    ap.add_argument("--seed-offset", default=0, metavar="FIRST", help="the first seed")
    add_out_arguments(ap, default=DEFAULT_OUT)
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
        default=MIN_TUNE_SEEDS,
        metavar="N",
        help=f"train seeds of --tune (at least {MIN_TUNE_SEEDS}), from the task's train range"
        " (seeds 1000+ for a scenario without a task section)",
    )
    ap.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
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


def check_evaluation(
    cfg: CarShareConfig,
    policies: Sequence[str],
    seeds: Sequence[int],
    video: int = 0,
    side_by_side: bool = False,
    engine: str = "process",
    address: str | None = None,
    baseline: str | None = None,
) -> str | None:
    """Every check :func:`evaluate` makes before it writes anything: policies and seeds given,
    the baseline among the policies, the video flags, the engine, and every policy resolved
    (:func:`~carshare_env.evaluation.runner.check_policies`). Returns the baseline's label."""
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
    check_policies(cfg, policies, engine, address)
    return baseline_label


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
    Every argument is checked (:func:`check_evaluation`) before anything is written.
    """
    policies, seeds = list(policies), list(seeds)
    cfg = load_config(scenario, overrides)
    plugins = _importable(plugins)
    baseline_label = check_evaluation(
        cfg, policies, seeds, video, side_by_side, engine, address, baseline
    )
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


def field_override(flag: str, key: str, value: Any) -> dict:
    """``{"routing": {"beta": value}}`` for ``key = "routing.beta"``: one value of a ``--sweep``
    or ``--tune`` as a config override (``flag`` names the option in errors)."""
    parts = [part.strip() for part in key.split(".")]
    if not all(parts):
        raise ConfigError(f"{flag} has an empty key part in '{key}'")
    node: Any = value
    for part in reversed(parts):
        node = {part: node}
    return node


def key_values(flag: str, text: str) -> tuple[str, list[Any]]:
    """``KEY=V1,V2,...`` of ``--sweep`` / ``--tune``: the dotted key and the values, each parsed
    as a YAML scalar (``0.05``, ``true``); an empty key or value list, a value that is no YAML
    and a value given twice are errors naming ``flag``."""
    key, _, raw = text.partition("=")
    key = key.strip()
    values = []
    for item in (v.strip() for v in raw.split(",")):
        if not item:
            continue
        try:
            values.append(yaml.safe_load(item))
        except yaml.YAMLError:
            raise ConfigError(f"{flag} {key}: {item!r} is not a YAML value") from None
    if not key or not values:
        raise ConfigError(f"{flag} expects dotted.key=v1,v2,..., got '{text}'")
    for i, v in enumerate(values):
        for w in values[:i]:
            if v == w and isinstance(v, bool) == isinstance(w, bool):
                same = (
                    f"the value {v!r} is given twice"
                    if repr(v) == repr(w)
                    else (f"{w!r} and {v!r} are the same value")
                )
                raise ConfigError(f"{flag} {key}: {same}")
    return key, values


def tune_configs(
    scenario: str,
    key: str,
    values: Sequence,
    n_seeds: int = MIN_TUNE_SEEDS,
    overrides: dict | None = None,
) -> tuple[list[int], list[CarShareConfig]]:
    """The train seeds of :func:`tune` and one resolved config per value of ``key``: every value
    is applied to the config (and checked) before any episode runs. A task's pinned
    ``task.tuned_beta`` is freed while ``routing.beta`` is tuned."""
    if not values:
        raise ConfigError(f"--tune {key}: no values")
    overrides = dict(overrides or {})
    base = load_config(scenario, overrides)
    train = (
        base.task.seeds.train
        if base.task is not None
        else SeedRange(start=DEFAULT_TRAIN_START, stop=2**31)
    )
    try:
        seeds = list(train.seeds(n_seeds))
    except ValueError as exc:
        raise ConfigError(f"--tune-seeds {n_seeds}: the train range {exc}") from None
    if base.task is not None and key == "routing.beta":
        overrides = deep_merge(overrides, {"task": {"tuned_beta": None}})
    cfgs = []
    for v in values:
        try:
            cfgs.append(
                load_config(scenario, deep_merge(overrides, field_override("--tune", key, v)))
            )
        except ConfigError as exc:
            raise ConfigError(f"--tune {key}={v}: {exc}") from None
    return seeds, cfgs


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
    engine: str = "process",
    address: str | None = None,
) -> dict:
    """Evaluate ``policy`` once per value of ``key`` on the first ``n_seeds`` train seeds and
    choose the value with the most mean total deliveries; ties (equal means) go to the lower
    mean peak spatial mean AoI (the largest per-phase peak of an episode), then to the earlier
    value. Only the task's train range is drawn (``task.seeds.train``; 1000+ without a task).
    Every value is applied to the config first (:func:`tune_configs`), so a bad one stops the
    tune before any episode runs."""
    seeds, cfgs = tune_configs(scenario, key, values, n_seeds, overrides)
    plugins = _importable(plugins)
    rows = []
    for v, cfg in zip(values, cfgs):
        results = run_jobs(
            cfg,
            [policy],
            seeds,
            workers=workers,
            plugins=plugins,
            progress=progress,
            engine=engine,
            address=address,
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


# flags of a single run that a --tune does not read, and why
NOT_FOR_TUNE = {
    "--seeds": "it runs the first --tune-seeds seeds of the train range",
    "--seed-offset": "it runs the first --tune-seeds seeds of the train range",
    "--video": "a tune writes tune.json only",
    "--side-by-side": "a tune writes tune.json only",
    "--baseline": "a tune compares the values of one policy",
    "--resume": "a tune keeps no finished episodes; --overwrite runs it again",
}


class _Command:
    """A checked command line (nothing written yet): ``run(out)`` runs it into ``out``."""

    def __init__(self, args: argparse.Namespace, argv: Sequence[str]) -> None:
        self.args, self.argv = args, list(argv)
        if args.quick or args.policies_file or args.references:
            raise ConfigError("--quick, --policies-file and --references need --suite")
        if args.workers is not None and args.workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {args.workers}")
        self.policies = [p.strip() for p in args.policies.split(",") if p.strip()]
        if not self.policies:
            raise ConfigError(
                f"--policies names no policy (got {args.policies!r}); e.g. --policies"
                " aoi_shortest_path"
            )
        if args.tune and args.sweep:
            raise ConfigError("--tune and --sweep exclude each other: tune a field, or sweep it")
        if not args.tune and given(self.argv, "--tune-seeds"):
            raise ConfigError("--tune-seeds applies to --tune only")
        self.overrides = parse_set(args.set)
        pmap = _policy_map(args.policy_map)
        if pmap:
            self.overrides = deep_merge(self.overrides, {"evaluation": {"policy_map": pmap}})
        load_config(args.scenario, self.overrides)  # a bad scenario or --set, named first
        if args.tune:
            self.run = self._check_tune()
            return
        args.video = count(
            args.video,
            "--video",
            "a number of seeds to record",
            "; --video N records the first N seeds of each policy",
        )
        first = first_seed(args.seed_offset)
        self.seeds = list(range(first, first + seed_count(args.seeds)))
        self.run = self._check_sweep() if args.sweep else self._check_single()

    def _evaluate(self, out: Path, overrides: dict) -> dict:
        a = self.args
        return evaluate(
            a.scenario,
            self.policies,
            self.seeds,
            out,
            overrides,
            a.workers,
            not a.no_plots,
            self.argv,
            video=a.video,
            side_by_side=a.side_by_side,
            engine=a.engine,
            address=a.address,
            baseline=a.baseline,
            resume=a.resume,
        )

    def _check(self, overrides: dict) -> None:
        a = self.args
        check_evaluation(
            load_config(a.scenario, overrides),
            self.policies,
            self.seeds,
            a.video,
            a.side_by_side,
            a.engine,
            a.address,
            a.baseline,
        )

    def _check_single(self):
        self._check(self.overrides)

        def run(out: Path) -> None:
            self._evaluate(out, self.overrides)
            print((out / "summary.md").read_text())
            if self.args.video:
                shown = sorted(
                    str(p) for p in (out / "videos").glob("*") if p.suffix in (".mp4", ".gif")
                )
                print("videos:", *shown, sep="\n  ")
            print(f"outputs in {out}/")

        return run

    def _check_sweep(self):
        key, values = key_values("--sweep", self.args.sweep)
        subs = []
        for v in values:
            sub = deep_merge(self.overrides, field_override("--sweep", key, v))
            try:
                load_config(self.args.scenario, sub)
            except ConfigError as exc:
                raise ConfigError(f"--sweep {key}={v}: {exc}") from None
            self._check(sub)
            subs.append((v, sub))

        def run(out: Path) -> None:
            entries = [{"value": v, **self._evaluate(out / f"{key}={v}", sub)} for v, sub in subs]
            (out / "sweep.json").write_text(
                json.dumps({"key": key, "values": values, "entries": entries}, indent=2)
            )
            if not self.args.no_plots:
                plot_sweep(out, key, values, entries)
            print(f"sweep of {key} over {values}: {out / 'sweep.json'}")

        return run

    def _check_tune(self):
        a = self.args
        for flag, why in NOT_FOR_TUNE.items():
            if given(self.argv, flag):
                raise ConfigError(f"{flag} does not apply to --tune ({why})")
        key, values = key_values("--tune", a.tune)
        a.tune_seeds = count(
            a.tune_seeds,
            "--tune-seeds",
            "a number of train seeds",
            "; --tune runs the first N seeds of the train range",
        )
        if a.tune_seeds < MIN_TUNE_SEEDS:
            raise ConfigError(f"--tune-seeds must be at least {MIN_TUNE_SEEDS}, got {a.tune_seeds}")
        named = given(self.argv, "--policies")
        if named and len(self.policies) != 1:
            raise ConfigError(f"--tune tunes one policy, got --policies {a.policies}")
        policy = self.policies[0] if named else "aoi_shortest_path"
        _, cfgs = tune_configs(a.scenario, key, values, a.tune_seeds, self.overrides)
        for cfg in cfgs:
            check_policies(cfg, [policy], a.engine, a.address)

        def run(out: Path) -> None:
            doc = tune(
                a.scenario,
                key,
                values,
                a.tune_seeds,
                policy,
                self.overrides,
                a.workers,
                engine=a.engine,
                address=a.address,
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

        return run


def main(argv: Sequence[str] | None = None) -> int:
    """The evaluator's command line; returns the exit code (0 done, 2 a refused command line,
    with one line on stderr). Every flag, value and policy is checked before ``--out`` is
    created or touched."""
    args, code = parse_args(build_parser(), argv)
    if args is None:
        return code
    full_argv = ["carshare-evaluate", *(argv if argv is not None else sys.argv[1:])]
    load_plugins()
    _importable(DEFAULT_PLUGINS)
    if args.list_policies:
        print("\n".join(policy_names()))
        return 0
    if args.suite:
        return suite_main(args, full_argv, _importable(DEFAULT_PLUGINS))
    try:
        command = _Command(args, full_argv)
        out = prepare_out_dir(args.out, overwrite=args.overwrite, resume=args.resume)
        command.run(out)
    except (ConfigError, PolicyError, RayUnavailableError) as exc:  # ray: --engine ray without it
        print(f"carshare-evaluate: error: {one_line(exc)}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
