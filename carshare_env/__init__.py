"""carshare-env: a learning environment for digital-twin-empowered cooperative autonomous
car-sharing.

    import carshare_env
    env = carshare_env.parallel_env()            # PettingZoo parallel API, one agent per CAV
    aec = carshare_env.env()                     # the AEC view
    single = gymnasium.make("carshare_env/CarShare-v1")   # cav_0 learns, others autopilot
    carshare_env.save_snapshot(env, "warm.pkl")  # a state snapshot, for another process
    env.load_state_dict(carshare_env.load_snapshot("warm.pkl"))

Importing the package registers every id of :data:`ENV_IDS` in Gymnasium's registry (the
single-agent view) and in PettingZoo's (parallel and AEC), idempotently. ``CarShare-v1``
(:data:`ENV_ID`) takes today's defaults; ``CarShare-v0`` keeps the v0 infos and mask
placement (``env.infos: full``, ``env.action_mask: both``). PettingZoo < 1.27 has no
registry: then only Gymnasium's ids exist, and a warning says so once.
"""

from __future__ import annotations

import os
from functools import partial
from pathlib import Path
from typing import Any

from carshare_env.config import CarShareConfig, ConfigError, load_config

__version__ = "0.1.0"

ENV_ID = "carshare_env/CarShare-v1"  # the newest id
# registered id -> keyword arguments of parallel_env() / env() / the single-agent view, deep-merged
# under the caller's (a scenario name goes under "scenario"); add ids here
ENV_IDS: dict[str, dict[str, Any]] = {
    "carshare_env/CarShare-v0": {"env": {"infos": "full", "action_mask": "both"}},
    ENV_ID: {},
}


def parallel_env(
    scenario: str = "paper_campus",
    config: CarShareConfig | dict | None = None,
    render_mode: str | None = None,
    max_cycles: int | None = None,
    **overrides: Any,
):
    """The PettingZoo parallel env (see :class:`carshare_env.envs.CarShareParallelEnv`)."""
    from carshare_env.envs.parallel import CarShareParallelEnv

    return CarShareParallelEnv(scenario, config, render_mode, max_cycles, **overrides)


def env(
    scenario: str = "paper_campus",
    config: CarShareConfig | dict | None = None,
    render_mode: str | None = None,
    max_cycles: int | None = None,
    **overrides: Any,
):
    """The PettingZoo AEC view of :func:`parallel_env` (through ``parallel_to_aec``)."""
    from pettingzoo.utils.conversions import parallel_to_aec

    return parallel_to_aec(parallel_env(scenario, config, render_mode, max_cycles, **overrides))


def save_snapshot(source: Any, path: str | os.PathLike) -> Path:
    """Save a state snapshot to the file ``path``, atomically; returns the path.

    ``source`` is an env (:func:`parallel_env`, the single-agent view, or a Gymnasium
    wrapper around one), a core ``Simulator``, or the dict that their ``state_dict()``
    returned. The file is a pickle of that dict (``pickle.load`` reads it, as it reads a
    ``pickle.dump`` of a ``state_dict()``) followed by its SHA-256; it is written into a
    temporary file beside ``path`` and renamed over it, so ``path`` holds the old file or the
    whole new one, never a part. A ``ValueError`` in one line if ``source`` is no snapshot or
    the file cannot be written. Load it with :func:`load_snapshot`."""
    from carshare_env.core import snapshot

    return snapshot.write_file(source if isinstance(source, dict) else _state_of(source), path)


def load_snapshot(path: str | os.PathLike) -> dict[str, Any]:
    """The snapshot dict in the file ``path`` (from :func:`save_snapshot`, or a ``pickle.dump``
    of a ``state_dict()``), for the ``load_state_dict()`` of an env built from the same config:
    ``env.load_state_dict(carshare_env.load_snapshot(path))``.

    A ``ValueError`` in one line for a file that is missing, damaged or truncated (its
    checksum is checked before anything is unpickled), not a snapshot, or of another format
    version. Unpickling runs code that the file names: load only files you trust (your own).
    """
    from carshare_env.core import snapshot

    return snapshot.read_file(path)


def _state_of(source: Any) -> dict[str, Any]:
    """The ``state_dict()`` of an env, a Gymnasium wrapper around one, or a Simulator."""
    from carshare_env.core import snapshot

    if hasattr(source, "agent_iter"):  # PettingZoo's AEC API
        raise snapshot.SnapshotError(
            "the AEC view (carshare_env.env()) has no snapshot of its own turn state: save the"
            " parallel env's (carshare_env.parallel_env())"
        )
    take = getattr(source, "state_dict", None)
    if take is None:  # a Gymnasium wrapper forwards no attributes: its unwrapped env has it
        take = getattr(getattr(source, "unwrapped", None), "state_dict", None)
    if take is None:
        raise snapshot.SnapshotError(
            f"cannot save {snapshot.described(source)} as a snapshot: save an env, a Simulator"
            " or what their state_dict() returns"
        )
    return take()


def _make(kind: str, preset: dict[str, Any], *args: Any, **kwargs: Any):
    """A registered id's entry point (as a ``functools.partial``, so specs pickle): builds ``kind``
    (parallel, aec, single) with the id's ``preset`` deep-merged under the caller's kwargs."""
    from carshare_env.config import deep_merge

    kw = deep_merge(preset, kwargs)
    if kind == "parallel":
        return parallel_env(*args, **kw)
    if kind == "aec":
        return env(*args, **kw)
    from carshare_env.envs.single_agent import CarShareSingleAgentEnv

    return CarShareSingleAgentEnv(*args, **kw)


def _register() -> None:
    import gymnasium
    import pettingzoo

    reg = getattr(pettingzoo, "register", None)
    if reg is None:  # pettingzoo < 1.27 (e.g. under AgileRL) has no registry
        import warnings

        warnings.warn(
            f"pettingzoo {getattr(pettingzoo, '__version__', '?')} has no registry (it came in"
            f" 1.27): the ids {', '.join(ENV_IDS)} are registered in Gymnasium only; use"
            " carshare_env.parallel_env()",
            stacklevel=3,
        )
    for env_id, preset in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=partial(_make, "single", preset))
        if reg is None:
            continue
        if env_id not in pettingzoo.parallel_registry:
            reg("parallel", env_id, entry_point=partial(_make, "parallel", preset))
        if env_id not in pettingzoo.aec_registry:
            reg("aec", env_id, entry_point=partial(_make, "aec", preset))


_register()


def _register_tasks() -> None:  # the benchmark's task ids (carshare_env.benchmark.TASKS)
    from carshare_env.benchmark import register_tasks

    register_tasks()


_register_tasks()

__all__ = [
    "CarShareConfig",
    "ConfigError",
    "ENV_ID",
    "ENV_IDS",
    "env",
    "load_config",
    "load_snapshot",
    "parallel_env",
    "save_snapshot",
    "__version__",
]
