"""The evaluator's command line on bad input, its output folder, and its first-run messages."""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from carshare_env.core import kernels, numba_cache, travel_time
from carshare_env.evaluation.cli import main
from carshare_env.evaluation.run_folder import prepare_out_dir, results_in

REPO = Path(__file__).resolve().parents[1]
TINY = ["--scenario", "grid_small", "--set", "horizon_s=120", "--no-plots", "--workers", "1"]


def _run(capsys, *args):
    rc = main([*TINY, *args])
    return rc, capsys.readouterr().err


@pytest.mark.parametrize(
    "args, words",
    [
        (["--policies", ","], "--policies names no policy (got ',')"),
        (["--policies", " , "], "--policies names no policy"),
        (["--seeds", "0"], "--seeds must be >= 1 (the number of seeds), got 0"),
        (["--seeds", "-2"], "--seeds must be >= 1 (the number of seeds), got -2"),
        (["--seed-offset", "-5"], "--seed-offset must be >= 0 (seeds are non-negative), got -5"),
        (["--workers", "0"], "--workers must be >= 1, got 0"),
        (["--set", "routing.bta=0.1"], "did you mean 'routing.beta'?"),
        (["--overwrite", "--resume"], "--overwrite and --resume exclude each other"),
    ],
)
def test_bad_arguments_are_one_line_and_write_nothing(tmp_path, capsys, args, words):
    out = tmp_path / "out"
    rc, err = _run(capsys, "--out", str(out), *args)
    assert rc == 2
    assert words in err and "Traceback" not in err
    assert not results_in(out)


@pytest.fixture
def no_episode(monkeypatch):
    """Any episode that starts fails the test: a refused command line runs nothing."""
    from carshare_env.evaluation import runner

    def ran(*args, **kwargs):
        raise AssertionError("an episode ran before the command line was refused")

    monkeypatch.setattr(runner, "run_episode", ran)


REFUSED = [
    (["--policies", "no_such_policy"], "unknown policy 'no_such_policy'"),
    (["--policies", "random,random"], "duplicate policy name(s) ['random']"),
    (["--policy-map", "cav_0=no_such_policy"], "unknown policy 'no_such_policy'"),
    (["--policy-map", "cav_0="], "--policy-map expects cav_i=NAME[,cav_j=NAME], got 'cav_0='"),
    (["--policy-map", "cav_0=random,cav_0=shortest_path"], "--policy-map assigns cav_0 twice"),
    (["--baseline", "no_such_policy"], "--baseline 'no_such_policy' is not one of"),
    (["--side-by-side"], "--side-by-side needs --video N"),
    (["--video", "1", "--side-by-side", "--policies", "random"], "exactly two policies"),
    (["--video", "-1"], "--video expects a number of seeds >= 0, got -1"),
    (["--video", "0-2"], "--video is a number of seeds to record, got '0-2'"),
    (["--address", "127.0.0.1:6379"], "needs engine 'ray'"),
    (["--sweep", "routing.beta="], "--sweep expects dotted.key=v1,v2,..."),
    (["--sweep", "routing.beta=0,abc"], "--sweep routing.beta=abc: invalid carshare-env config"),
    (["--sweep", "routing.beta=0,0.0"], "--sweep routing.beta: 0 and 0.0 are the same value"),
    (["--sweep", "routing.bta=0,1"], "did you mean 'routing.beta'?"),
    (["--tune", "routing.beta=0,abc"], "--tune routing.beta=abc: invalid carshare-env config"),
    (["--tune", "routing.beta=0", "--tune-seeds", "5"], "--tune-seeds must be at least 20"),
    (["--tune", "routing.beta=0", "--tune-seeds", "1000-1019"], "--tune-seeds is a number of"),
    (["--tune", "routing.beta=0", "--seeds", "3"], "--seeds does not apply to --tune"),
    (["--tune", "routing.beta=0", "--resume"], "--resume does not apply to --tune"),
    (["--tune", "routing.beta=0", "--policies", "no_such_policy"], "unknown policy"),
    (["--tune", "routing.beta=0", "--sweep", "routing.beta=0"], "exclude each other"),
    (["--tune-seeds", "30"], "--tune-seeds applies to --tune only"),
    (["--quick"], "--quick, --policies-file and --references need --suite"),
    (["--seeds", "0-4"], "--seeds is a number of seeds, got '0-4'"),
    (["--engine", "spark"], "argument --engine: invalid choice: 'spark'"),
    (["--workers", "two"], "argument --workers: invalid int value: 'two'"),
    (["--no-such-flag"], "unrecognized arguments: --no-such-flag"),
    (["--tune-s", "30"], "unrecognized arguments: --tune-s"),  # flags are spelled out
]


@pytest.mark.parametrize("args, words", REFUSED, ids=[" ".join(a) for a, _ in REFUSED])
def test_a_refused_command_line_is_one_line_and_creates_no_folder(
    tmp_path, capsys, no_episode, args, words
):
    """Every flag, value and policy is checked before --out is created: exit 2, one stderr
    line, no folder, no episode."""
    out = tmp_path / "out"
    rc, err = _run(capsys, "--out", str(out), *args)
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("carshare-evaluate: error: "), err
    assert words in err
    assert not out.exists()


@pytest.mark.parametrize(
    "args, words",
    [
        (["--seeds", "0-4"], "--seeds is a number of seeds"),
        (["--policies", "no_such_policy"], "unknown policy 'no_such_policy'"),
        (["--sweep", "routing.beta=0,abc"], "--sweep routing.beta=abc"),
    ],
)
def test_a_bad_flag_is_named_before_a_full_out_folder(tmp_path, capsys, no_episode, args, words):
    out = tmp_path / "out"
    out.mkdir()
    (out / "metrics.json").write_text("{}")  # a folder that holds results
    rc, err = _run(capsys, "--out", str(out), *args)
    assert rc == 2 and words in err and "already holds results" not in err
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json"]


def test_an_out_folder_that_cannot_be_made_is_one_line(tmp_path, capsys, no_episode):
    (tmp_path / "a_file").write_text("")
    rc, err = _run(capsys, "--out", str(tmp_path / "a_file" / "out"))
    assert rc == 2 and err.count("\n") == 1
    assert "cannot be written" in err and "Traceback" not in err


@pytest.mark.skipif(importlib.util.find_spec("ray") is not None, reason="ray is installed here")
def test_the_ray_engine_without_ray_is_refused_before_the_folder(tmp_path, capsys, no_episode):
    out = tmp_path / "out"
    rc, err = _run(capsys, "--out", str(out), "--engine", "ray")
    assert rc == 2 and "needs ray" in err and err.count("\n") == 1 and not out.exists()


@pytest.mark.parametrize(
    "args, words",
    [
        (
            ["--seeds", "0-4"],
            "--seeds is a number of seeds, got '0-4'; for seeds 0-4 use --seeds 5 --seed-offset 0",
        ),
        (["--seeds", "3..5"], "for seeds 3..5 use --seeds 3 --seed-offset 3"),
        (["--seeds", "0,1,2"], "for seeds 0,1,2 use --seeds 3 --seed-offset 0"),
        (["--seeds", "0,2"], "the evaluator runs consecutive seeds: --seeds N --seed-offset FIRST"),
        (["--seeds", "2.5"], "--seeds is a number of seeds, got '2.5'; e.g. --seeds 5"),
        (
            ["--seed-offset", "10-14"],
            "--seed-offset is the first seed, got '10-14'; for seeds"
            " 10-14 use --seeds 5 --seed-offset 10",
        ),
        (["--seed-offset", "x"], "--seed-offset is the first seed, got 'x'"),
    ],
)
def test_seeds_is_a_count_and_seed_offset_the_first_seed(tmp_path, capsys, args, words):
    rc, err = _run(capsys, "--out", str(tmp_path / "o"), *args)
    assert rc == 2 and words in err and err.count("\n") == 1, err
    assert "invalid int value" not in err


def test_train_seed_is_one_seed(tmp_path, capsys):
    train_cli = pytest.importorskip("carshare_agents.cli")
    out = tmp_path / "run"
    argv = ["--config", str(REPO / "configs" / "train" / "maskable_ppo_paper.yaml")]
    assert train_cli.main([*argv, "--out", str(out), "--seed", "0-4"]) == 2
    err = capsys.readouterr().err
    assert "--seed is one training seed, got '0-4'; train once per seed" in err, err
    assert err.count("\n") == 1 and "invalid int value" not in err
    assert train_cli.main([*argv, "--out", str(out), "--seed", "-1"]) == 2
    assert "--seed must be >= 0" in capsys.readouterr().err
    assert not out.exists()


def test_help_shows_every_default(capsys):
    assert main(["--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())  # argparse wraps the lines
    for shown in (
        "(default: runs/eval)",
        "(default: paper_campus)",
        "(default: aoi_shortest_path,shortest_path; with --suite: random,shortest_path",
        "(default: 5; with --suite: each task's test_episodes)",
        "the first seed (default: 0)",
        "(default: 20)",
        "(default: process)",
        "(default: 0)",
        "(default: all cores)",
    ):
        assert shown in text, shown
    assert "(default: None)" not in text and "(default: False)" not in text


def test_a_missing_checkpoint_is_not_found_not_unknown(tmp_path, capsys):
    rc, err = _run(
        capsys, "--out", str(tmp_path / "o"), "--policies", str(tmp_path / "runs" / "nope.zip")
    )
    assert rc == 2 and "not found (no such file or folder)" in err and "unknown policy" not in err


def test_a_corrupt_checkpoint_is_named(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    junk = tmp_path / "junk.zip"
    junk.write_bytes(os.urandom(300))
    rc, err = _run(capsys, "--out", str(tmp_path / "o1"), "--policies", str(junk))
    assert rc == 2 and "a corrupt or truncated file" in err and "training extra" not in err
    broken = tmp_path / "broken.zip"
    with zipfile.ZipFile(broken, "w") as z:
        z.writestr("data", "{not json")
        z.writestr("policy.pth", b"x")
    rc, err = _run(capsys, "--out", str(tmp_path / "o2"), "--policies", str(broken))
    assert (
        rc == 2
        and f"checkpoint '{broken}' could not be loaded (sb3 loader): JSONDecodeError" in err
    )
    assert "Traceback" not in err


# --------------------------------------------------------------------------- --out


def test_a_folder_with_results_is_refused(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert prepare_out_dir(out) == out  # other files are no results
    (out / "metrics.json").write_text("{}")
    with pytest.raises(
        Exception, match=r"already holds results \(metrics.json\); pass --overwrite"
    ):
        prepare_out_dir(out)
    (tmp_path / "file").write_text("x")
    with pytest.raises(Exception, match="is a file, not a folder"):
        prepare_out_dir(tmp_path / "file")


def test_overwrite_starts_clean_and_keeps_other_files(tmp_path):
    out = tmp_path / "run"
    (out / "videos").mkdir(parents=True)
    (out / "metrics.json").write_text("{}")
    (out / "aoi.png").write_bytes(b"stale")
    (out / "routing.beta=0.1").mkdir()
    (out / "routing.beta=0.1" / "summary.md").write_text("old")
    (out / "notes.txt").write_text("mine")
    prepare_out_dir(out, overwrite=True)
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_resume_keeps_finished_episodes_and_gives_the_same_results(tmp_path, capsys):
    out = tmp_path / "run"
    base = ["--out", str(out), "--policies", "shortest_path", "--seeds", "2"]
    assert _run(capsys, *base)[0] == 0
    first = (out / "metrics.json").read_text()
    rc, err = _run(capsys, *base)
    assert rc == 2 and "already holds results" in err
    (out / "episodes" / "shortest_path_seed1.json").unlink()
    (out / "aoi.png").write_bytes(b"stale")
    rc, err = _run(capsys, *base, "--resume")
    assert rc == 0 and "1/1 episodes done" in err  # only the missing episode ran
    assert (out / "metrics.json").read_text() == first
    rc, err = _run(capsys, *base, "--resume", "--set", "horizon_s=60")
    assert rc == 2 and "--resume: " in err and "horizon_s (120.0 there, 60.0 now)" in err
    rc, _ = _run(capsys, *base, "--overwrite")
    assert rc == 0 and not (out / "aoi.png").exists()
    assert json.loads((out / "metrics.json").read_text()) == json.loads(first)


# --------------------------------------------------------------------------- first run


def test_progress_is_one_line_per_episode_when_piped(tmp_path, capsys):
    rc, err = _run(
        capsys,
        "--out",
        str(tmp_path / "o"),
        "--policies",
        "shortest_path,aoi_shortest_path",
        "--seeds",
        "1",
    )
    assert rc == 0
    lines = [x for x in err.splitlines() if "episodes done" in x]
    assert lines == ["carshare-evaluate: 1/2 episodes done", "carshare-evaluate: 2/2 episodes done"]
    assert "\r" not in err


NOTICE = "carshare-env: compiling the simulator's loops (numba)"
needs_numba = pytest.mark.skipif(not kernels.AVAILABLE, reason="numba is not installed")


def _python(code: str, cache: Path, path: Path | None = None) -> subprocess.CompletedProcess:
    """``code`` in a fresh interpreter with NUMBA_CACHE_DIR=cache, in a folder outside the
    checkout (the package imported from the folder ``path``, when given); fails the test if it
    fails."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    env.pop("NUMBA_DEBUG_CACHE", None)
    if path is not None:
        env["PYTHONPATH"] = str(path)
    proc = subprocess.run(
        [sys.executable, "-c", code],
        cwd=next(p for p in cache.parents if p.is_dir()),  # not the checkout: it would import it
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


# one small compiled function (and the one it calls), in two signatures; prints its cache hits
PAIRWISE = """
import numpy as np
from carshare_env.core import jit
assert jit.pairwise_sum(np.ones(300), 0, 300) == 300.0
if {both}:
    assert jit.pairwise_sum(np.ones(300, np.float32), 0, 300) == 300.0
print(jit.__file__, sum(jit.pairwise_sum.stats.cache_hits.values()))
"""


@needs_numba
def test_a_compile_says_so_once_and_a_load_from_the_cache_says_nothing(tmp_path):
    cold = _python(PAIRWISE.format(both=True), tmp_path / "cache")
    assert cold.stderr.count(NOTICE) == 1, cold.stderr  # two signatures compiled, one notice
    assert f"about {numba_cache.COMPILE_CPU_S} s of CPU" in cold.stderr
    assert str(tmp_path / "cache") in cold.stderr  # where later runs load them from
    warm = _python(PAIRWISE.format(both=False), tmp_path / "cache")
    assert NOTICE not in warm.stderr and warm.stdout.split()[1] == "1"  # loaded, silently


@needs_numba
def test_one_cache_serves_the_package_at_any_path(tmp_path):
    """``python evaluate.py`` in a checkout imports its carshare_env/, any other folder the
    installed copy: the same sources at another path load the same cache entries (numba's own
    locator files them under the folder's path, so they compiled again, silently)."""
    ignore = shutil.ignore_patterns("__pycache__", "*.nb[ic]")
    for name in ("a", "b"):
        shutil.copytree(REPO / "carshare_env", tmp_path / name / "carshare_env", ignore=ignore)
    cache = tmp_path / "cache"
    first = _python(PAIRWISE.format(both=False), cache, tmp_path / "a")
    assert first.stdout.startswith(str(tmp_path / "a")) and NOTICE in first.stderr
    files = sorted(cache.rglob("*"))
    second = _python(PAIRWISE.format(both=False), cache, tmp_path / "b")
    assert second.stdout.startswith(str(tmp_path / "b"))
    assert second.stdout.split()[1] == "1" and NOTICE not in second.stderr
    assert sorted(cache.rglob("*")) == files  # nothing compiled, nothing written


@needs_numba
def test_cache_is_warm_counts_each_function_and_only_an_index_numba_loads(tmp_path):
    cache = tmp_path / "cache"
    check = """
import sys
from carshare_env.core import jit, numba_cache, travel_time
f, g = jit.pairwise_sum, travel_time.greenshields_speed_scalar
print(numba_cache.cache_is_warm([f]), numba_cache.cache_is_warm([g]), numba_cache.cache_is_warm())
"""
    assert _python(check, cache).stdout.split() == ["False", "False", "False"]
    _python(PAIRWISE.format(both=False), cache)
    assert _python(check, cache).stdout.split() == ["True", "False", "False"]
    # an index file where greenshields' would be, that numba cannot load, does not count
    (index,) = cache.rglob("jit.pairwise_sum-*.nbi")
    line = travel_time.greenshields_speed_scalar.py_func.__code__.co_firstlineno
    tail = index.name.split(".py", 1)[1]  # the Python version and ABI flags: "311.nbi"
    (index.parent / f"travel_time.greenshields_speed_scalar-{line}.py{tail}").write_bytes(b"")
    assert _python(check, cache).stdout.split() == ["True", "False", "False"]


@needs_numba
def test_an_unusable_cache_folder_warns_once_naming_it(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    bad = blocker / "cache"  # under a regular file: cannot be created
    proc = _python(
        "import carshare_env.core.kernels, carshare_env.core.jit as j; print(j.CACHE_DIR)", bad
    )
    assert proc.stdout.split() == ["None"]
    warned = [x for x in proc.stderr.splitlines() if "RuntimeWarning" in x]
    assert len(warned) == 1, proc.stderr
    assert str(bad) in warned[0] and "every process compiles them again" in warned[0]
    assert "NUMBA_CACHE_DIR" in warned[0]


def test_user_cache_dir_defaults_per_user_and_numba_cache_dir_wins(monkeypatch, tmp_path):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    if sys.platform.startswith("linux"):
        assert kernels.user_cache_dir() == str(tmp_path / "xdg" / "carshare-env" / "numba")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "mine"))
    assert kernels.user_cache_dir() == str(tmp_path / "mine")
    assert "site-packages" not in kernels.user_cache_dir()


def test_the_cache_folder_is_named_by_every_compiled_source(tmp_path):
    """numba keys a cached function on its own file only; the cache folder is named by a hash
    of all compiled sources, so an edit of any one of them (a scalar twin in travel_time.py,
    a constant in fleet.py) uses a fresh cache. Checked on a copy, without compiling."""
    from carshare_env.core import jit

    assert "core/travel_time.py" in jit.COMPILED_SOURCES and "core/fleet.py" in jit.COMPILED_SOURCES
    for name in jit.COMPILED_SOURCES:
        copy = tmp_path / name
        copy.parent.mkdir(parents=True, exist_ok=True)
        copy.write_bytes((jit.PACKAGE_ROOT / name).read_bytes())
    digest = jit.sources_hash()
    assert jit.sources_hash(tmp_path) == digest  # same sources, same folder
    if kernels.AVAILABLE and kernels.CACHE_DIR is not None:
        assert kernels.CACHE_DIR == jit.cache_dir(kernels.user_cache_dir(), digest)
    seen = {digest}
    for name in jit.COMPILED_SOURCES:
        path = tmp_path / name
        text = path.read_bytes()
        path.write_bytes(text + b"\n# edited\n")
        seen.add(jit.sources_hash(tmp_path))
        path.write_bytes(text)
    assert len(seen) == len(jit.COMPILED_SOURCES) + 1  # each edit: a folder of its own
    assert jit.sources_hash(tmp_path) == digest
    base = str(tmp_path / "base")
    assert jit.cache_dir(base, digest) != jit.cache_dir(base, min(seen - {digest}))


def test_a_first_run_says_it_compiles_and_writes_no_cache_into_the_package(tmp_path):
    """A cold cache (NUMBA_CACHE_DIR: an empty folder): the notice and line-by-line progress
    appear on a piped stderr, and the compiled files land in that folder, none beside the code;
    the env then runs from a copy of the package at another path without compiling again."""
    if not kernels.AVAILABLE:
        pytest.skip("numba is not installed: nothing compiles")
    cache = tmp_path / "numba_cache"
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    proc = subprocess.run(
        [
            sys.executable,
            str(REPO / "evaluate.py"),
            *TINY,
            "--policies",
            "shortest_path",
            "--seeds",
            "1",
            "--out",
            str(tmp_path / "out"),
        ],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    err = proc.stderr.splitlines()
    notice = [i for i, x in enumerate(err) if "compiling the simulator's loops" in x]
    done = [i for i, x in enumerate(err) if x == "carshare-evaluate: 1/1 episodes done"]
    assert notice and done and notice[0] < done[0]
    assert list(cache.rglob("kernels.*.nbi"))
    package = Path(kernels.__file__).resolve().parents[1]
    assert not [p for p in package.rglob("*.nb[ic]") if p.stat().st_mtime >= cache.stat().st_mtime]
    # then plain env use (the README's first example), from a copy of the package elsewhere (as
    # after pip install .): everything loads from that cache, nothing compiles or is written
    ignore = shutil.ignore_patterns("__pycache__", "*.nb[ic]")
    shutil.copytree(REPO / "carshare_env", tmp_path / "site" / "carshare_env", ignore=ignore)
    files = sorted(cache.rglob("*"))
    env_use = """
import carshare_env
from carshare_env.core import numba_cache
env = carshare_env.parallel_env("grid_small", horizon_s=120)
obs, infos = env.reset(seed=0)
while env.agents:
    obs, *_ = env.step({a: 0 for a in env.agents})
print(carshare_env.__file__, numba_cache.cache_is_warm())
"""
    proc = _python(env_use, cache, tmp_path / "site")
    assert proc.stdout.startswith(str(tmp_path / "site")) and proc.stdout.split()[1] == "True"
    assert NOTICE not in proc.stderr and sorted(cache.rglob("*")) == files


def test_a_sweep_folder_is_refused_and_resumed_like_one_run(tmp_path, capsys):
    out = tmp_path / "sweep"
    args = [
        "--out",
        str(out),
        "--policies",
        "shortest_path",
        "--seeds",
        "1",
        "--sweep",
        "routing.beta=0,0.1",
    ]
    assert _run(capsys, *args)[0] == 0
    first = (out / "sweep.json").read_text()
    rc, err = _run(capsys, *args)
    assert rc == 2 and "routing.beta=0" in err and "already holds results" in err
    rc, err = _run(capsys, *args, "--resume")
    assert rc == 0 and "episodes done" not in err  # every episode was finished
    assert (out / "sweep.json").read_text() == first
