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

import hashlib
import os
import sys
import tempfile
from pathlib import Path

import numpy as np


def user_cache_dir() -> str:
    """The folder under which numba caches the compiled loops (in one subfolder per version of
    their sources, :func:`cache_dir`): ``NUMBA_CACHE_DIR`` if set, else a per-user folder
    (``$XDG_CACHE_HOME`` or ``~/.cache`` on Linux, ``~/Library/Caches`` on macOS,
    ``%LOCALAPPDATA%`` on Windows, then ``carshare-env/numba``). Never the installed package:
    files written there outlive ``pip uninstall`` and can shadow a later editable install."""
    given = os.environ.get("NUMBA_CACHE_DIR", "").strip()
    if given:
        return given
    if sys.platform == "win32":
        base = os.environ.get("LOCALAPPDATA") or os.path.join(
            os.path.expanduser("~"), "AppData", "Local"
        )
    elif sys.platform == "darwin":
        base = os.path.join(os.path.expanduser("~"), "Library", "Caches")
    else:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "carshare-env", "numba")


#: the package's root folder (``carshare_env/``)
PACKAGE_ROOT = Path(__file__).resolve().parents[1]
#: the modules whose functions are compiled (and cached)
COMPILED_MODULES = (
    "carshare_env.core.jit",
    "carshare_env.core.travel_time",
    "carshare_env.core.metrics",
    "carshare_env.core.traffic_kernels",
    "carshare_env.core.twin_kernels",
    "carshare_env.core.routing_kernels",
    "carshare_env.core.kernels",
    "carshare_env.envs.observations",
)
#: the source files the compiled code is built from, relative to :data:`PACKAGE_ROOT`: the
#: compiled modules and the module whose constants they read (numba freezes globals)
COMPILED_SOURCES = (
    *(name.removeprefix("carshare_env.").replace(".", "/") + ".py" for name in COMPILED_MODULES),
    "core/fleet.py",
)


def sources_hash(root: Path = PACKAGE_ROOT, files: tuple[str, ...] = COMPILED_SOURCES) -> str:
    """16 hex digits of SHA-256 over the compiled code's source files (names and bytes).

    numba's ``cache=True`` checks a cached function against its own file only, so a compiled
    function of kernels.py that calls a scalar twin of travel_time.py would load stale
    machine code after an edit of travel_time.py alone; the cache folder is named by this
    hash instead, so any change to any of these files compiles afresh."""
    h = hashlib.sha256()
    for name in files:
        h.update(name.encode() + b"\0")
        try:
            h.update((root / name).read_bytes())
        except OSError:  # pragma: no cover - an installed package always has its sources
            h.update(b"<missing>")
        h.update(b"\0")
    return h.hexdigest()[:16]


def cache_dir(base: str, digest: str) -> str:
    """The cache folder of the compiled code whose sources hash to ``digest``: one folder per
    version of the sources under ``base`` (:func:`user_cache_dir`); old ones may be deleted."""
    return os.path.join(base, f"src-{digest}")


def _writable(folder: str) -> bool:
    try:
        os.makedirs(folder, exist_ok=True)
        tempfile.TemporaryFile(dir=folder).close()
        return True
    except OSError:
        return False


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

    CACHE_DIR: str | None = cache_dir(user_cache_dir(), sources_hash())
    if not _writable(CACHE_DIR):
        CACHE_DIR = None  # no cache at all rather than one inside the package

    def jit(f):
        """``numba.njit`` (nogil), cached in :data:`CACHE_DIR` (a folder per version of the
        compiled sources, :func:`sources_hash`): numba's cache locator reads
        ``numba.config.CACHE_DIR`` when a function is decorated, so it is set for just that."""
        if CACHE_DIR is None:
            return numba.njit(nogil=True)(f)
        before = numba.config.CACHE_DIR
        numba.config.CACHE_DIR = CACHE_DIR
        try:
            return numba.njit(cache=True, nogil=True)(f)
        finally:
            numba.config.CACHE_DIR = before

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
