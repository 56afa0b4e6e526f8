#!/usr/bin/env bash
# The README's install order in a fresh venv (run by scripts/test.sh as its "install" suite):
#
#   1. pip install ".[eval]"                     (the main command's install)
#   2. the main command, from the repo root (the first run: the loops compile, it says so, and
#      numba writes its cache), then carshare-evaluate from elsewhere, which imports the
#      installed copy: the same sources at another path load that cache, without compiling
#   3. pip install -e .                          (the training / test sections)
#   4. import carshare_env and run carshare-evaluate from outside the repo root (no compile)
#
# Step 4 used to fail: the first runs wrote numba's cache into site-packages/carshare_env/, pip
# left those files behind when it replaced the package with the editable install, and the
# leftover folder shadowed it (a carshare_env without parallel_env). The cache now lives in a
# per-user folder; here XDG_CACHE_HOME points it into a temporary folder, so the user's own
# cache is never touched. pip's download cache is the user's own, so after the first time
# this takes a few minutes, most of it compiling the loops once.
#
#   bash scripts/test_install.sh          # PYTHON (default: python) makes the venv
set -euo pipefail
cd "$(dirname "$0")/.."
REPO=$(pwd)
PYTHON=${PYTHON:-python}
WORK=$(mktemp -d "${TMPDIR:-/tmp}/carshare-install-test.XXXXXX")
trap 'rm -rf "$WORK"' EXIT
step() { echo "== install test: $*"; }
fail() { echo "== install test: FAILED: $*" >&2; exit 1; }

export PIP_CACHE_DIR=${PIP_CACHE_DIR:-$("$PYTHON" -m pip cache dir 2>/dev/null || echo "$WORK/pip-cache")}
export XDG_CACHE_HOME="$WORK/cache"  # the per-user numba cache of this test
unset NUMBA_CACHE_DIR PYTHONPATH
NUMBA_DIR="$XDG_CACHE_HOME/carshare-env/numba"
QUICK=(--policies shortest_path --seeds 1 --set horizon_s=120 --no-plots)

step "fresh venv in $WORK/venv"
"$PYTHON" -m venv "$WORK/venv"
PY="$WORK/venv/bin/python"
"$PY" -m pip install --quiet --upgrade pip

step 'pip install ".[eval]"'
"$PY" -m pip install --quiet ".[eval]"
SITE=$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
[ -f "$SITE/carshare_env/__init__.py" ] || fail "pip install .[eval] did not install carshare_env into $SITE"

step "the main command from the repo root (first run), then carshare-evaluate from elsewhere"
"$PY" evaluate.py --scenario paper_campus "${QUICK[@]}" --out "$WORK/run_repo" > "$WORK/run_repo.log" 2>&1 \
  || { cat "$WORK/run_repo.log"; fail "python evaluate.py after pip install .[eval]"; }
(cd "$WORK" && "$WORK/venv/bin/carshare-evaluate" --scenario paper_campus "${QUICK[@]}" --out "$WORK/run_site") \
  > "$WORK/run_site.log" 2>&1 || { cat "$WORK/run_site.log"; fail "carshare-evaluate after pip install .[eval]"; }
NOTICE="compiling the simulator's loops"
grep -q "$NOTICE" "$WORK/run_repo.log" || fail "no compile notice on the first run"
! grep -q "$NOTICE" "$WORK/run_site.log" \
  || fail "the installed copy compiled again instead of loading the checkout's cache"
leftover=$(find "$SITE/carshare_env" -name '*.nbi' -o -name '*.nbc' | head -3)
[ -z "$leftover" ] || fail "numba wrote its cache into the installed package: $leftover"
[ -n "$(find "$NUMBA_DIR" -name '*.nbi' 2>/dev/null | head -1)" ] || fail "no numba cache in $NUMBA_DIR"

step "pip install -e ."
"$PY" -m pip install --quiet -e .
[ ! -e "$SITE/carshare_env" ] || fail "pip install -e . left $SITE/carshare_env behind: $(find "$SITE/carshare_env" | head -5)"

step "import carshare_env and run carshare-evaluate from outside the repo root"
(cd "$WORK" && "$PY" -c "
import carshare_env, pathlib
assert hasattr(carshare_env, 'parallel_env'), carshare_env
assert pathlib.Path(carshare_env.__file__).resolve().is_relative_to(pathlib.Path('$REPO').resolve()), carshare_env.__file__
print('carshare_env from', carshare_env.__file__)
") || fail "import carshare_env after pip install -e ."
(cd "$WORK" && "$WORK/venv/bin/carshare-evaluate" --scenario paper_campus "${QUICK[@]}" --out "$WORK/run_editable") \
  > "$WORK/run_editable.log" 2>&1 || { cat "$WORK/run_editable.log"; fail "carshare-evaluate after pip install -e ."; }
grep -q "outputs in" "$WORK/run_editable.log" || fail "carshare-evaluate wrote no outputs"
! grep -q "$NOTICE" "$WORK/run_editable.log" || fail "the editable install compiled again"
step "passed"
