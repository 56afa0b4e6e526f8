"""carshare-env: a learning environment for digital-twin-empowered cooperative autonomous car-sharing.

    import carshare_env
    env = carshare_env.parallel_env()            # PettingZoo parallel API, one agent per CAV
    aec = carshare_env.env()                     # the AEC view
    single = gymnasium.make("carshare_env/CarShare-v0")   # cav_0 learns, others autopilot

Importing the package registers ``carshare_env/CarShare-v0`` in Gymnasium's registry (the
single-agent view) and in PettingZoo's (parallel and AEC), idempotently.
"""

from __future__ import annotations

from typing import Any

from carshare_env.config import CarShareConfig, ConfigError, load_config

__version__ = "0.1.0"

ENV_ID = "carshare_env/CarShare-v0"


def parallel_env(
    scenario: str = "paper_campus", config: CarShareConfig | dict | None = None, render_mode: str | None = None,
    max_cycles: int | None = None, **overrides: Any,
):
    """The PettingZoo parallel env (see :class:`carshare_env.envs.CarShareParallelEnv`)."""
    from carshare_env.envs.parallel import CarShareParallelEnv

    return CarShareParallelEnv(scenario, config, render_mode, max_cycles, **overrides)


def env(
    scenario: str = "paper_campus", config: CarShareConfig | dict | None = None, render_mode: str | None = None,
    max_cycles: int | None = None, **overrides: Any,
):
    """The PettingZoo AEC view of :func:`parallel_env` (through ``parallel_to_aec``)."""
    from pettingzoo.utils.conversions import parallel_to_aec

    return parallel_to_aec(parallel_env(scenario, config, render_mode, max_cycles, **overrides))


def _register() -> None:
    import gymnasium

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="carshare_env.envs.single_agent:CarShareSingleAgentEnv")
    try:
        import pettingzoo
    except ImportError:  # pragma: no cover - pettingzoo is a core dependency
        return
    reg = getattr(pettingzoo, "register", None)
    if reg is None:  # pettingzoo < 1.27 has no registry
        return
    if ENV_ID not in pettingzoo.parallel_registry:
        reg("parallel", ENV_ID, entry_point="carshare_env:parallel_env")
    if ENV_ID not in pettingzoo.aec_registry:
        reg("aec", ENV_ID, entry_point="carshare_env:env")


_register()


def _register_tasks() -> None:  # the benchmark's task ids (carshare_env.benchmark.TASKS)
    from carshare_env.benchmark import register_tasks

    register_tasks()


_register_tasks()

__all__ = ["CarShareConfig", "ConfigError", "ENV_ID", "env", "load_config", "parallel_env", "__version__"]
