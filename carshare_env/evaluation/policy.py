"""The policy protocol that baselines and trained agents share, and the policy registry.

A policy answers SB3's ``predict(observation, state, episode_start, deterministic)`` on a
batch of agents' observations (``{"observation": (m, D), "action_mask": (m, A)}``) and
returns ``(actions (m,), state)``. The evaluator also passes ``env=`` (the running
:class:`~carshare_env.envs.CarShareParallelEnv`, whose ``sim`` holds the twin) and
``agents=`` (the agent names of the rows), so that analytic policies can read the twin;
a trained policy ignores them.

The registry maps names to factories. ``carshare_env`` never imports ``baselines`` or
``agents``: they fill the registry when imported (the repo's ``evaluate.py`` imports both;
installed plugins are found through the ``carshare_env.policies`` entry-point group).
Checkpoint loaders plug in the same way (:func:`register_checkpoint_loader`), so the
evaluator imports no training code.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Policy(Protocol):
    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
        **kwargs: Any,
    ) -> tuple[np.ndarray, Any]: ...


class PolicyError(ValueError):
    """An unknown policy name, a duplicate, or a checkpoint nobody can load."""


_POLICIES: dict[str, Callable[..., Policy]] = {}
_LOADERS: list[tuple[str, Callable[[Path], bool], Callable[[Path], Policy]]] = []
_PLUGINS_LOADED = False


def register_policy(name: str, factory: Callable[..., Policy]) -> None:
    """Register a policy factory under ``name`` (idempotent for the same factory)."""
    if (
        name in _POLICIES
        and _POLICIES[name] is not factory
        and getattr(_POLICIES[name], "__qualname__", None)
        != getattr(factory, "__qualname__", object())
    ):
        raise PolicyError(f"a different policy is already registered as '{name}'")
    _POLICIES[name] = factory


def register_checkpoint_loader(
    name: str, accepts: Callable[[Path], bool], load: Callable[[Path], Policy]
) -> None:
    """Register a loader for checkpoint files (e.g. SB3 ``.zip``); idempotent by ``name``."""
    _LOADERS[:] = [entry for entry in _LOADERS if entry[0] != name]
    _LOADERS.append((name, accepts, load))


def load_plugins() -> None:
    """Import the installed policy plugins (entry-point group ``carshare_env.policies``)."""
    global _PLUGINS_LOADED
    if _PLUGINS_LOADED:
        return
    _PLUGINS_LOADED = True
    from importlib.metadata import entry_points

    for ep in entry_points(group="carshare_env.policies"):
        try:
            ep.load()
        except ImportError:  # an optional plugin (e.g. training code without torch)
            continue


def policy_names() -> list[str]:
    load_plugins()
    return sorted(_POLICIES)


def is_checkpoint(spec: str) -> bool:
    """An existing file with a suffix, or an existing folder (e.g. a training run folder)."""
    p = Path(spec)
    return p.exists() and (p.suffix != "" or p.is_dir())


def policy_label(spec: str) -> str:
    """A policy's name in outputs: its registry name, or ``run_folder/file_stem`` for a
    checkpoint."""
    if is_checkpoint(spec):
        p = Path(spec)
        return f"{p.parent.name}/{p.stem}" if p.parent.name else p.stem
    return spec


def make_policy(spec: str) -> Policy:
    """A policy from a registry name or a checkpoint path."""
    load_plugins()
    if spec in _POLICIES:
        return _POLICIES[spec]()
    if is_checkpoint(spec):
        path = Path(spec)
        for name, accepts, load in _LOADERS:
            if accepts(path):
                try:
                    return load(path)
                except Exception as exc:  # a broken file: say which, and why, in one line
                    detail = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                    raise PolicyError(
                        f"checkpoint '{spec}' could not be loaded ({name} loader):"
                        f" {type(exc).__name__}: {detail}"
                    ) from None
        if not _LOADERS:
            raise PolicyError(
                f"no checkpoint loader is installed for '{spec}' (pip install '.[train]' for SB3"
                " checkpoints, '.[rllib]' for RLlib ones)"
            )
        raise PolicyError(
            f"no checkpoint loader ({', '.join(n for n, _, _ in _LOADERS)}) accepts '{spec}': not a"
            " checkpoint they know, or a corrupt or truncated file"
        )
    if looks_like_path(spec):
        raise PolicyError(f"checkpoint '{spec}' not found (no such file or folder)")
    raise PolicyError(
        f"unknown policy '{spec}'; registered: {', '.join(sorted(_POLICIES)) or 'none'}"
        " (or give a checkpoint path)"
    )


def looks_like_path(spec: str) -> bool:
    """A policy spec that names a file or folder (a separator or a file suffix), not a registry
    name."""
    return (
        "/" in spec
        or "\\" in spec
        or Path(spec).suffix.lower() in (".zip", ".pt", ".pth", ".pkl", ".ckpt")
    )
