"""numba's on-disk cache of the compiled loops: where it lives, what keys an entry, and what a
process says when it compiles. This module is not compiled and not in :data:`COMPILED_SOURCES`,
so editing it never invalidates the cache.

**Where.** Under :func:`user_cache_dir`, in a folder per version of the compiled sources
(:func:`cache_dir`, named by :func:`sources_hash`), one subfolder per package
(``carshare_env.core/``, ``carshare_env.envs/``). A folder that cannot be created or written
(``NUMBA_CACHE_DIR`` under a regular file, say) turns the cache off for the process, and
:func:`start` warns once, naming the folder.

**What keys an entry.** numba's own cache locators file a function under a hash of its source
file's *folder path* (older numba also checks the file's mtime), so the same code at two
paths compiles twice: the checkout's ``carshare_env/``, which ``python evaluate.py`` imports
from the repo root (the script's folder comes first on ``sys.path``), and the installed copy in
``site-packages``, which every other folder imports after ``pip install .``. Here an entry is
filed by what the code is: the sources' folder ``src-<hash>``, the module's package, and
numba's own index key (the signature, the CPU, the function's bytecode), with the sources hash
as the index's freshness stamp. Every copy of the same sources shares one cache.

**What a process says.** The first compile of the process, of any function compiled with
:func:`compiled`, prints :func:`compile_notice` on stderr, once (numba's ``numba:compile`` event
fires only after a cache miss: loading from the cache says nothing). So the evaluator, the
benchmark suite, ``train.py`` and plain env use all say so, from where the compile starts.
:func:`cache_is_warm` tells ahead whether the functions imported so far would load.
"""

from __future__ import annotations

import hashlib
import os
import sys
import tempfile
import warnings
from pathlib import Path

#: [s] CPU time of a first run's compile, one process (2026-12-23, this project's 2-core
#: machine, /usr/bin/time): the README's first example on a cold cache took 34-39 s of CPU in
#: three runs (47-92 s wall, the other core busy), 2.5-3.1 s with the cache warm
COMPILE_CPU_S = 40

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

#: the cache folder of this process (None: no cache; set by :func:`start`)
CACHE_DIR: str | None = None
_state = {"started": False, "cache_class": None, "noticed": False}
_compiled: list = []  # the dispatchers made by compiled(), in this process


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


def cache_problem(folder: str) -> str | None:
    """Why ``folder`` cannot hold the cache (it cannot be created, or a file cannot be written
    in it), or None when it can."""
    try:
        os.makedirs(folder, exist_ok=True)
        tempfile.TemporaryFile(dir=folder).close()
    except OSError as exc:
        return exc.strerror or type(exc).__name__
    return None


def start(numba, folder: str) -> str | None:
    """Set up caching in ``folder`` for :func:`compiled` and the first-compile notice; returns
    the folder, or None (and warns once, naming it) when it cannot be used."""
    global CACHE_DIR
    _state["started"] = True
    problem = cache_problem(folder)
    if problem is not None:
        warnings.warn(
            f"carshare-env: the numba cache folder {folder} cannot be used ({problem}): the"
            " simulator's compiled loops are not cached, so every process compiles them again"
            f" (about {COMPILE_CPU_S} s of CPU each); set NUMBA_CACHE_DIR to a writable folder",
            RuntimeWarning,
            stacklevel=2,
        )
        CACHE_DIR = None
    else:
        try:
            _state["cache_class"] = _cache_class(folder, os.path.basename(folder))
            CACHE_DIR = folder
        except ImportError as exc:  # pragma: no cover - a numba without these internals
            warnings.warn(
                f"carshare-env: numba {numba.__version__} lacks the cache classes carshare-env"
                f" files its entries with ({exc}): the compiled loops are not cached",
                RuntimeWarning,
                stacklevel=2,
            )
            CACHE_DIR = None
    _listen(numba)
    return CACHE_DIR


def compiled(numba, f):
    """``numba.njit`` (nogil) of ``f``, cached in :data:`CACHE_DIR` by its sources (see the
    module's docstring), and watched for the first-compile notice."""
    cache_class = _state["cache_class"]
    if cache_class is None:
        dispatcher = numba.njit(nogil=True)(f)
    else:
        # numba's njit(cache=True) builds the dispatcher's cache from numba.core.dispatcher's
        # FunctionCache: ours, for just this decoration
        from numba.core import dispatcher as numba_dispatcher

        before = numba_dispatcher.FunctionCache
        numba_dispatcher.FunctionCache = cache_class
        try:
            dispatcher = numba.njit(cache=True, nogil=True)(f)
        finally:
            numba_dispatcher.FunctionCache = before
    _compiled.append(dispatcher)
    return dispatcher


def compile_notice() -> str:
    """The line a process prints on stderr when it starts compiling the loops."""
    if CACHE_DIR is None:
        after = "every process compiles them again: no usable cache folder"
    else:
        after = f"later runs load them from the cache in {CACHE_DIR}"
    return (
        f"carshare-env: compiling the simulator's loops (numba), about {COMPILE_CPU_S} s of CPU"
        f" on a first run (longer in wall time on a busy machine); {after}"
    )


def cache_is_warm(functions=None) -> bool:
    """Whether each compiled function (default: every one this process has imported so far;
    ``import carshare_env.envs`` adds the observation's) has an entry this process would load:
    an index in :data:`CACHE_DIR` written by this numba for these sources, holding machine code
    for this CPU and the function's bytecode. A function called with a signature that is not
    cached still compiles (and :func:`compile_notice` then says so). True without numba
    (nothing compiles), False without a usable cache folder."""
    if not _state["started"]:
        return True
    cache_class = _state["cache_class"]
    if cache_class is None:
        return False
    for dispatcher in _compiled if functions is None else functions:
        try:
            if not cache_class(dispatcher.py_func).loadable(dispatcher.targetctx.codegen()):
                return False
        except Exception:  # an index numba cannot read either
            return False
    return True


def _say_compiling() -> None:
    if not _state["noticed"]:
        _state["noticed"] = True
        try:
            print(compile_notice(), file=sys.stderr, flush=True)
        except (OSError, ValueError):  # no usable stderr: the compile goes on regardless
            pass


def _listen(numba) -> None:
    """The first compile of a function of :func:`compiled` (after a cache miss) prints the
    notice."""
    from numba.core import event

    ours = _compiled

    class FirstCompile(event.Listener):
        def on_start(self, ev):
            data = ev.data or {}
            if any(d is data.get("dispatcher") for d in ours):
                _say_compiling()

        def on_end(self, ev):
            pass

    event.register("numba:compile", FirstCompile())


def _cache_class(folder: str, stamp: str):
    """numba's ``FunctionCache`` with entries filed under ``folder`` by package and stamped with
    ``stamp`` (the sources' folder name), not by the source file's path."""
    from numba.core.caching import (
        CompileResultCacheImpl,
        FunctionCache,
        IndexDataCacheFile,
        _CacheLocator,
    )

    class SourcesLocator(_CacheLocator):
        def __init__(self, py_func, py_file):
            module = py_func.__module__
            self._path = os.path.join(folder, module.rpartition(".")[0] or module)
            self._py_file = py_file  # numba names it in its warnings
            self._lineno = py_func.__code__.co_firstlineno

        def get_cache_path(self):
            return self._path

        def get_source_stamp(self):
            return stamp

        def get_disambiguator(self):
            return str(self._lineno)

        @classmethod
        def from_function(cls, py_func, py_file):
            return cls(py_func, py_file)

    class SourcesImpl(CompileResultCacheImpl):
        _locator_classes = [SourcesLocator]

    class SourcesIndex(IndexDataCacheFile):
        def keys(self):
            """The index's keys, none when it is missing or stale (another numba, other
            sources)."""
            return list(self._load_index())

    class SourcesCache(FunctionCache):
        _impl_class = SourcesImpl

        def __init__(self, py_func):
            super().__init__(py_func)
            self._cache_file = SourcesIndex(
                cache_path=self.cache_path,
                filename_base=self._impl.filename_base,
                source_stamp=stamp,
            )

        def loadable(self, codegen) -> bool:
            """Whether the index holds machine code for this CPU and this bytecode."""
            tail = self._index_key(None, codegen)[1:]
            return any(key[1:] == tail for key in self._cache_file.keys())

    return SourcesCache
