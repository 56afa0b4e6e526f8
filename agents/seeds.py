"""Episode seeds of training runs, and the seed ranges of benchmark tasks.

A benchmark task (a scenario with a ``task:`` section) declares three disjoint seed ranges:
``train`` (what training draws its episodes from, and only from), ``validation`` (learning
curves and checkpoint selection) and ``test`` (the reported numbers). The trainer's episode
seeds are a function of the run seed alone: episode ``e`` of env copy ``c`` of a run with
base seed ``b`` resets with

- on a task: ``start + X mod (stop - start)``, where ``X`` is a 128-bit number drawn by
  ``SeedSequence([b, c, e])`` and ``[start, stop)`` is ``task.seeds.train``. The seeds are
  full-width (a train range of 2**63 seeds is used whole; the modulo bias is below 2**-64)
  and never fall in the validation or test range;
- on a scenario without a task: the 32-bit value ``SeedSequence([b, c, e]).generate_state(1)[0]``,
  the stream of earlier releases, kept so that runs from before (the shipped checkpoint's
  among them) reproduce from their command.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from carshare_env.config import CarShareConfig

SeedRange = tuple[int, int]  # [start, stop)


def range_seed(entropy: Sequence[int], start: int, stop: int) -> int:
    """A seed in ``[start, stop)`` drawn deterministically from ``SeedSequence(entropy)`` (128
    bits)."""
    if not 0 <= start < stop:
        raise ValueError(f"a seed range needs 0 <= start < stop, got [{start}, {stop})")
    hi, lo = (
        int(w)
        for w in np.random.SeedSequence([int(e) for e in entropy]).generate_state(2, np.uint64)
    )
    return int(start) + ((hi << 64) | lo) % (int(stop) - int(start))


def legacy_seed(entropy: Sequence[int]) -> int:
    """The 32-bit seed of scenarios without a task (the stream of earlier releases)."""
    return int(np.random.SeedSequence([int(e) for e in entropy]).generate_state(1)[0])


def train_range(cfg: CarShareConfig) -> SeedRange | None:
    """``task.seeds.train`` as ``(start, stop)``, or None on a scenario without a task."""
    if cfg.task is None:
        return None
    r = cfg.task.seeds.train
    return int(r.start), int(r.stop)


def validation_seeds(cfg: CarShareConfig, n: int) -> list[int]:
    """The first ``n`` seeds of ``task.seeds.validation`` (all of it if it holds fewer)."""
    if cfg.task is None:
        raise ValueError("validation seeds need a scenario with a task: section")
    r = cfg.task.seeds.validation
    return list(r.seeds(min(int(n), r.stop - r.start)))


def range_of(cfg: CarShareConfig, seed: int) -> str | None:
    """Which of the task's ranges holds ``seed`` (train / validation / test), or None."""
    if cfg.task is None:
        return None
    for name in ("train", "validation", "test"):
        r = getattr(cfg.task.seeds, name)
        if r.start <= seed < r.stop:
            return name
    return None
