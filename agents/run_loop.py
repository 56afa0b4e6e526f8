"""The run loop every training engine shares: run folder, signals, evaluation, checkpoints.

Each engine subclasses :class:`RunLoop` and says only how it trains one unit (SB3 with one
shared model: an env step, inside ``model.learn``; SB3 with independent per-CAV models: a
round of the round-robin; RLlib: an ``Algorithm.train()`` iteration) and how it saves a
model. Everything around that is done here, the same way for all of them:

**Run folder.** :func:`write_run_files` writes ``config.yaml`` (the resolved training
config), ``env_config.yaml`` (the resolved env config), appends to ``command.txt`` (one
``# started`` / ``# resumed`` line and the command line per session) and writes
``versions.json`` (``versions_resume_<time>.json`` on a resume). :class:`ResumableCSV` keeps
``progress.csv`` across resumes. :class:`Evaluator` appends to ``evaluations.jsonl`` and
keeps the best model; :meth:`RunLoop.run` writes ``summary.json`` and
``learning_curve.png``. Files are written atomically (a temporary file or folder, then
``os.replace``).

**Periodic work.** After each unit, :meth:`RunLoop.tick` saves a checkpoint every
``checkpoint_every_steps``, evaluates every ``evaluation.every_steps`` (when
``evaluation.seeds`` is not empty) and prints a progress line on stderr every
``progress_every_steps``, in this order; each is due when the step counter reaches the next
multiple of its period.

**Evaluation.** The current model, saved as a candidate under ``eval/``, runs through the
evaluator on the held-out seeds and is paired against ``evaluation.baseline`` on the same
seeds (:mod:`carshare_agents.validation`); it becomes the best model when its metric is the
best so far and, with ``evaluation.guard_metric``, the non-inferiority guard passes. The
global RNGs (torch, numpy, ``random``) are restored afterwards, so evaluating does not
change training.

**Signals.** The first SIGINT / SIGTERM asks training to stop after the current unit (the
model is then in a consistent state; no periodic work runs any more); a second one raises
``KeyboardInterrupt`` at once. Either way the last checkpoint is saved before exiting, with
both signals ignored while it is written. A crash saves a checkpoint too, then re-raises.

**Resume.** :func:`check_resume` checks the run folder and the overrides,
:func:`resume_seed` seeds the resumed session from the run seed and the step counter, and
:func:`complete_result` answers for a run that is already complete.
"""

from __future__ import annotations

import csv
import json
import math
import os
import platform
import random
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from carshare_env.config import CarShareConfig

LOG_PREFIX = "[carshare-train]"


class TrainingError(ValueError):
    """A run folder is missing or unusable, or a run cannot start or resume."""


@dataclass
class TrainResult:
    run_dir: Path
    num_timesteps: int
    interrupted: bool = False
    signum: int | None = None
    last_checkpoint: Path | None = None
    final_model: Path | None = None
    best_model: Path | None = None
    best_value: float | None = None
    timing: dict[str, float] = field(default_factory=dict)


def log(msg: str) -> None:
    """One line on stderr, flushed."""
    print(f"{LOG_PREFIX} {msg}", file=sys.stderr, flush=True)


# ====================================================================== files


def atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def copy_atomic(src: Path, dst: Path) -> None:
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.tmp")
    shutil.copyfile(src, tmp)
    os.replace(tmp, dst)


def swap_dir(src: Path, dst: Path) -> None:
    """Put the folder ``src`` at ``dst`` (replacing it) with renames only."""
    old = None
    if dst.exists():
        old = dst.with_name(f".{dst.name}.{os.getpid()}.old")
        if old.exists():
            shutil.rmtree(old)
        os.replace(dst, old)
    os.replace(src, dst)
    if old is not None:
        shutil.rmtree(old)


def copy_dir_atomic(src: Path, dst: Path) -> None:
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    shutil.copytree(src, tmp)
    swap_dir(tmp, dst)


def checkpoint_dir(run_dir: Path, step: int) -> Path:
    """A checkpoint folder (SB3 model sets: ``cav_<k>.zip`` inside; RLlib: an algorithm)."""
    return Path(run_dir) / "checkpoints" / f"step_{int(step):09d}"


def versions() -> dict[str, Any]:
    from importlib.metadata import PackageNotFoundError, version

    out: dict[str, Any] = {"python": platform.python_version(), "platform": platform.platform()}
    for dist, key in (
        ("numpy", "numpy"),
        ("scipy", "scipy"),
        ("torch", "torch"),
        ("stable-baselines3", "stable_baselines3"),
        ("sb3-contrib", "sb3_contrib"),
        ("gymnasium", "gymnasium"),
        ("pettingzoo", "pettingzoo"),
        ("pydantic", "pydantic"),
        ("ray", "ray"),
        ("carshare-env", "carshare_env"),
    ):
        try:
            out[key] = version(dist)
        except PackageNotFoundError:
            out[key] = None
    import carshare_env

    out["carshare_env"] = out["carshare_env"] or carshare_env.__version__
    root = Path(carshare_env.__file__).resolve().parent.parent
    out["git_revision"] = out["git_dirty"] = None
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10
        )
        if rev.returncode == 0:
            out["git_revision"] = rev.stdout.strip()
            st = subprocess.run(
                ["git", "status", "--porcelain", "--untracked-files=no"],
                cwd=root,
                capture_output=True,
                text=True,
                timeout=10,
            )
            out["git_dirty"] = bool(st.stdout.strip()) if st.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        pass
    return out


def command_line(argv: Sequence[str] | None) -> str:
    args = list(argv) if argv is not None else ["carshare-train", *sys.argv[1:]]
    return shlex.join(args)


def write_run_files(
    run_dir: Path, cfg: Any, env_cfg: CarShareConfig, argv: Sequence[str] | None, resumed: bool
) -> None:
    """``config.yaml``, ``env_config.yaml``, ``command.txt`` (appended) and the versions."""
    atomic_write_text(
        run_dir / "config.yaml", yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False)
    )
    atomic_write_text(
        run_dir / "env_config.yaml",
        yaml.safe_dump(env_cfg.model_dump(mode="json"), sort_keys=False),
    )
    with (run_dir / "command.txt").open("a") as f:
        verb = "resumed" if resumed else "started"
        f.write(f"# {verb} {time.strftime('%Y-%m-%d %H:%M:%S')} in {os.getcwd()}\n")
        f.write(command_line(argv) + "\n")
    name = (
        "versions.json" if not resumed else f"versions_resume_{time.strftime('%Y%m%d_%H%M%S')}.json"
    )
    atomic_write_text(run_dir / name, json.dumps(versions(), indent=2) + "\n")


class ResumableCSV:
    """``progress.csv`` that keeps earlier rows on resume (and adds new columns)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.keys: list[str] = []
        self.rows: list[dict[str, str]] = []
        if self.path.is_file():
            with self.path.open(newline="") as f:
                reader = csv.DictReader(f)
                self.keys = list(reader.fieldnames or [])
                self.rows = [dict(r) for r in reader]

    def append(self, key_values: Mapping[str, Any]) -> None:
        """One row (plain numbers and strings; other values are dropped), new columns added."""
        row = {
            k: str(v)
            for k, v in key_values.items()
            if isinstance(v, (int, float, str, np.integer, np.floating))
        }
        new = [k for k in row if k not in self.keys]
        self.rows.append(row)
        if new or not self.path.exists():
            self.keys.extend(sorted(new))
            tmp = self.path.with_name(f".{self.path.name}.tmp")
            with tmp.open("w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=self.keys)
                w.writeheader()
                w.writerows(self.rows)
            os.replace(tmp, self.path)
        else:
            with self.path.open("a", newline="") as f:
                csv.DictWriter(f, fieldnames=self.keys).writerow(row)

    def close(self) -> None:
        pass


def write_learning_curve(run_dir: Path) -> None:
    """``learning_curve.png`` from ``evaluations.jsonl`` (skipped without evaluations or
    matplotlib)."""
    from carshare_agents.curves import CurveError, learning_curve

    try:
        learning_curve(run_dir)
    except (ImportError, CurveError):
        pass


# ====================================================================== starting and resuming


def new_run_folder(out: str | os.PathLike) -> Path:
    """``out`` as the folder of a new run (``TrainingError`` if it holds anything)."""
    run_dir = Path(out)
    if run_dir.exists() and (not run_dir.is_dir() or any(run_dir.iterdir())):
        raise TrainingError(
            f"run folder '{run_dir}' already exists; continue it with --resume {run_dir},"
            " or choose another --out"
        )
    return run_dir


def check_resume(
    run_dir: str | os.PathLike,
    total_timesteps: int | None,
    overrides: Mapping[str, Any] | None,
) -> tuple[Path, dict[str, Any] | None]:
    """The run folder to resume and the overrides of its ``config.yaml`` (None: none)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise TrainingError(f"cannot resume: run folder '{run_dir}' does not exist")
    if not (run_dir / "config.yaml").is_file():
        raise TrainingError(
            f"cannot resume: '{run_dir}' is not a training run folder (no config.yaml)"
        )
    extra = dict(overrides or {})
    if total_timesteps is not None:
        extra["total_timesteps"] = int(total_timesteps)
    if "seed" in extra:
        raise TrainingError("cannot resume with another seed: the seed belongs to the run")
    return run_dir, extra or None


def resume_seed(seed: int, num_timesteps: int) -> int:
    """The seed of a run resumed at ``num_timesteps`` (torch, and the base of the episode
    seeds)."""
    return int(np.random.SeedSequence([int(seed), int(num_timesteps)]).generate_state(1)[0])


def best_so_far(run_dir: Path) -> float | None:
    """The best evaluated metric recorded in the run's ``evaluations.jsonl`` (None: none)."""
    best = None
    path = Path(run_dir) / "evaluations.jsonl"
    if path.is_file():
        for line in path.read_text().splitlines():
            if line.strip():
                row = json.loads(line)
                if row.get("best") is not None:
                    best = float(row["best"])
    return best


def complete_result(
    run_dir: Path,
    total_timesteps: int,
    done: int,
    last_checkpoint: Path,
    final_model: Path,
    best_model: Path,
) -> TrainResult:
    """The result of resuming a run that has already reached ``total_timesteps``."""
    log(
        f"'{run_dir}' is complete ({done:,} >= total_timesteps {total_timesteps:,});"
        " extend it with --total-timesteps N"
    )
    return TrainResult(
        run_dir=run_dir,
        num_timesteps=done,
        last_checkpoint=last_checkpoint,
        final_model=final_model,
        best_model=best_model if best_model.exists() else None,
        best_value=best_so_far(run_dir),
    )


# ====================================================================== metrics


def metric_value(entry: Mapping[str, Any], metric: str) -> float:
    """The mean over seeds of ``metric`` in one policy's ``metrics.json`` entry (nan if
    absent)."""
    head, _, tail = metric.partition(".")
    try:
        if metric in entry:
            node = entry[metric]
        elif head == "service":
            node = entry["service"][tail]
        else:
            node = entry["phases"][head][tail]
        value = node["mean"] if isinstance(node, Mapping) else node
        return float("nan") if value is None else float(value)
    except (KeyError, TypeError):
        return float("nan")


def is_better(value: float, best: float | None, mode: str) -> bool:
    if not math.isfinite(value):
        return False
    if best is None or not math.isfinite(best):
        return True
    return value < best if mode == "min" else value > best


def finite(x: float | None) -> float | None:
    """``x`` as a float, or None for None, nan and infinities (JSON has no nan)."""
    return float(x) if x is not None and math.isfinite(x) else None


def _nan(x: float | None) -> float:
    return float("nan") if x is None else float(x)


PAIRED_KEYS = (
    "n",
    "mean_diff",
    "ci95",
    "relative_change",
    "relative_ci95",
    "wins",
    "ties",
    "losses",
    "prob_improvement",
    "note",
)


class Evaluator:
    """Periodic evaluation of one start or resume of a run folder: ``evaluations.jsonl``, the
    best model, and the rule's episodes on the evaluation seeds (run once per session)."""

    def __init__(self, cfg: Any, env_cfg: CarShareConfig, run_dir: Path) -> None:
        self.cfg, self.env_cfg, self.run_dir = cfg, env_cfg, run_dir
        self.history_path = run_dir / "evaluations.jsonl"
        self.best: float | None = best_so_far(run_dir)
        self._baseline_results: list | None = None

    def promote(self, cand: Path) -> None:
        """The evaluated candidate becomes the run's best model (a zip or a folder)."""
        if cand.is_dir():
            copy_dir_atomic(cand, self.run_dir / "best_model")
        else:
            copy_atomic(cand, self.run_dir / "best_model.zip")

    def baseline_results(self) -> list:
        """The rule's (``evaluation.baseline``) episodes on the evaluation seeds."""
        from carshare_env.evaluation.runner import run_jobs

        ev = self.cfg.evaluation
        if ev.baseline is None:
            return []
        if self._baseline_results is None:
            self._baseline_results = run_jobs(
                self.env_cfg, [ev.baseline], list(ev.seeds), workers=1
            )
        return self._baseline_results

    def evaluate(self, cand: Path, step: int, logger: Any = None) -> dict:
        """The saved candidate ``cand`` through the evaluator (``run_jobs``, in process) on the
        held-out seeds, paired against ``evaluation.baseline`` on the same seeds; the row
        appended to ``evaluations.jsonl`` (and recorded in ``logger``: ``eval/*``)."""
        import torch as th
        from carshare_agents.validation import guard_verdict, paired_entry

        from carshare_env.evaluation.policy import policy_label
        from carshare_env.evaluation.runner import aggregate, run_jobs

        ev = self.cfg.evaluation
        rng = (th.get_rng_state(), np.random.get_state(), random.getstate())
        try:
            results = run_jobs(self.env_cfg, [str(cand)], list(ev.seeds), workers=1)
            rule = self.baseline_results()
        finally:
            th.set_rng_state(rng[0])
            np.random.set_state(rng[1])
            random.setstate(rng[2])
        label = policy_label(str(cand))
        metrics = aggregate(
            self.env_cfg,
            self.env_cfg.name,
            list(ev.seeds),
            rule + results,
            baseline=ev.baseline if rule else None,
        )
        entry = metrics["policies"][label]
        value = metric_value(entry, ev.metric)
        guard = None
        if ev.guard_metric is not None and rule:
            guard = guard_verdict(
                paired_entry(metrics.get("paired"), label, ev.guard_metric),
                ev.guard_metric,
                ev.guard_margin,
            )
        improved = is_better(value, self.best, ev.mode) and (guard is None or guard["passed"])
        if improved:
            self.promote(cand)
            self.best = value
        row = {
            "step": step,
            "metric": ev.metric,
            "value": finite(value),
            "best": finite(self.best),
            "improved": improved,
            "seeds": list(ev.seeds),
            "total_tasks": metric_value(entry, "total_tasks"),
            "phases": {p: {k: v["mean"] for k, v in d.items()} for p, d in entry["phases"].items()},
        }
        if rule:
            pair = paired_entry(metrics.get("paired"), label, ev.metric) or {}
            row["baseline"] = ev.baseline
            row["baseline_value"] = finite(
                metric_value(metrics["policies"][ev.baseline], ev.metric)
            )
            row["paired"] = {k: pair.get(k) for k in PAIRED_KEYS}
            if guard is not None:
                row["guard"] = guard
        with self.history_path.open("a") as f:
            f.write(json.dumps(row) + "\n")
        if logger is not None:
            self._record(logger, row, value, bool(rule))
        return row

    def _record(self, logger: Any, row: Mapping[str, Any], value: float, rule: bool) -> None:
        ev = self.cfg.evaluation
        logger.record(f"eval/{ev.metric}", value)
        if self.best is not None:
            logger.record(f"eval/best_{ev.metric}", self.best)
        logger.record("eval/total_tasks", row["total_tasks"])
        if rule:
            logger.record(f"eval/{ev.baseline}/{ev.metric}", _nan(row["baseline_value"]))
            logger.record(f"eval/paired_diff/{ev.metric}", _nan(row["paired"]["mean_diff"]))
            ci = row["paired"]["ci95"] or (None, None)
            logger.record(f"eval/paired_diff_lo/{ev.metric}", _nan(ci[0]))
            logger.record(f"eval/paired_diff_hi/{ev.metric}", _nan(ci[1]))
        for p, d in row["phases"].items():
            for k, v in d.items():
                logger.record(f"eval/{p}/{k}", float("nan") if v is None else v)


# ====================================================================== signals


class StopRequest:
    """SIGINT / SIGTERM: the first asks for a stop after the current unit of training, the
    second raises ``KeyboardInterrupt``."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict[int, Any] = {}

    def _handle(self, signum, frame) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum
        try:
            log(
                f"{signal.Signals(signum).name}: stopping after this step and saving a"
                " checkpoint (again to stop at once)"
            )
        except RuntimeError:  # re-entrant write: the signal arrived while stderr was written
            pass

    def __enter__(self) -> StopRequest:
        self._old = _install_signal_handler(self._handle)
        return self

    def __exit__(self, *exc) -> None:
        _restore_signal_handlers(self._old)
        self._old = {}


class SignalsIgnored:
    """Ignore SIGINT / SIGTERM while the last checkpoint is written."""

    def __enter__(self) -> SignalsIgnored:
        self._old = _install_signal_handler(signal.SIG_IGN)
        return self

    def __exit__(self, *exc) -> None:
        _restore_signal_handlers(self._old)


def _install_signal_handler(handler) -> dict[int, Any]:
    """Set ``handler`` for SIGINT and SIGTERM (main thread only); returns the previous
    handlers."""
    old: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, handler)
    return old


def _restore_signal_handlers(old: dict[int, Any]) -> None:
    for sig, handler in old.items():
        signal.signal(sig, handler)


# ====================================================================== the loop


class RunLoop:
    """One start or resume of a run folder (see the module docstring).

    An engine overrides :meth:`steps`, :meth:`learn` (train until :meth:`running` is false,
    calling :meth:`tick` after each unit), the ``save_*`` methods and the logging hooks; then
    :meth:`run` trains, handles signals and crashes, and writes the end of the run.
    """

    best_name = "best_model"  # the best model in the run folder (a zip or a folder)
    writes_learning_curve = True

    def __init__(
        self,
        cfg: Any,
        env_cfg: CarShareConfig,
        run_dir: Path,
        progress_every: int | None = None,
    ) -> None:
        self.cfg, self.env_cfg, self.run_dir = cfg, env_cfg, Path(run_dir)
        self.evaluator = Evaluator(cfg, env_cfg, self.run_dir)
        self.stop = StopRequest()
        self.every = {
            "checkpoint": cfg.checkpoint_every_steps,
            "evaluate": cfg.evaluation.every_steps if cfg.evaluation.seeds else 0,
            "progress": cfg.progress_every_steps if progress_every is None else progress_every,
        }
        self.next_at: dict[str, int | None] = {}
        self.eval_s = 0.0  # [s] wall time spent evaluating in this session
        self.last_eval: int | None = None  # the step of this session's last evaluation
        self.t0 = time.perf_counter()
        self.n0 = 0

    # ------------------------------------------------------------------ what an engine says

    def steps(self) -> int:
        """The run's step counter (agent-steps, over all models)."""
        raise NotImplementedError

    def learn(self) -> None:
        """Train while :meth:`running`, calling :meth:`tick` after each unit of training."""
        raise NotImplementedError

    def save_checkpoint(self) -> Path:
        """A checkpoint at the current step under ``checkpoints/``."""
        raise NotImplementedError

    def save_final(self) -> Path:
        """The final model (``final_model.zip`` or ``final_model/``)."""
        raise NotImplementedError

    def save_candidate(self) -> Path:
        """The current model saved under ``eval/`` for an evaluation."""
        raise NotImplementedError

    def eval_logger(self, final: bool) -> Any:
        """Where an evaluation records its ``eval/*`` scalars (``record(key, value)``)."""
        return None

    def progress_detail(self) -> str:
        """The engine's part of the progress line (after ``step N/total``)."""
        return ""

    def last_stats(self) -> Mapping[str, float]:
        """The latest episode statistics of training (``delivery_rate_tasks_per_min``, ...)."""
        return {}

    def time_fractions(self, wall_s: float) -> dict[str, float]:
        """The engine's shares of the session's wall time (``last_session`` in the summary)."""
        return {}

    def counters(self) -> dict[str, int]:
        """The engine's counters of the session (``last_session`` in the summary)."""
        return {}

    def close_loggers(self) -> None:
        """Close the loggers (after a crash)."""

    def finish_logging(self) -> None:
        """Write the loggers' last values and close them (at the end of a session)."""
        self.close_loggers()

    def done_notes(self) -> tuple[str, str]:
        """Additions to the ``done`` line: after ``N steps`` and after ``steps/s``."""
        return "", ""

    def summary(self, result: TrainResult) -> dict[str, Any]:
        """``summary.json``."""
        return {
            "num_timesteps": result.num_timesteps,
            "interrupted": result.interrupted,
            "best_metric": self.cfg.evaluation.metric,
            "primary_metric": self.cfg.primary_metric,
            "best_value": finite(result.best_value),
            "last_session": result.timing,
        }

    # ------------------------------------------------------------------ the loop

    @property
    def stopping(self) -> bool:
        """Whether a stop was requested (SIGINT / SIGTERM)."""
        return self.stop.signum is not None

    def running(self) -> bool:
        """Whether to train another unit: the budget is not spent and no stop was requested."""
        return self.steps() < self.cfg.total_timesteps and not self.stopping

    def _next_mark(self, every: int) -> int | None:
        return (self.steps() // every + 1) * every if every else None

    def _due(self, what: str) -> bool:
        at = self.next_at.get(what)
        if at is None or self.steps() < at:
            return False
        self.next_at[what] = self._next_mark(self.every[what])
        return True

    def tick(self) -> None:
        """After a unit of training: the checkpoint, evaluation and progress line now due."""
        if self.stopping:
            return
        if self._due("checkpoint"):
            self.save_checkpoint()
        if self._due("evaluate"):
            self.evaluate()
        if self._due("progress"):
            print(self.progress_line(), file=sys.stderr, flush=True)

    def evaluate(self, final: bool = False) -> dict:
        """The current model through the :class:`Evaluator` (its row of ``evaluations.jsonl``)."""
        t0 = time.perf_counter()
        step = self.steps()
        row = self.evaluator.evaluate(self.save_candidate(), step, self.eval_logger(final))
        self.eval_s += time.perf_counter() - t0
        self.last_eval = step
        return row

    def progress_line(self) -> str:
        msg = f"{LOG_PREFIX} step {self.steps():,}/{self.cfg.total_timesteps:,}"
        msg += self.progress_detail()
        last = self.last_stats()
        if "delivery_rate_tasks_per_min" in last:
            msg += (
                f"  delivery {last['delivery_rate_tasks_per_min']:.2f} tasks/min"
                f"  mean AoI {last.get('mean_aoi_s', float('nan')):.1f} s"
            )
        if self.evaluator.best is not None:
            msg += f"  best {self.cfg.evaluation.metric} {self.evaluator.best:.3g}"
        return msg

    def run(self) -> TrainResult:
        """Train to ``total_timesteps`` or a stop; save, evaluate and summarise the session."""
        self.t0 = time.perf_counter()
        self.n0 = self.steps()
        self.next_at = {what: self._next_mark(every) for what, every in self.every.items()}
        interrupted, signum = False, None
        try:
            with self.stop:
                self.learn()
                signum = self.stop.signum
                interrupted = signum is not None
        except KeyboardInterrupt:
            interrupted, signum = True, self.stop.signum or signal.SIGINT
        except Exception:  # a crash: keep what was learned, then re-raise
            with SignalsIgnored():
                try:
                    path = self.save_checkpoint()
                    log(
                        f"training failed at step {self.steps():,}; checkpoint {path};"
                        f" continue with --resume {self.run_dir}"
                    )
                except Exception:  # noqa: BLE001  the original error matters more
                    pass
                self.close_loggers()
            raise
        return self._finish(interrupted, signum)

    def _finish(self, interrupted: bool, signum: int | None) -> TrainResult:
        wall = time.perf_counter() - self.t0
        steps = self.steps()
        result = TrainResult(
            run_dir=self.run_dir,
            num_timesteps=steps,
            interrupted=interrupted,
            signum=int(signum) if signum is not None else None,
        )
        with SignalsIgnored():
            result.last_checkpoint = self.save_checkpoint()
            if interrupted:
                log(
                    f"interrupted at step {steps:,}; checkpoint {result.last_checkpoint};"
                    f" continue with --resume {self.run_dir}"
                )
            else:
                result.final_model = self.save_final()
                if self.cfg.evaluation.seeds and self.last_eval != steps:
                    self.evaluate(final=True)
            result.timing = {
                "wall_s": wall,
                "steps": steps - self.n0,
                "steps_per_s": (steps - self.n0) / max(wall, 1e-9),
                **self.time_fractions(wall),
                "eval_fraction": self.eval_s / max(wall, 1e-9),
                **self.counters(),
            }
            self.finish_logging()
            best = self.run_dir / self.best_name
            result.best_model = best if best.exists() else None
            result.best_value = self.evaluator.best
            summary = self.summary(result)
            atomic_write_text(self.run_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
            if self.writes_learning_curve:
                write_learning_curve(self.run_dir)
        if not interrupted:
            after_steps, after_rate = self.done_notes()
            log(
                f"done: {steps:,} steps{after_steps} in {wall:.0f} s"
                f" ({result.timing['steps_per_s']:.0f} steps/s{after_rate});"
                f" outputs in {self.run_dir}/"
            )
        return result
