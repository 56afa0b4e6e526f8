"""Episodes done, on stderr, in one style for every evaluator command (a run, a sweep, a tune,
a suite).

On a terminal the count is a bar redrawn in place (the suite's is tqdm's when the eval extra
is installed). When stderr is a pipe or a file (a log, CI), every finished episode is one
plain line, ``carshare-evaluate: 3/12 episodes done (label)``, and no ``\\r`` is written, so a
log shows the progress as it happened, line by line.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import TextIO

BAR_WIDTH = 30


def is_terminal(stream: TextIO) -> bool:
    """Whether ``stream`` is a terminal (a stream without ``isatty`` is not)."""
    try:
        return bool(getattr(stream, "isatty", lambda: False)())
    except ValueError:  # a closed stream
        return False


def print_progress(done: int, total: int, label: str | None = None, stream=None) -> None:
    """One progress report: ``done`` of ``total`` episodes, the last one's ``label`` if given."""
    stream = sys.stderr if stream is None else stream
    suffix = f" ({label})" if label else ""
    if is_terminal(stream):
        bar = "#" * int(BAR_WIDTH * done / total)
        print(
            f"\r[{bar:<{BAR_WIDTH}}] {done}/{total} episodes{suffix}\x1b[K",
            end="\n" if done == total else "",
            file=stream,
            flush=True,
        )
    else:
        print(f"carshare-evaluate: {done}/{total} episodes done{suffix}", file=stream, flush=True)


def episode_counter(total: int, stream=None) -> Callable[[str], None]:
    """A callable to call once per finished episode with its label: a tqdm bar on a terminal
    (when tqdm is installed), else :func:`print_progress`'s bar or lines."""
    stream = sys.stderr if stream is None else stream
    tqdm = None
    if is_terminal(stream):
        try:
            from tqdm import tqdm
        except ImportError:
            tqdm = None
    if tqdm is not None:
        bar = tqdm(total=total, unit="episode", file=stream, dynamic_ncols=True)

        def step(label: str) -> None:
            bar.set_postfix_str(label, refresh=False)
            bar.update(1)
            if bar.n >= total:
                bar.close()

        return step
    done = [0]

    def count(label: str) -> None:
        done[0] += 1
        print_progress(done[0], total, label, stream)

    return count


__all__ = ["episode_counter", "is_terminal", "print_progress"]
