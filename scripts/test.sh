#!/usr/bin/env bash
# The test command (what CI runs): the main suite in the current Python environment, then the
# RLlib suite in a venv of its own, because ray[rllib] pins gymnasium 1.2.2 and the main
# environment runs gymnasium 1.4, then the install-order test (scripts/test_install.sh: the
# README's pip install ".[eval]", a run, pip install -e . in a fresh venv; a few minutes), then
# the integration suites (examples/ trained by each MARL library, tests/integrations) in three
# venvs: TorchRL + skrl + Tianshou together, BenchMARL (pins torchrl < 0.12) and AgileRL (pins
# pettingzoo < 1.27) each alone. The integration suites run with CARSHARE_REQUIRE_INTEGRATIONS=1:
# a library that does not import fails, never skips. The docs suite installs the docs extra into
# the current Python (no torch needed) and builds the site (mkdocs.yml, docs/) into site/ with
# warnings as errors (a broken link or anchor, a docstring the API reference cannot render).
#
#   bash scripts/test.sh                # every suite
#   bash scripts/test.sh main           # the main suite only
#   bash scripts/test.sh rllib          # the RLlib suite only
#   bash scripts/test.sh install        # the install-order test only
#   bash scripts/test.sh integrations   # the integration suites only
#   bash scripts/test.sh docs           # the docs site build only
#
# PYTHON (default: python) is the interpreter of the main environment and creates the RLlib
# venv; RLLIB_VENV (default: .venv-rllib in the repo, git-ignored) is that venv's folder, and
# INT_VENV (default: .venv-int) the prefix of the integration venvs (-main, -benchmarl, -agilerl).
# Venvs are kept between runs and pip uses its cache, so a second run installs little.
# Every environment installs torch==2.13.0 first (a CPU build works; any torch >= 2.1, CPU or
# CUDA, runs the project): without a pin, pip may pick a multi-GB CUDA build.
# pytest's exit code 5 (no test collected) counts as a failure for either suite. The last line
# names each suite that ran with its exit code: "tests passed: ..." (exit 0), or "tests
# failed: ..." on stderr (exit 1).
set -uo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python}
RLLIB_VENV=${RLLIB_VENV:-.venv-rllib}
INT_VENV=${INT_VENV:-.venv-int}
WHICH=${1:-all}
case "$WHICH" in all | main | rllib | install | integrations | docs) ;;
  *) echo "usage: bash scripts/test.sh [all|main|rllib|install|integrations|docs]" >&2
     exit 2 ;;
esac

# run_suite NAME PYTHON PYTEST_ARGS...: echoes the outcome, returns pytest's code (5 -> 1)
run_suite() {
  local name=$1 py=$2
  shift 2
  echo "== $name suite: $py -m pytest $*"
  "$py" -m pytest "$@"
  local rc=$?
  if [ "$rc" -eq 5 ]; then
    echo "== $name suite: pytest collected no tests: failing" >&2
    rc=1
  fi
  echo "== $name suite: exit $rc"
  return "$rc"
}

# record NAME RC: the suite NAME ran and exited RC (for the closing line)
results=()
record() {
  results+=("$1 suite exit $2")
  [ "$2" -eq 0 ] || any_failed=1
}

# summary: the closing line, naming each suite that ran and its exit code ("tests passed: ..."
# on stdout, or "tests failed: ..." on stderr and returns 1)
summary() {
  local line
  printf -v line '%s, ' "${results[@]}"
  line=${line%, }
  if [ "${any_failed:-0}" -ne 0 ]; then
    echo "tests failed: $line" >&2
    return 1
  fi
  echo "tests passed: $line"
}

# venv_with DIR PIP_ARGS...: creates the venv DIR if missing, installs torch==2.13.0, then PIP_ARGS
venv_with() {
  local dir=$1
  shift
  { [ -x "$dir/bin/python" ] || "$PYTHON" -m venv "$dir"; } \
    && "$dir/bin/python" -m pip install --quiet --upgrade pip \
    && "$dir/bin/python" -m pip install --quiet torch==2.13.0 \
    && "$dir/bin/python" -m pip install --quiet "$@"
}

if [ "$WHICH" = all ] || [ "$WHICH" = main ]; then
  set -e
  "$PYTHON" -m pip install --quiet torch==2.13.0
  "$PYTHON" -m pip install --quiet -e ".[dev,train,eval,render,micro]"
  set +e
  run_suite main "$PYTHON" -q
  record main $?
fi
if [ "$WHICH" = all ] || [ "$WHICH" = docs ]; then
  echo "== docs suite: mkdocs build --strict"
  "$PYTHON" -m pip install --quiet -e ".[docs]" \
    && NO_MKDOCS_2_WARNING=1 "$PYTHON" -m mkdocs build --strict --site-dir site
  docs_rc=$?
  echo "== docs suite: exit $docs_rc"
  record docs "$docs_rc"
fi
if [ "$WHICH" = all ] || [ "$WHICH" = rllib ]; then
  set -e
  if [ ! -x "$RLLIB_VENV/bin/python" ]; then
    "$PYTHON" -m venv "$RLLIB_VENV"
  fi
  "$RLLIB_VENV/bin/python" -m pip install --quiet --upgrade pip
  "$RLLIB_VENV/bin/python" -m pip install --quiet torch==2.13.0
  "$RLLIB_VENV/bin/python" -m pip install --quiet -e ".[rllib,dev,train,eval]"
  set +e
  # the RLlib tests, and the env's API tests again on RLlib's gymnasium
  run_suite rllib "$RLLIB_VENV/bin/python" -q tests/rllib tests/test_env_api.py
  record rllib $?
fi
if [ "$WHICH" = all ] || [ "$WHICH" = install ]; then
  echo "== install suite: bash scripts/test_install.sh"
  PYTHON="$PYTHON" bash scripts/test_install.sh
  install_rc=$?
  echo "== install suite: exit $install_rc"
  record install "$install_rc"
fi
if [ "$WHICH" = all ] || [ "$WHICH" = integrations ]; then
  t0=$SECONDS
  # venv suffix : extras : libraries (tests/integrations/test_<library>.py)
  suites=("main:torchrl,skrl,tianshou,dev:torchrl skrl tianshou" "benchmarl:benchmarl,dev:benchmarl"
          "agilerl:agilerl,dev:agilerl")
  for suite in "${suites[@]}"; do
    IFS=: read -r suffix extras libs <<<"$suite"
    files=()
    for lib in $libs; do files+=("tests/integrations/test_$lib.py"); done
    if ! venv_with "$INT_VENV-$suffix" -e ".[$extras]"; then
      record "integrations ($libs) install" 1
      summary
      exit 1
    fi
    CARSHARE_REQUIRE_INTEGRATIONS=1 run_suite "integrations ($libs)" "$INT_VENV-$suffix/bin/python" -q -p no:cacheprovider "${files[@]}"
    record "integrations ($libs)" $?
  done
  echo "== integration suites: $((SECONDS - t0)) s including installs"
fi
summary || exit 1
