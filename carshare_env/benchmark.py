"""Benchmark suites: named, versioned lists of task scenarios.

A task is a shipped scenario with a ``task:`` section (:class:`carshare_env.config.TaskConfig`):
its registry id, version, the three disjoint seed ranges (train / validation / test) and the
beta tuned for ``aoi_shortest_path`` on train seeds. A suite is a tuple of such scenario names.
"""

from __future__ import annotations

from carshare_env.config import CarShareConfig, ConfigError, load_config

# suite name -> task scenario names (each a shipped scenario with a `task:` section)
SUITES: dict[str, tuple[str, ...]] = {}

# task id -> scenario name, of every shipped task (registered on import; see register_tasks)
TASKS: dict[str, str] = {}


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


def task_scenarios() -> dict[str, str]:
    """Task id -> scenario name of every shipped scenario with a ``task:`` section."""
    from carshare_env.config import scenario_names

    out = {}
    for name in scenario_names():
        cfg = load_config(name)
        if cfg.task is not None:
            out[cfg.task.id] = name
    return out


def register_tasks() -> None:
    """Register every shipped task id (e.g. ``carshare_env/Campus-Incidents-v0``) in Gymnasium's
    registry (the single-agent view) and PettingZoo's (parallel and AEC), idempotently; each id
    makes its scenario: ``pettingzoo.make("parallel", task_id)`` is ``parallel_env(scenario)``."""
    import gymnasium

    TASKS.update(task_scenarios())
    try:
        import pettingzoo
    except ImportError:  # pragma: no cover - pettingzoo is a core dependency
        pettingzoo = None
    reg = getattr(pettingzoo, "register", None)
    for task_id, name in TASKS.items():
        if task_id not in gymnasium.registry:
            gymnasium.register(id=task_id, entry_point="carshare_env.envs.single_agent:CarShareSingleAgentEnv",
                               kwargs={"scenario": name})
        if reg is None:  # pettingzoo < 1.27 has no registry
            continue
        if task_id not in pettingzoo.parallel_registry:
            reg("parallel", task_id, entry_point="carshare_env:parallel_env", kwargs={"scenario": name})
        if task_id not in pettingzoo.aec_registry:
            reg("aec", task_id, entry_point="carshare_env:env", kwargs={"scenario": name})
