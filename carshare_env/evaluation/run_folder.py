"""An evaluation's output folder: never silently overwritten, and resumable.

:func:`prepare_out_dir` is the one check every command that writes results runs on its
``--out`` folder (the evaluator, and commands built on it, with the same flag names):

- a new or empty folder (or one with files of nobody's results) is used as it is;
- a folder that already holds results is refused, unless
  - ``--overwrite``: start clean; the evaluator's own outputs there (metrics, CSVs, figures,
    videos, sweep sub-runs, finished episodes) are removed first, so no stale figure of
    another run stays beside the new ones; other files are left alone;
  - ``--resume``: keep the finished episodes (``episodes/``, one JSON file per policy and
    seed, written as each episode ends) and run only the missing ones; the resolved config
    must be the one the folder was started with.

:func:`add_out_arguments` adds the three flags to a parser; :class:`EpisodeStore` reads and
writes the finished episodes.
"""

from __future__ import annotations

import argparse
import json
import shutil
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

from carshare_env.config import CarShareConfig, ConfigError, dotted_items

# what the evaluator writes into an output folder (files, globs and folders)
RESULT_FILES = (
    "metrics.json",
    "metrics.csv",
    "timeseries.csv",
    "tasks.csv",
    "requests.csv",
    "summary.md",
    "config.yaml",
    "command.txt",
    "sweep.json",
    "tune.json",
)
RESULT_GLOBS = ("*.png",)
RESULT_DIRS = ("videos", "episodes")
EPISODES = "episodes"


def add_out_arguments(ap: argparse.ArgumentParser, default: str) -> None:
    """``--out``, ``--overwrite`` and ``--resume``, with the same names and help in every command
    that writes results (pass the parsed values to :func:`prepare_out_dir`)."""
    ap.add_argument(
        "--out",
        default=default,
        help="output folder; one that holds results is refused, unless --overwrite or --resume",
    )
    ap.add_argument(
        "--overwrite",
        action="store_true",
        help="--out holds results: remove them (metrics, CSVs, figures, videos) and start clean",
    )
    ap.add_argument(
        "--resume",
        action="store_true",
        help="--out holds results: keep its finished episodes and run only the missing ones",
    )


def _is_sub_run(p: Path) -> bool:
    """A sweep's sub-run folder (``key=value``) that holds results."""
    return p.is_dir() and "=" in p.name and bool(results_in(p))


def results_in(out: Path) -> list[Path]:
    """The evaluator's outputs in ``out`` (empty if there are none, or no folder)."""
    out = Path(out)
    if not out.is_dir():
        return []
    found = [out / f for f in RESULT_FILES if (out / f).is_file()]
    for pattern in RESULT_GLOBS:
        found += sorted(out.glob(pattern))
    found += [
        out / d
        for d in RESULT_DIRS
        if (out / d).is_dir() and (d != EPISODES or any((out / d).glob("*_seed*.json")))
    ]
    found += sorted(p for p in out.iterdir() if _is_sub_run(p))
    return found


def prepare_out_dir(
    out: str | Path,
    overwrite: bool = False,
    resume: bool = False,
    results: Callable[[Path], list[Path]] = results_in,
    what: str = "results",
) -> Path:
    """Check (and with ``overwrite`` clean) the output folder; returns it, created.

    ``results`` lists the outputs a command writes into the folder (the evaluator's by default;
    the suite passes its own), ``what`` names them in the error. Raises :class:`ConfigError` for
    a folder that holds such outputs when neither flag is given, for both flags at once, or for
    an ``out`` that is a file. ``overwrite`` removes only those outputs."""
    out = Path(out)
    if overwrite and resume:
        raise ConfigError(
            "--overwrite and --resume exclude each other: start clean, or keep finished results"
        )
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out '{out}' is a file, not a folder")
    found = results(out)
    if found and not (overwrite or resume):
        shown = ", ".join(p.name for p in found[:4]) + (
            f" and {len(found) - 4} more" if len(found) > 4 else ""
        )
        raise ConfigError(
            f"--out '{out}' already holds {what} ({shown}); pass --overwrite to start clean"
            " (removes them), --resume to keep the finished episodes and run the rest, or choose"
            " another folder"
        )
    try:
        if overwrite:
            for p in found:
                shutil.rmtree(p) if p.is_dir() else p.unlink()
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # a file on the path, no permission, a read-only disk
        raise ConfigError(f"--out '{out}' cannot be written: {exc.strerror or exc}") from None
    return out


class EpisodeStore:
    """Finished episodes of a run folder, ``<out>/episodes/<n>.json`` (see the module docstring)."""

    def __init__(self, out: str | Path, cfg: CarShareConfig) -> None:
        self.root = Path(out) / EPISODES
        self.cfg_json = cfg.model_dump(mode="json")

    def start(self, resume: bool) -> None:
        """Create the store; on ``resume`` check that it was made with the same config."""
        path = self.root / "config.json"
        if resume and path.is_file():
            theirs = dotted_items(json.loads(path.read_text()))
            mine = dotted_items(self.cfg_json)
            diff = sorted(
                k
                for k in set(mine) | set(theirs)
                if mine.get(k, "<unset>") != theirs.get(k, "<unset>")
            )
            if diff:
                shown = ", ".join(
                    f"{k} ({theirs.get(k, '<unset>')!r} there, {mine.get(k, '<unset>')!r} now)"
                    for k in diff[:4]
                )
                raise ConfigError(
                    f"--resume: '{self.root.parent}' was started with another config: {shown}"
                    + (f" and {len(diff) - 4} more" if len(diff) > 4 else "")
                    + "; use --overwrite or another --out"
                )
        elif not resume and self.root.is_dir():
            shutil.rmtree(
                self.root
            )  # a fresh run: no episode of an earlier one may be resumed later
        self.root.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.cfg_json, sort_keys=True))

    def _file(self, label: str, seed: int) -> Path:
        safe = "".join(c if c.isalnum() or c in "_.=-" else "_" for c in label)
        return self.root / f"{safe}_seed{int(seed)}.json"

    def load(self, label: str, seed: int) -> dict | None:
        """A finished episode's fields (``EpisodeResult`` as a dict), or None."""
        path = self._file(label, seed)
        if not path.is_file():
            return None
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError):
            return None  # a file cut short by a crash: the episode runs again
        if data.get("policy") != label or data.get("seed") != int(seed):
            return None
        return data

    def save(self, result: Any) -> None:
        path = self._file(result.policy, result.seed)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(asdict(result)))
        tmp.replace(path)  # never a half-written episode
