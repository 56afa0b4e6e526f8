"""The session guard of conftest.py: a test session that leaves files in the checkout fails,
what was there before it is left alone, and the tests of a copy without git run unguarded.

Each case runs pytest in a subprocess on a throwaway checkout under tmp_path (a copy of
tests/conftest.py and one test), never on this repository."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

CONFTEST = Path(__file__).with_name("conftest.py")
WRITES_RUNS = """
from pathlib import Path

def test_writes_into_the_checkout():
    out = Path(__file__).resolve().parents[1] / "runs" / "eval" / "episodes"
    out.mkdir(parents=True)
    (out / "config.json").write_text("{}")
"""
WRITES_TMP = """
def test_writes_under_tmp_path(tmp_path):
    (tmp_path / "config.json").write_text("{}")
"""


def _checkout(root: Path, test: str, git: bool) -> Path:
    (root / "tests").mkdir(parents=True)
    shutil.copy(CONFTEST, root / "tests" / "conftest.py")
    (root / "tests" / "test_one.py").write_text(test)
    (root / ".gitignore").write_text("runs/\n")  # as in the repository: ignored, still caught
    (root / "notes.txt").write_text("there before the session")
    if git:
        subprocess.run(["git", "init", "-q", str(root)], check=True, timeout=60)
    return root


def _pytest(root: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests/test_one.py"],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=300,
    )


needs_git = pytest.mark.skipif(shutil.which("git") is None, reason="git is not installed")


@needs_git
def test_a_session_that_leaves_files_in_the_checkout_fails(tmp_path):
    proc = _pytest(_checkout(tmp_path / "repo", WRITES_RUNS, git=True))
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "1 passed" in proc.stdout and "files left in the checkout" in proc.stdout
    assert "runs/eval/episodes/config.json" in proc.stdout
    assert "notes.txt" not in proc.stdout  # there before the session: not the session's


@needs_git
def test_a_session_that_writes_under_tmp_path_passes(tmp_path):
    proc = _pytest(_checkout(tmp_path / "repo", WRITES_TMP, git=True))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "files left in the checkout" not in proc.stdout


def test_a_copy_without_git_is_not_guarded(tmp_path):
    proc = _pytest(_checkout(tmp_path / "copy", WRITES_RUNS, git=False))
    assert proc.returncode == 0, proc.stdout + proc.stderr
