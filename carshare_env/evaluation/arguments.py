"""What the command lines share: a parser whose errors are one line and whose ``--help`` shows
every default, and the reading of the seed flags.

:class:`CommandParser` is an ``argparse.ArgumentParser`` that reports a bad flag in one stderr
line (``carshare-evaluate: error: argument --engine: invalid choice: 'x' ...``) instead of the
usage block and the line, appends ``(default: ...)`` to every option whose help does not state
its default already, and takes flags only spelled out in full. :func:`seed_count` and
:func:`first_seed` read ``--seeds`` (a number of seeds) and ``--seed-offset`` (the first seed),
and answer a range or a list of seeds with the flags that say it (``--seeds 0-4``: use
``--seeds 5 --seed-offset 0``); :func:`training_seed` reads ``train.py --seed``.
"""

from __future__ import annotations

import argparse
import re

from carshare_env.config import ConfigError

# "0-4", "0..4", "0–4": an inclusive range of seeds; "0,1,2": a list of them
_RANGE = re.compile(r"\s*(\d+)\s*(?:-|\.\.|–)\s*(\d+)\s*")
_LIST = re.compile(r"\s*\d+\s*(?:,\s*\d+\s*)+")


class DefaultsHelpFormatter(argparse.HelpFormatter):
    """``--help`` with ``(default: X)`` after every option that has a default its help does not
    state (flags that are off by default and options without a default are left as they are)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        shown = "default" in text.lower()
        default = action.default
        unset = default is None or default is False or default == [] or default == ""
        if shown or unset or default is argparse.SUPPRESS or not action.option_strings:
            return text
        return f"{text} (default: %(default)s)"


class CommandParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` with one-line errors (exit 2) and the defaults in ``--help``.

    Flags are spelled out (no abbreviations: ``--tune-s`` is not ``--tune-seeds``), so that a
    command can tell from its command line which flags were given."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", DefaultsHelpFormatter)
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (--help lists the flags)\n")


def parse_args(parser: argparse.ArgumentParser, argv) -> tuple[argparse.Namespace | None, int]:
    """``parser.parse_args(argv)``, or ``(None, exit code)`` where argparse exits (a bad flag:
    2, its line printed; ``--help``: 0), so that ``main()`` returns the code instead of raising."""
    try:
        return parser.parse_args(argv), 0
    except SystemExit as exc:
        return None, int(exc.code or 0)


def one_line(exc: BaseException) -> str:
    """An error's message on one line (a config error lists each bad field on a line of its own:
    they are joined with ``; ``), for a command's single stderr line."""
    head, *rest = str(exc).splitlines() or [""]
    rest = [line.strip() for line in rest if line.strip()]
    return head + (" " + "; ".join(rest) if rest else "")


def given(argv, flag: str) -> bool:
    """Whether ``flag`` is on the command line ``argv`` (``--flag value`` or ``--flag=value``)."""
    return any(a == flag or a.startswith(flag + "=") for a in argv)


def _as_seeds(text: str) -> list[int] | None:
    """The seeds a range (``0-4``) or a list (``0,1,2``) names, or None for anything else."""
    m = _RANGE.fullmatch(text)
    if m:
        first, last = int(m.group(1)), int(m.group(2))
        return list(range(first, last + 1)) if last >= first else None
    if _LIST.fullmatch(text):
        return [int(s) for s in text.split(",")]
    return None


def _hint(seeds: list[int] | None, text: str, suite: bool) -> str:
    if suite:
        return "; with --suite, --seeds N runs the first N seeds of each task's test range"
    if not seeds:
        return "; e.g. --seeds 5 --seed-offset 0 runs seeds 0-4"
    if seeds == list(range(seeds[0], seeds[0] + len(seeds))):
        return f"; for seeds {text.strip()} use --seeds {len(seeds)} --seed-offset {seeds[0]}"
    return (
        "; the evaluator runs consecutive seeds: --seeds N --seed-offset FIRST runs FIRST,"
        " FIRST + 1, ..., FIRST + N - 1"
    )


def seed_count(text: str, suite: bool = False) -> int:
    """``--seeds``: a number of seeds (>= 1); a ConfigError names the flag and the value.

    ``suite``: the suite's reading (the first N seeds of each task's test range), for the hint.
    """
    try:
        n = int(text)
    except ValueError:
        raise ConfigError(
            f"--seeds is a number of seeds, got {text!r}{_hint(_as_seeds(text), text, suite)}"
        ) from None
    if n < 1:
        raise ConfigError(f"--seeds must be >= 1 (the number of seeds), got {n}")
    return n


def first_seed(text: str) -> int:
    """``--seed-offset``: the first seed (>= 0); a ConfigError names the flag and the value."""
    try:
        n = int(text)
    except ValueError:
        raise ConfigError(
            f"--seed-offset is the first seed, got {text!r}"
            f"{_hint(_as_seeds(text), text, suite=False)}"
        ) from None
    if n < 0:
        raise ConfigError(f"--seed-offset must be >= 0 (seeds are non-negative), got {n}")
    return n


def count(text: str, flag: str, what: str, hint: str = "") -> int:
    """Another count flag (``--tune-seeds``, ``--video``): an int, else a ConfigError saying
    what ``flag`` counts (``what``), with ``hint``; the flag's own bounds are checked where it
    is used."""
    try:
        return int(text)
    except ValueError:
        raise ConfigError(f"{flag} is {what}, got {text!r}{hint}") from None


def training_seed(text: str | None) -> int | None:
    """``train.py --seed``: one training seed (>= 0), or None; a ConfigError names the flag."""
    if text is None:
        return None
    try:
        n = int(text)
    except ValueError:
        seeds = _as_seeds(text)
        hint = (
            f"; train once per seed, each into its own folder (--seed {seeds[0]} --out"
            f" runs/NAME_seed{seeds[0]}, then --seed {seeds[1]} ...)"
            if seeds and len(seeds) > 1
            else ""
        )
        raise ConfigError(f"--seed is one training seed, got {text!r}{hint}") from None
    if n < 0:
        raise ConfigError(f"--seed must be >= 0 (seeds are non-negative), got {n}")
    return n


__all__ = [
    "CommandParser",
    "DefaultsHelpFormatter",
    "count",
    "first_seed",
    "given",
    "one_line",
    "parse_args",
    "seed_count",
    "training_seed",
]
