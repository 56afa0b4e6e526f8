"""Ray as an execution engine: a session helper and a parallel map (the ``rllib`` extra).

:func:`ray_session` starts a local Ray on this machine's cores (``address=None``: always a
new local instance, never a cluster that happens to run here) or connects to a running
cluster (``address="host:port"`` of its head, or ``"ray://host:port"`` through Ray Client),
and shuts its connection down on exit; inside an already initialised Ray it does nothing.

:func:`ray_map` runs ``fn(job)`` for every job as a Ray task (one CPU each) and returns the
results in job order. The evaluator uses it for ``--engine ray``: every (policy, seed)
episode is one task, so the outputs are the same as with the local process pool. The
cluster's nodes need carshare-env installed, and checkpoint paths must be readable there
(a shared file system), as for any Ray job.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any


class RayUnavailableError(ImportError):
    """Ray is not installed (``pip install carshare-env[rllib]``)."""


def import_ray():
    try:
        import ray
    except ImportError as exc:
        raise RayUnavailableError(
            "the Ray engine needs ray (pip install -e '.[rllib]', in a venv of its own: ray[rllib]"
            f" pins gymnasium 1.2.2): {exc}"
        ) from None
    return ray


@contextmanager
def ray_session(address: str | None = None, num_cpus: int | None = None) -> Iterator[Any]:
    """A Ray connection for the duration of the block (see the module docstring)."""
    ray = import_ray()
    if ray.is_initialized():
        yield ray
        return
    kwargs: dict[str, Any] = {
        "include_dashboard": False,
        "logging_level": "WARNING",
        "log_to_driver": True,
    }
    if address:
        if num_cpus is not None:
            raise ValueError("num_cpus applies to a local Ray only; a cluster's size is its own")
        if address.startswith("ray://"):
            _client_token_auth()
        ray.init(address=address, **kwargs)
    else:
        ray.init(address="local", num_cpus=int(num_cpus or os.cpu_count() or 1), **kwargs)
    try:
        yield ray
    finally:
        ray.shutdown()


def _client_token_auth() -> None:
    """Ray 2.60 clusters use token authentication, which a GCS-address ``ray.init`` enables on
    its own when a token exists (``RAY_AUTH_TOKEN``, ``RAY_AUTH_TOKEN_PATH`` or
    ``~/.ray/auth_token``), but a Ray Client (``ray://``) connection does not: it then
    times out. Do the same for it (an explicit ``RAY_AUTH_MODE`` is left alone)."""
    if "RAY_AUTH_MODE" in os.environ:
        return
    token_file = Path(os.environ.get("RAY_AUTH_TOKEN_PATH") or Path.home() / ".ray" / "auth_token")
    if os.environ.get("RAY_AUTH_TOKEN") or token_file.is_file():
        os.environ["RAY_AUTH_MODE"] = "token"


def ray_map(
    fn: Callable[[Any], Any],
    jobs: Sequence[Any],
    address: str | None = None,
    num_cpus: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> list[Any]:
    """``[fn(job) for job in jobs]``, each call a Ray task with one CPU; results in job order."""
    if not jobs:
        return []
    with ray_session(address, num_cpus) as ray:
        task = ray.remote(num_cpus=1, max_retries=0)(fn)
        refs = [task.remote(job) for job in jobs]
        pending = list(refs)
        done = 0
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            done += len(ready)
            if progress:
                progress(done, len(refs))
        return ray.get(refs)
