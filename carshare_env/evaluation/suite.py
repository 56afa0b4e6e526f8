r"""One command for a benchmark suite: every task on its test seeds, every policy, a leaderboard.

    python evaluate.py --suite carshare-v0 --policies random,shortest_path --out runs/suite
    python evaluate.py --suite carshare-v0 --policies-file configs/suite_policies.yaml \
        --out runs/suite --resume
    python evaluate.py --suite carshare-v0 --quick --out runs/suite_quick
        # 2 seeds per task (CI's smoke run)

Each task (:func:`carshare_env.benchmark.suite_tasks`) runs on the first ``task.test_episodes``
seeds of its test range. The two references of the normalised score (the tuned rule and the
perfect-information rule, :data:`~carshare_env.evaluation.stats.SCORE_ZERO` /
:data:`~carshare_env.evaluation.stats.SCORE_ONE`) run on every task whether listed or not, as
themselves: a policy file (or ``--policies``) that gives a reference's name to another spec is
refused (:func:`check_not_a_reference`), and so are references that cannot define a score,
identical or unresolvable (:func:`check_references`). Everything is checked before ``out`` is
created or touched.

Output layout (``out``):

- ``suite.json``: the suite, its tasks (scenario, id, version, seeds), the policies of each
  task, how the intervals were computed, the command line;
- ``results/<task>/<policy>.json``: one file per (task, policy), rewritten after every
  finished episode: ``{"layout_version", "suite", "task_id", "task_version", "scenario",
  "policy", "spec", "config_sha256", "episodes": {"<seed>": {"summary", "tasks",
  "travel_times_s", "requests"}}}`` (``summary`` is ``Simulator.summary()``);
- ``tasks/<task>/metrics.json`` and ``summary.md``: the evaluator's document for the task
  (``metrics.schema.json``), paired against the tuned rule;
- ``leaderboard.md`` and ``leaderboard.json``: tasks x policies, normalised scores with
  their intervals, and the IQM across tasks (of the normalised scores, and of the paired
  differences relative to the tuned rule's mean).

``resume=True`` keeps every (task, policy, seed) episode already in ``results/`` (if the
task's resolved config and the policy's spec are unchanged) and runs only the missing ones.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import multiprocessing
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import yaml

from carshare_env.benchmark import suite_tasks
from carshare_env.config import CarShareConfig, ConfigError, results_dump
from carshare_env.evaluation import stats
from carshare_env.evaluation.arguments import given, one_line, seed_count
from carshare_env.evaluation.outputs import summary_markdown
from carshare_env.evaluation.policy import PolicyError, make_policy, policy_label
from carshare_env.evaluation.progress import episode_counter
from carshare_env.evaluation.run_folder import prepare_out_dir
from carshare_env.evaluation.runner import EpisodeResult, aggregate, run_jobs

LAYOUT_VERSION = 1
QUICK_SEEDS = (
    2  # --quick: the first seeds of each task's test range (2: the fewest with an interval)
)


# what a suite run writes into its folder (--overwrite removes these first, nothing else)
SUITE_OUTPUTS = ("suite.json", "leaderboard.md", "leaderboard.json", "results", "tasks")


def suite_results_in(out: Path) -> list[Path]:
    """The suite outputs in ``out`` (what ``--overwrite`` removes; nothing else is touched)."""
    return [out / name for name in SUITE_OUTPUTS if (out / name).exists()] if out.is_dir() else []


def check_out_folder(out: Path, overwrite: bool, resume: bool) -> None:
    """The evaluator's ``--out`` check (:func:`~carshare_env.evaluation.run_folder.prepare_out_dir`)
    on the suite's own outputs: a folder that holds them needs ``overwrite`` (start clean: those
    outputs are removed first, other files stay) or ``resume`` (keep its finished episodes)."""
    prepare_out_dir(out, overwrite, resume, results=suite_results_in, what="suite results")


def _task_dir(cfg: CarShareConfig) -> str:
    return cfg.task.id.split("/")[-1]


def _file_name(name: str) -> str:
    return "".join(c if c.isalnum() or c in "._=-" else "_" for c in name).strip("_") or "policy"


def config_sha256(cfg: CarShareConfig) -> str:
    text = json.dumps(results_dump(cfg), sort_keys=True)  # the engine choice left out
    return hashlib.sha256(text.encode()).hexdigest()


def read_policies_file(path: Path) -> tuple[dict[str, str], dict[str, dict[str, str]]]:
    """A suite policy YAML: ``policies`` for every task, ``tasks`` per task (by task id, the id's
    last part, or scenario name). Each is a list of registry names or a mapping ``name: spec``
    (a spec = registry name or checkpoint path; the name is the leaderboard's column)::

        policies: [random, shortest_path]
        tasks:
          Campus-Incidents-v0: {mppo: runs/mppo_campus/best_model.zip}
    """
    try:
        doc = yaml.safe_load(Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"cannot read the suite policy file {path}: {exc}") from exc
    if not isinstance(doc, dict) or set(doc) - {"policies", "tasks"}:
        raise ConfigError(
            f"{path}: expected the keys 'policies' and/or 'tasks', got"
            f" {sorted(doc) if isinstance(doc, dict) else doc!r}"
        )

    def named(value: Any, where: str) -> dict[str, str]:
        if value is None:
            return {}
        if isinstance(value, list):
            return {policy_label(str(v)): str(v) for v in value}
        if isinstance(value, dict):
            return {str(k): str(v) for k, v in value.items()}
        raise ConfigError(f"{path}: {where} must be a list of policies or a mapping name: spec")

    tasks = doc.get("tasks") or {}
    if not isinstance(tasks, dict):
        raise ConfigError(f"{path}: 'tasks' must map a task to its policies")
    return named(doc.get("policies"), "policies"), {
        str(k): named(v, f"tasks.{k}") for k, v in tasks.items()
    }


def task_policies(
    tasks: Sequence[tuple[str, CarShareConfig]],
    common: Mapping[str, str],
    per_task: Mapping[str, Mapping[str, str]],
    references: Sequence[str],
) -> dict[str, dict[str, str]]:
    """Task scenario -> {policy name: spec}: the references first, then ``common``, then the
    task's own."""
    keys = {}
    for scenario, cfg in tasks:
        for key in (cfg.task.id, _task_dir(cfg), scenario):
            keys[key] = scenario
    unknown = sorted(set(per_task) - set(keys))
    if unknown:
        raise ConfigError(
            f"the policy file names unknown task(s) {unknown}; tasks:"
            f" {[c.task.id for _, c in tasks]}"
        )
    out: dict[str, dict[str, str]] = {scenario: {r: r for r in references} for scenario, _ in tasks}
    for scenario in out:
        out[scenario].update(common)
    for key, named in per_task.items():
        out[keys[key]].update(named)
    return out


def check_references(zero: str, one: str) -> None:
    """The normalised score's two references (score 0 and score 1): two different policies that
    resolve (a registry name or a loadable checkpoint); identical references define no score."""
    if zero == one or policy_label(zero) == policy_label(one):
        raise ConfigError(
            f"--references names {zero!r} twice: the normalised score needs two different"
            " policies (score 0, score 1)"
        )
    for which, spec in (("ZERO", zero), ("ONE", one)):
        try:
            make_policy(spec)
        except PolicyError as exc:
            raise PolicyError(f"--references {which}: {exc}") from None


def check_not_a_reference(named: Mapping[str, str], references: Sequence[str], where: str) -> None:
    """A suite policy may not take a reference's name with another spec: the score's columns 0
    and 1 always run the references themselves (``where`` names the source in the error)."""
    for name, spec in named.items():
        if name in references and spec != name:
            role = "0 (ZERO)" if name == references[0] else "1 (ONE)"
            raise ConfigError(
                f"{where} maps {name!r} to {spec!r}, but {name!r} is the normalised score's"
                f" reference {role} and always runs as itself; give {spec!r} a name of its own"
                " (or change the references with --references)"
            )


def _run_one(args: tuple) -> tuple[str, str, EpisodeResult]:
    scenario, name, cfg, spec, seed, plugins = args
    (res,) = run_jobs(cfg, [spec], [seed], workers=1, plugins=plugins)
    res.timeseries = {}  # per tick: not kept in the suite's results files
    return scenario, name, res


def _episode_record(res: EpisodeResult) -> dict[str, Any]:
    return {
        "summary": res.summary,
        "tasks": res.tasks,
        "travel_times_s": res.travel_times_s,
        "requests": res.requests,
    }


def _episode_result(name: str, seed: int, rec: Mapping[str, Any]) -> EpisodeResult:
    return EpisodeResult(
        policy=name,
        seed=int(seed),
        summary=rec["summary"],
        timeseries={},
        tasks=rec["tasks"],
        travel_times_s=rec["travel_times_s"],
        requests=rec.get("requests"),
    )


def _write_json(path: Path, doc: Any) -> None:
    """Write through a temporary file, so an interrupted run never leaves half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1))
    os.replace(tmp, path)


class _ResultsFile:
    """``results/<task>/<policy>.json``: one (task, policy), every finished seed."""

    def __init__(
        self,
        out: Path,
        suite: str,
        scenario: str,
        cfg: CarShareConfig,
        name: str,
        spec: str,
        resume: bool,
    ) -> None:
        self.path = out / "results" / _task_dir(cfg) / f"{_file_name(name)}.json"
        self.doc = {
            "layout_version": LAYOUT_VERSION,
            "suite": suite,
            "task_id": cfg.task.id,
            "task_version": cfg.task.version,
            "scenario": scenario,
            "policy": name,
            "spec": spec,
            "config_sha256": config_sha256(cfg),
            "episodes": {},
        }
        if resume and self.path.is_file():
            old = json.loads(self.path.read_text())
            for key in ("task_id", "task_version", "spec", "config_sha256"):
                if old.get(key) != self.doc[key]:
                    raise ConfigError(
                        f"--resume: {self.path} was written for another {key} ({old.get(key)!r},"
                        f" now {self.doc[key]!r}); use --overwrite or another --out"
                    )
            self.doc["episodes"] = old["episodes"]

    def done(self) -> set[int]:
        return {int(s) for s in self.doc["episodes"]}

    def add(self, res: EpisodeResult) -> None:
        self.doc["episodes"][str(res.seed)] = _episode_record(res)
        self.doc["episodes"] = dict(sorted(self.doc["episodes"].items(), key=lambda kv: int(kv[0])))
        _write_json(self.path, self.doc)

    def results(self, name: str, seeds: Sequence[int]) -> list[EpisodeResult]:
        return [_episode_result(name, s, self.doc["episodes"][str(s)]) for s in seeds]


def refuse_diagnostic(spec: str, policy: object) -> None:
    """``ConfigError`` for a policy trained with ``observation.diagnostic_truth`` (the true
    traffic, a diagnostic of the learner, never a benchmark entry)."""
    overrides = getattr(policy, "env_overrides", None) or {}
    if (overrides.get("observation") or {}).get("diagnostic_truth"):
        raise ConfigError(
            f"policy {spec}: trained with observation.diagnostic_truth: true (the true traffic,"
            " diagnostic only): not a benchmark entry"
        )


def run_suite(
    suite: str,
    out: Path,
    policies: Sequence[str] = (),
    policies_file: Path | None = None,
    quick: bool = False,
    n_seeds: int | None = None,
    resume: bool = False,
    overwrite: bool = False,
    workers: int | None = None,
    plugins: Sequence[str] = (),
    references: Sequence[str] | None = None,
    argv: Sequence[str] | None = None,
    progress: bool = True,
) -> dict:
    """Run (or resume) a suite and write its results, per-task documents and leaderboard.

    ``policies`` run on every task (registry names or checkpoints), ``policies_file`` adds
    per-task ones (:func:`read_policies_file`). ``quick``: the first :data:`QUICK_SEEDS` test
    seeds of each task; ``n_seeds``: the first ``n_seeds`` of the test range (default
    ``task.test_episodes``).
    ``references``: the normalised score's (zero, one) policies (default: the tuned rule and
    the perfect-information rule). Returns the leaderboard document.
    """
    out = Path(out)
    zero, one = references if references is not None else (stats.SCORE_ZERO, stats.SCORE_ONE)
    for module in plugins:
        __import__(module)
    check_references(zero, one)
    tasks = suite_tasks(suite)
    labels = [policy_label(p) for p in policies]
    dup = sorted({x for x in labels if labels.count(x) > 1})
    if dup:
        raise PolicyError(f"duplicate policy name(s) {dup}: each policy may appear once")
    common = dict(zip(labels, policies))
    check_not_a_reference(common, (zero, one), "--policies")
    per_task: dict[str, dict[str, str]] = {}
    if policies_file is not None:
        file_common, per_task = read_policies_file(policies_file)
        check_not_a_reference(file_common, (zero, one), f"{policies_file}: policies")
        for key, named in per_task.items():
            check_not_a_reference(named, (zero, one), f"{policies_file}: tasks.{key}")
        common = {**common, **file_common}
    plan = task_policies(tasks, common, per_task, (zero, one))
    for specs in plan.values():  # fail early on unknown names and unloadable checkpoints
        for spec in sorted(set(specs.values())):
            refuse_diagnostic(spec, make_policy(spec))
    seeds_of: dict[str, list[int]] = {}
    for scenario, cfg in tasks:
        if quick:
            n = min(QUICK_SEEDS, cfg.task.test_episodes)
        else:
            n = n_seeds if n_seeds is not None else cfg.task.test_episodes
        test = cfg.task.seeds.test
        if not 1 <= n <= test.stop - test.start:
            raise ConfigError(
                f"--seeds {n}: task {cfg.task.id} has {test.stop - test.start} test seeds"
                f" ({test.start}..{test.stop - 1})"
            )
        seeds_of[scenario] = list(test.seeds(n))
    check_out_folder(out, overwrite, resume)  # every argument checked: now the folder
    cfg_of = dict(tasks)
    files = {
        (sc, name): _ResultsFile(out, suite, sc, cfg_of[sc], name, spec, resume)
        for sc, specs in plan.items()
        for name, spec in specs.items()
    }
    out.mkdir(parents=True, exist_ok=True)
    _write_json(
        out / "suite.json",
        {
            "layout_version": LAYOUT_VERSION,
            "suite": suite,
            "quick": quick,
            "references": {"zero": zero, "one": one},
            "statistics": stats.method(),
            "command": " ".join(argv if argv is not None else sys.argv),
            "tasks": [
                {
                    "scenario": sc,
                    "id": cfg.task.id,
                    "version": cfg.task.version,
                    "seeds": seeds_of[sc],
                    "description": cfg.task.description,
                    "held_out": cfg.task.held_out,
                    "policies": plan[sc],
                }
                for sc, cfg in tasks
            ],
        },
    )
    jobs = [
        (sc, name, cfg_of[sc], spec, s, tuple(plugins))
        for sc, specs in plan.items()
        for name, spec in specs.items()
        for s in seeds_of[sc]
        if s not in files[(sc, name)].done()
    ]
    step = episode_counter(len(jobs)) if progress and jobs else (lambda label: None)
    _run_all(
        jobs,
        workers,
        lambda sc, name, res: (
            files[(sc, name)].add(res),
            step(f"{_task_dir(cfg_of[sc])}: {name}"),
        ),
    )
    per_task_metrics = {}
    for sc, cfg in tasks:
        results = [r for name in plan[sc] for r in files[(sc, name)].results(name, seeds_of[sc])]
        metrics = aggregate(cfg, sc, seeds_of[sc], results, baseline=zero, references=(zero, one))
        metrics["task"] = {"id": cfg.task.id, "version": cfg.task.version}
        folder = out / "tasks" / _task_dir(cfg)
        _write_json(folder / "metrics.json", metrics)
        (folder / "summary.md").write_text(
            summary_markdown(metrics, cfg.evaluation.paper_reference)
        )
        per_task_metrics[sc] = metrics
    board = leaderboard(suite, tasks, per_task_metrics, zero, one)
    _write_json(out / "leaderboard.json", board)
    (out / "leaderboard.md").write_text(leaderboard_markdown(board))
    return board


def _run_all(
    jobs: list, workers: int | None, done: Callable[[str, str, EpisodeResult], None]
) -> None:
    """Every job, in process (one worker) or in a spawned pool; ``done`` as each one finishes."""
    workers = min(len(jobs), workers or os.cpu_count() or 1)
    if workers <= 1:
        for job in jobs:
            done(*_run_one(job))
        return
    with ProcessPoolExecutor(
        max_workers=workers, mp_context=multiprocessing.get_context("spawn")
    ) as pool:
        for fut in as_completed([pool.submit(_run_one, job) for job in jobs]):
            done(*fut.result())


SUITE_DEFAULT_POLICIES = ("random", "shortest_path")  # besides the two score references


def add_suite_arguments(ap: argparse.ArgumentParser) -> None:
    """The suite's flags on the evaluator's parser (``--out``, ``--policies``, ``--workers`` are
    shared)."""
    g = ap.add_argument_group("benchmark suite (--suite)")
    g.add_argument(
        "--suite",
        default=None,
        metavar="NAME",
        help="run every task of a benchmark suite on its test seeds",
    )
    g.add_argument(
        "--policies-file",
        default=None,
        metavar="YAML",
        help="with --suite: policies for every task and per task (name: checkpoint)",
    )
    g.add_argument(
        "--quick",
        action="store_true",
        help=f"with --suite: the first {QUICK_SEEDS} test seeds of each task",
    )
    g.add_argument(
        "--references",
        default=None,
        metavar="ZERO,ONE",
        help="with --suite: the normalised score's references, two different policies (default:"
        f" {stats.SCORE_ZERO},{stats.SCORE_ONE})",
    )
    # --resume / --overwrite: the same names and meaning as the evaluator's --out check
    if "--resume" not in ap._option_string_actions:
        g.add_argument(
            "--resume",
            action="store_true",
            help="continue an existing --out: finished (task, policy, seed) episodes are kept",
        )
    if "--overwrite" not in ap._option_string_actions:
        g.add_argument(
            "--overwrite", action="store_true", help="write over an existing, non-empty --out"
        )


# the evaluator's flags that a suite run does not read (it runs each task as shipped)
NOT_FOR_SUITE = (
    "--scenario",
    "--set",
    "--policy-map",
    "--sweep",
    "--seed-offset",
    "--video",
    "--side-by-side",
    "--engine",
    "--address",
    "--baseline",
    "--tune",
    "--tune-seeds",
)


def suite_main(args: argparse.Namespace, argv: Sequence[str], plugins: Sequence[str]) -> int:
    """``evaluate.py --suite NAME ...``: run the suite, print the leaderboard. Every flag, policy
    and reference is checked before ``--out`` is created or touched."""
    try:
        for flag in NOT_FOR_SUITE:
            if given(argv, flag):
                raise ConfigError(
                    f"{flag} does not apply to --suite (the suite runs each task as shipped)"
                )
        if args.workers is not None and args.workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {args.workers}")
        policies = list(SUITE_DEFAULT_POLICIES)
        if given(argv, "--policies"):
            policies = [p.strip() for p in args.policies.split(",") if p.strip()]
            if not policies:
                raise ConfigError(
                    f"--policies names no policy (got {args.policies!r}); leave it out for the"
                    f" default {','.join(SUITE_DEFAULT_POLICIES)}"
                )
        n_seeds = seed_count(args.seeds, suite=True) if given(argv, "--seeds") else None
        if n_seeds is not None and args.quick:
            raise ConfigError(
                f"--quick runs the first {QUICK_SEEDS} test seeds of each task; drop --seeds or"
                " --quick"
            )
        refs = None
        if args.references:
            refs = tuple(r.strip() for r in args.references.split(","))
            if len(refs) != 2 or not all(refs):
                raise ConfigError(f"--references expects ZERO,ONE, got {args.references!r}")
        out = Path(args.out)
        board = run_suite(
            args.suite,
            out,
            policies,
            Path(args.policies_file) if args.policies_file else None,
            quick=args.quick,
            n_seeds=n_seeds,
            resume=args.resume,
            overwrite=args.overwrite,
            workers=args.workers,
            plugins=plugins,
            references=refs,
            argv=argv,
        )
    except (ConfigError, PolicyError, ValueError) as exc:
        print(f"carshare-evaluate: error: {one_line(exc)}", file=sys.stderr)
        return 2
    print((out / "leaderboard.md").read_text())
    print(
        f"outputs in {out}/ ({sum(len(r['cells']) for r in board['tasks'])} (task, policy) results"
        " files)"
    )
    return 0


def leaderboard(
    suite: str,
    tasks: Sequence[tuple[str, CarShareConfig]],
    per_task: Mapping[str, dict],
    zero: str,
    one: str,
) -> dict[str, Any]:
    """Tasks x policies: normalised scores and the mean paired difference in total tasks
    against the tuned rule; per policy the IQM of the normalised scores across tasks."""
    names: list[str] = []
    for sc, _ in tasks:
        names += [n for n in per_task[sc]["policies"] if n not in names]
    rows = []
    for sc, cfg in tasks:
        m = per_task[sc]
        score = m.get("normalised_score", {}).get("policies", {})
        paired = (m.get("paired") or {}).get("policies", {})
        cells = {}
        for name in m["policies"]:
            cells[name] = {
                "score": score.get(name),
                "total_tasks": m["policies"][name]["total_tasks"],
                "vs_rule": paired.get(name, {}).get("total_tasks"),
            }
        rows.append({"task": cfg.task.id, "scenario": sc, "seeds": len(m["seeds"]), "cells": cells})
    iqm = {}
    for name in names:
        usable, skipped = [], []
        for sc, _ in tasks:
            m = per_task[sc]
            sc_score = m.get("normalised_score", {}).get("policies", {}).get(name)
            if name not in m["policies"] or sc_score is None or sc_score["score"] is None:
                skipped.append(m["task"]["id"])
                continue
            per_seed = {
                n: [r["total_tasks"] for r in m["policies"][n]["per_seed"]]
                for n in (name, zero, one)
            }
            usable.append((per_seed[name], per_seed[zero], per_seed[one]))
        iqm[name] = {**stats.iqm_normalised_scores(usable), "skipped_tasks": skipped}
    relative = {}
    for name in names:
        usable, skipped = [], []
        for sc, _ in tasks:
            m = per_task[sc]
            if name not in m["policies"] or not m["policies"][zero]["total_tasks"]["mean"]:
                skipped.append(m["task"]["id"])
                continue
            usable.append(
                tuple(
                    [r["total_tasks"] for r in m["policies"][n]["per_seed"]] for n in (name, zero)
                )
            )
        relative[name] = {**stats.iqm_relative_differences(usable), "skipped_tasks": skipped}
    return {
        "suite": suite,
        "zero": zero,
        "one": one,
        "metric": stats.SCORE_METRIC,
        "statistics": stats.method(),
        "policies": names,
        "tasks": rows,
        "iqm": iqm,
        "iqm_relative_to_zero": relative,
    }


def leaderboard_markdown(board: Mapping[str, Any]) -> str:
    names = board["policies"]
    lines = [
        f"# {board['suite']}: leaderboard",
        "",
        f"Normalised delivery score: {board['zero']} = 0, {board['one']} = 1, from each task's mean"
        f" total tasks on its test seeds. Brackets: the 95 % {board['statistics']['interval']}"
        f" interval ({board['statistics']['resamples']:,} resamples of the seeds, jointly over the"
        " policy and both references; the IQM's stratified by task); n/a where the references' gap"
        " has an interval that includes 0.",
        "",
        "| task | seeds | " + " | ".join(names) + " |",
        "|---" * (len(names) + 2) + "|",
    ]
    for row in board["tasks"]:
        cells = []
        for n in names:
            sc = row["cells"].get(n, {}).get("score")
            cells.append(
                "–"
                if sc is None
                else stats.fmt_value(sc["score"], 2)
                + ("" if sc["score"] is None else " " + stats.fmt_interval(sc["ci95"], 2))
            )
        lines.append(f"| {row['task']} | {row['seeds']} | " + " | ".join(cells) + " |")
    iqm_cells = []
    for n in names:
        q = board["iqm"][n]
        iqm_cells.append(
            stats.fmt_value(q["iqm"], 2)
            + ("" if q["iqm"] is None else " " + stats.fmt_interval(q["ci95"], 2))
        )
    lines.append("| **IQM** | | " + " | ".join(iqm_cells) + " |")
    skipped = {
        n: board["iqm"][n]["skipped_tasks"] for n in names if board["iqm"][n]["skipped_tasks"]
    }
    if skipped:
        lines += [
            "",
            "IQM without the tasks where the score is n/a: "
            + "; ".join(f"{n}: {', '.join(t)}" for n, t in skipped.items())
            + ".",
        ]
    lines += [
        "",
        "## Total tasks: mean [95 % t-interval], and the paired difference against"
        f" {board['zero']}",
        "",
        "| task | " + " | ".join(names) + " |",
        "|---" * (len(names) + 1) + "|",
    ]
    for row in board["tasks"]:
        cells = []
        for n in names:
            c = row["cells"].get(n)
            if c is None:
                cells.append("–")
                continue
            t = c["total_tasks"]
            text = (
                stats.fmt_value(t["mean"], 1)
                + " "
                + (stats.fmt_interval(t["ci95"], 1) if t["ci95"][0] is not None else "[n/a]")
            )
            if c["vs_rule"] is not None:
                v = c["vs_rule"]
                text += (
                    f"; {stats.fmt_value(v['mean_diff'], 1, signed=True)}"
                    f" {stats.fmt_interval(v['ci95'], 1, signed=True)}"
                )
            cells.append(text)
        lines.append(f"| {row['task']} | " + " | ".join(cells) + " |")
    rel_cells = []
    for n in names:
        q = board["iqm_relative_to_zero"][n]
        rel_cells.append(
            "n/a"
            if q["iqm"] is None
            else f"{100 * q['iqm']:+.1f} %"
            + (
                " [n/a]"
                if q["ci95"] is None
                else f" [{100 * q['ci95'][0]:+.1f}, {100 * q['ci95'][1]:+.1f}]"
            )
        )
    lines += [
        "| **IQM of the paired difference / the rule's mean** | " + " | ".join(rel_cells) + " |",
        "",
        "Per seed (x − rule) / the rule's task mean, pooled over tasks and seeds; interquartile"
        " mean with a stratified bootstrap interval.",
    ]
    return "\n".join(lines) + "\n"


__all__ = [
    "QUICK_SEEDS",
    "check_not_a_reference",
    "check_out_folder",
    "check_references",
    "leaderboard",
    "leaderboard_markdown",
    "read_policies_file",
    "run_suite",
]
