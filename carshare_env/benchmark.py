"""Benchmark suites: named, versioned lists of task scenarios.

A task is a shipped scenario with a ``task:`` section (:class:`carshare_env.config.TaskConfig`):
its registry id, version, the three disjoint seed ranges (train / validation / test) and the
beta tuned for ``aoi_shortest_path`` on train seeds. A suite is a tuple of such scenario names.
"""

from __future__ import annotations

from carshare_env.config import CarShareConfig, ConfigError, load_config

# suite name -> task scenario names (each a shipped scenario with a `task:` section)
SUITES: dict[str, tuple[str, ...]] = {}


def suite_names() -> list[str]:
    return sorted(SUITES)


def suite_tasks(suite: str) -> list[tuple[str, CarShareConfig]]:
    """The (scenario name, config) of every task of ``suite``, in suite order."""
    if suite not in SUITES:
        raise ConfigError(f"unknown benchmark suite {suite!r}; known: {suite_names()}")
    out = []
    for name in SUITES[suite]:
        cfg = load_config(name)
        if cfg.task is None:
            raise ConfigError(f"scenario {name!r} of suite {suite!r} has no 'task:' section")
        out.append((name, cfg))
    return out
