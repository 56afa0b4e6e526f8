"""The numba shim: ``jit`` compiles (cached, nogil) when numba is there, else it is a no-op.

Every compiled function of the package is decorated with :func:`jit`, so the package runs
without numba (the numpy reference code then runs, with the same results). It also holds
:func:`pairwise_sum`, numpy's summation order, so that compiled means match numpy's to the
last bit, and :func:`choose`, the one place where a simulator's engine is decided.

Engines. ``simulator.kernels`` (config) asks for ``auto``, ``numpy`` or ``numba``; each
:class:`~carshare_env.core.simulator.Simulator` resolves it once, at construction, with
:func:`choose`, and records the result (``sim.kernels``) and, when the compiled path is off,
why (``sim.kernels_reason``). ``CARSHARE_ENV_NUMBA=0`` in the environment stays the
process-wide switch: numba is then not imported at all (no compile, no cache), ``auto``
resolves to ``numpy`` and ``numba`` is a config error.
"""

from __future__ import annotations

import os

import numpy as np

from carshare_env.core import numba_cache
from carshare_env.core.numba_cache import (  # noqa: F401 - the cache's names, read as jit.<name>
    COMPILED_MODULES,
    COMPILED_SOURCES,
    PACKAGE_ROOT,
    cache_dir,
    sources_hash,
    user_cache_dir,
)

#: why numba is off in this process (None: it is importable and enabled)
UNAVAILABLE_REASON: str | None = None
try:  # pragma: no cover - exercised by the import itself
    _flag = os.environ.get("CARSHARE_ENV_NUMBA", "1").strip()
    if _flag.lower() in ("0", "false", "no", "off"):
        UNAVAILABLE_REASON = f"CARSHARE_ENV_NUMBA={_flag}"
        raise ImportError(f"disabled by {UNAVAILABLE_REASON}")
    try:
        import numba
    except ImportError:
        UNAVAILABLE_REASON = "numba not installed"
        raise

    # warns once when the folder cannot be used (then nothing is cached)
    CACHE_DIR: str | None = numba_cache.start(numba, cache_dir(user_cache_dir(), sources_hash()))

    def jit(f):
        """``numba.njit`` (nogil), cached in :data:`CACHE_DIR` (a folder per version of the
        compiled sources, :func:`sources_hash`) under a key that does not depend on where the
        package is installed (:mod:`~carshare_env.core.numba_cache`)."""
        return numba_cache.compiled(numba, f)

    AVAILABLE = True
except ImportError:  # numba missing (or disabled): the numpy reference code runs
    numba = None
    CACHE_DIR = None
    AVAILABLE = False

    def jit(f):
        return f


ENGINES = ("auto", "numpy", "numba")


def choose(requested: str) -> tuple[str, str | None]:
    """The engine for ``simulator.kernels: requested``: ``("numba", None)`` or ``("numpy",
    why)``, where ``why`` says why the compiled path is off. ``numba`` when this process cannot
    compile raises a ``ValueError`` naming the field."""
    if requested not in ENGINES:
        raise ValueError(f"simulator.kernels must be one of {ENGINES}, got {requested!r}")
    if requested == "numpy":
        return "numpy", "config simulator.kernels: numpy"
    if AVAILABLE:
        return "numba", None
    if requested == "numba":
        raise ValueError(
            f"simulator.kernels: numba, but numba is off in this process ({UNAVAILABLE_REASON});"
            " install numba (and unset CARSHARE_ENV_NUMBA) or use simulator.kernels: auto | numpy"
        )
    return "numpy", UNAVAILABLE_REASON


@jit
def _pairwise_block(a, lo, n):
    if n < 8:
        res = -0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    end = n - n % 8
    while i < end:
        j = lo + i
        r0 += a[j]
        r1 += a[j + 1]
        r2 += a[j + 2]
        r3 += a[j + 3]
        r4 += a[j + 4]
        r5 += a[j + 5]
        r6 += a[j + 6]
        r7 += a[j + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@jit
def pairwise_sum(a, lo, n):
    """numpy's pairwise summation of ``a[lo : lo + n]`` (as ``np.add.reduce`` does it):
    blocks of at most 128 summed with 8 accumulators, halves (rounded to 8) added.
    Written without recursion (numba's cache does not keep recursive functions)."""
    if n <= 128:
        return _pairwise_block(a, lo, n)
    f_lo = np.empty(64, np.int64)
    f_n = np.empty(64, np.int64)
    f_state = np.zeros(64, np.int64)
    f_left = np.empty(64)
    sp = 0
    f_lo[0], f_n[0], f_state[0] = lo, n, 0
    ret = 0.0
    while sp >= 0:
        m = f_n[sp]
        if m <= 128:
            ret = _pairwise_block(a, f_lo[sp], m)
            sp -= 1
            continue
        half = m // 2
        half -= half % 8
        if f_state[sp] == 0:  # sum the left half
            f_state[sp] = 1
            sp += 1
            f_lo[sp], f_n[sp], f_state[sp] = f_lo[sp - 1], half, 0
        elif f_state[sp] == 1:  # then the right half
            f_left[sp] = ret
            f_state[sp] = 2
            sp += 1
            f_lo[sp], f_n[sp], f_state[sp] = f_lo[sp - 1] + half, m - half, 0
        else:
            ret = f_left[sp] + ret
            sp -= 1
    return ret
