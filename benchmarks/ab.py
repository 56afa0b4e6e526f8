"""Interleaved A/B timing of two versions of the code on the workloads of ``benchmarks/run.py``:
is B slower than A, and by how much?

    python benchmarks/ab.py main HEAD                    # two git revisions of this repository
    python benchmarks/ab.py ffdda25 .                    # a revision against this checkout as it is
    python benchmarks/ab.py /work/wt-old /work/wt-new    # two existing checkouts (worktrees)
    python benchmarks/ab.py main . --quick               # a smoke run: p1 and p6, little work
    python benchmarks/ab.py main . --rounds 15 --workloads p1_env_step,p2_city --out ab.json

Each side is a git revision (checked out with ``git worktree add --detach`` in a temporary
folder, removed at the end unless ``--keep``) or the path of a checkout, used as it is
(uncommitted changes included). Each side runs in a worker process of its own, with
``PYTHONPATH`` at its checkout and an import hook that maps ``carshare_env``,
``carshare_baselines`` and ``carshare_agents`` to that checkout (an editable install would
otherwise supply the last two from wherever it points). Each worker reports the files it
imported, and the run stops if they are not in its checkout. The measuring code (this file and
``env_throughput.py``) is the same for both sides: only the code under test differs.

Every workload is warmed up once per side (compiled code loaded; the first run in a fresh
worktree compiles and fills its numba cache), then runs ``--rounds`` times, A and B in turn,
the side that goes first alternating from round to round (A B, B A, A B, ...). Only one
worker runs at a time. For each round the ratio is B's time over A's time (> 1: B slower).
The report gives per workload each side's median, the median of the ratios with a 95 %
percentile bootstrap interval (10,000 resamples, generator seed 0) and the min-max band, and a
verdict against ``--tolerance`` (default 0.05: B no more than 5 % slower):

- ``not slower``: the interval's upper end is at most 1 + tolerance (``faster`` when it is
  below 1);
- ``slower``: the interval's lower end is above 1 + tolerance;
- ``undecided``: the interval straddles 1 + tolerance (more rounds, or a quieter machine);
- none with fewer than 5 rounds.

``--quick`` is a smoke run (by default 3 rounds of the p1 and p6 workloads, a few seconds of
work per side, so no verdict); the real comparison is the default, 10 rounds of all but p7
(a few minutes on a quiet machine, most of it building city_large and warming up).

Workloads (``--workloads``, comma-separated; default all but the p7 ones):

- ``p1_env_step``: paper_campus env step with random masked actions, default options
  (``carshare_env.parallel_env("paper_campus")``) [µs per step];
- ``p1_empty_step``: an empty ParallelEnv with the same agents and spaces (a control: both
  sides run the same code, so its ratio shows the noise) [µs per step];
- ``p1_ratio``: the two above as P1's ratio, env step ÷ empty step, per round [×];
- ``p1_on_demand_step``: campus_on_demand env step with random masked actions, where the
  on-demand service makes every tick a Python tick (no fused loop) [µs per step];
- ``p2_city``: city_large with random masked actions, from a reset [simulated s per wall s];
- ``p6_grid``: grid_small under the autopilot (the bare ``Simulator``) [simulated s per wall s];
- ``p7_city_2x_background``, ``p7_city_2x_cavs``: city_large with 20,000 background vehicles
  / 400 CAVs [simulated s per wall s] (each builds another city; not by default);
- ``startup``: a fresh process that imports carshare_env, builds paper_campus, resets and
  steps once, numba cache warm [s].

Timings vary with the machine's load: these are measurements, never a test. Exit code 0
whatever the verdicts (2 for bad arguments, 1 if a side cannot run).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.abc
import importlib.util
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
# the project's import names -> their folders in a checkout (pyproject's package-dir)
PACKAGES = {
    "carshare_env": "carshare_env",
    "carshare_baselines": "baselines",
    "carshare_agents": "agents",
}

# name -> (unit, higher is better, what it runs)
WORKLOADS = {
    "p1_env_step": ("µs/step", False, "paper_campus env step, random masked actions"),
    "p1_empty_step": ("µs/step", False, "empty ParallelEnv step (control)"),
    "p1_ratio": ("×", False, "P1: env step ÷ empty step"),
    "p1_on_demand_step": ("µs/step", False, "campus_on_demand env step (Python ticks)"),
    "p2_city": ("sim s/s", True, "city_large, random masked actions"),
    "p6_grid": ("sim s/s", True, "grid_small Simulator under the autopilot"),
    "p7_city_2x_background": ("sim s/s", True, "city_large, 20,000 background vehicles"),
    "p7_city_2x_cavs": ("sim s/s", True, "city_large, 400 CAVs"),
    "startup": ("s", False, "fresh process: import, build paper_campus, reset, one step"),
}
DEFAULT = [w for w in WORKLOADS if not w.startswith("p7")]
QUICK = ["p1_env_step", "p1_empty_step", "p1_ratio", "p6_grid"]
MIN_ROUNDS = 5  # for a verdict
DERIVED = {"p1_ratio": ("p1_env_step", "p1_empty_step")}
# the env-step workloads and the env each steps
STEP_ENVS = {
    "p1_env_step": "paper_campus",
    "p1_empty_step": "empty",
    "p1_on_demand_step": "campus_on_demand",
}
CITY = {
    "p2_city": {},
    "p7_city_2x_background": {"traffic": {"n_vehicles": 20_000}},
    "p7_city_2x_cavs": {"fleet": {"n_cavs": 400}},
}


def params(quick: bool) -> dict:
    """Work per timed run: a few seconds per side in all with ``--quick``."""
    if quick:
        return {"p1_steps": 300, "city_sim_s": 5.0, "grid_sim_s": 600.0, "grid_repeats": 2}
    return {"p1_steps": 2000, "city_sim_s": 40.0, "grid_sim_s": 600.0, "grid_repeats": 20}


# ---------------------------------------------------------------------------- worker side
class _CheckoutFinder(importlib.abc.MetaPathFinder):
    """Finds the project's top-level packages in one checkout (ahead of an editable install)."""

    def __init__(self, root: Path) -> None:
        self.root = root

    def find_spec(self, name, path=None, target=None):
        if name not in PACKAGES:
            return None
        folder = self.root / PACKAGES[name]
        return importlib.util.spec_from_file_location(
            name, folder / "__init__.py", submodule_search_locations=[str(folder)]
        )


def _use_checkout(root: Path) -> None:
    sys.meta_path.insert(0, _CheckoutFinder(root))
    sys.path.insert(1, str(root))  # PYTHONPATH has it too; after this folder (env_throughput)


def _imported_from(root: Path) -> dict:
    """Where the project's packages come from, and whether that is inside ``root``."""
    import carshare_agents
    import carshare_baselines

    import carshare_env

    files = {m.__name__: m.__file__ for m in (carshare_env, carshare_baselines, carshare_agents)}
    inside = all(Path(f).resolve().is_relative_to(root.resolve()) for f in files.values())
    numba = None
    with contextlib.suppress(Exception):
        from carshare_env.core import kernels

        numba = bool(getattr(kernels, "ENABLED", kernels.AVAILABLE))  # older trees: ENABLED
    return {
        "files": files,
        "inside": inside,
        "compiled": numba,
        "version": carshare_env.__version__,
    }


class _Workloads:
    """The timed work, on envs built once per worker."""

    def __init__(self, p: dict) -> None:
        self.p = p
        self.envs: dict = {}

    def env(self, key: str):
        if key not in self.envs:
            from env_throughput import EmptyParallelEnv

            import carshare_env

            if key in ("paper_campus", "campus_on_demand"):
                self.envs[key] = carshare_env.parallel_env(key)
            elif key == "empty":
                self.envs[key] = EmptyParallelEnv(self.env("paper_campus"))
            else:
                self.envs[key] = carshare_env.parallel_env("city_large", **CITY[key])
        return self.envs[key]

    def run(self, name: str, seed: int, warm: bool = False) -> float:
        """One timed run: seconds per step (p1) or simulated s per wall s."""
        from env_throughput import run as run_steps

        p = self.p
        if name in STEP_ENVS:
            env = self.env(STEP_ENVS[name])
            return run_steps(env, 200 if warm else p["p1_steps"], seed=seed)[0] * 1e6
        if name in CITY:
            return self._city(self.env(name), 5.0 if warm else p["city_sim_s"], seed)
        if name == "p6_grid":
            return self._grid(1 if warm else p["grid_repeats"], p["grid_sim_s"], seed)
        raise ValueError(f"unknown workload {name!r}")

    @staticmethod
    def _city(env, sim_s: float, seed: int) -> float:
        """benchmarks/run.py's env_sim_rate: random masked actions from a reset."""
        import numpy as np

        rng = np.random.default_rng(seed)
        obs, _ = env.reset(seed=seed)
        t0 = time.perf_counter()
        while env.agents and env.sim.t < sim_s:
            acts = {a: int(rng.choice(np.flatnonzero(o["action_mask"]))) for a, o in obs.items()}
            obs, *_ = env.step(acts)
        return env.sim.t / (time.perf_counter() - t0)

    def _grid(self, repeats: int, sim_s: float, seed: int) -> float:
        if "grid" not in self.envs:
            from carshare_env.core.simulator import Simulator

            self.envs["grid"] = Simulator("grid_small")
        sim = self.envs["grid"]
        done = wall = 0.0
        for k in range(repeats):
            sim.reset(seed * 1000 + k)
            t0 = time.perf_counter()
            sim.run(until_s=sim_s)
            wall += time.perf_counter() - t0
            done += sim.t
        return done / wall


def worker(root: Path) -> None:
    """Answers one JSON request per stdin line on the original stdout (the code under test
    prints to stderr, where fd 1 now points)."""
    _use_checkout(root)
    reply = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    work = None
    for line in sys.stdin:
        req = json.loads(line)
        try:
            if req["cmd"] == "info":
                out = _imported_from(root)
            elif req["cmd"] == "params":
                work = _Workloads(req["params"])
                out = {}
            else:
                value = work.run(req["workload"], req.get("seed", 0), warm=req["cmd"] == "warm")
                out = {"value": value}
        except Exception as exc:  # reported to the driver, which goes on with the others
            out = {"error": f"{type(exc).__name__}: {exc}"}
        reply.write(json.dumps(out) + "\n")


def startup_probe(root: Path) -> None:
    _use_checkout(root)
    import carshare_env

    env = carshare_env.parallel_env("paper_campus")
    env.reset(seed=0)
    env.step({a: 0 for a in env.agents})
    print(carshare_env.__file__)


# ---------------------------------------------------------------------------- driver side
def _git(repo: Path, *args: str) -> str:
    return subprocess.run(
        ["git", "-C", str(repo), *args], capture_output=True, text=True, check=True
    ).stdout.strip()


def checkout(spec: str, repo: Path, tmp: Path, label: str) -> tuple[Path, str]:
    """(the checkout's folder, a description): an existing folder, or a new worktree of ``spec``."""
    path = Path(spec).expanduser()
    if path.is_dir():
        root = Path(_git(path, "rev-parse", "--show-toplevel"))
        dirty = " + uncommitted changes" if _git(root, "status", "--porcelain") else ""
        return root, f"{root} at {_git(root, 'rev-parse', '--short', 'HEAD')}{dirty}"
    sha = _git(repo, "rev-parse", "--verify", f"{spec}^{{commit}}")
    root = tmp / label
    _git(repo, "worktree", "add", "--detach", str(root), sha)
    return root, f"{spec} = {sha[:10]} (worktree {root})"


class Side:
    def __init__(self, label: str, root: Path, cpu: int | None) -> None:
        self.label, self.root, self.cpu = label, root, cpu
        self.proc = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), "--worker", str(root)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env=self.environ(),
            preexec_fn=self._pin,
        )

    def environ(self) -> dict:
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            [str(self.root)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else [])
        )
        return env

    def _pin(self) -> None:
        if self.cpu is not None:
            os.sched_setaffinity(0, {self.cpu})

    def ask(self, **req) -> dict:
        self.proc.stdin.write(json.dumps(req) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"side {self.label}: the worker died (see its stderr above)")
        return json.loads(line)

    def startup(self) -> float:
        t0 = time.perf_counter()
        subprocess.run(
            [sys.executable, str(Path(__file__).resolve()), "--startup-probe", str(self.root)],
            env=self.environ(),
            preexec_fn=self._pin,
            check=True,
            capture_output=True,
            text=True,
        )
        return time.perf_counter() - t0

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(timeout=60)


def bootstrap_median(ratios: list[float], resamples: int = 10_000) -> tuple[float, float]:
    """95 % percentile bootstrap interval of the median (generator seed 0)."""
    import numpy as np

    x = np.asarray(ratios, dtype=float)
    rng = np.random.default_rng(0)
    meds = np.median(x[rng.integers(0, len(x), size=(resamples, len(x)))], axis=1)
    lo, hi = np.percentile(meds, [2.5, 97.5])
    return float(lo), float(hi)


def summarize(a: list[float], b: list[float], higher_better: bool, tolerance: float) -> dict:
    """Per-round B/A time ratios (> 1: B slower) and the verdict; values are per-round results
    in the workload's unit (a rate when ``higher_better``)."""
    ratios = [(x / y) if higher_better else (y / x) for x, y in zip(a, b)]
    lo, hi = bootstrap_median(ratios)
    if len(ratios) < MIN_ROUNDS:
        verdict = f"none (fewer than {MIN_ROUNDS} rounds)"
    elif hi <= 1 + tolerance:
        verdict = "faster" if hi < 1 else "not slower"
    elif lo > 1 + tolerance:
        verdict = "slower"
    else:
        verdict = "undecided"
    return {
        "a_median": statistics.median(a),
        "b_median": statistics.median(b),
        "ratio_median": statistics.median(ratios),
        "ratio_ci95": [lo, hi],
        "ratio_min_max": [min(ratios), max(ratios)],
        "ratios": ratios,
        "verdict": verdict,
    }


def measure(sides: list[Side], workloads: list[str], rounds: int, quick: bool) -> dict:
    timed = [w for w in workloads if w not in DERIVED]
    for w, parts in DERIVED.items():
        if w in workloads:
            timed += [p for p in parts if p not in timed]
    values: dict[str, dict[str, list]] = {w: {s.label: [] for s in sides} for w in timed}
    errors: dict[str, str] = {}
    for side in sides:
        side.ask(cmd="params", params=params(quick))
        for w in timed:
            if w == "startup":
                try:
                    side.startup()
                except subprocess.CalledProcessError as exc:
                    errors[w] = f"{side.label}: {exc.stderr.strip().splitlines()[-1:]}"
                continue
            t0 = time.perf_counter()
            res = side.ask(cmd="warm", workload=w)
            if "error" in res:
                errors[w] = f"{side.label}: {res['error']}"
            print(f"  warm-up {side.label} {w}: {time.perf_counter() - t0:.1f} s", flush=True)
    timed = [w for w in timed if w not in errors]
    t0 = time.perf_counter()
    for r in range(rounds):
        order = sides if r % 2 == 0 else sides[::-1]
        for w in timed:
            for side in order:
                if w == "startup":
                    values[w][side.label].append(side.startup())
                    continue
                res = side.ask(cmd="run", workload=w, seed=r)
                if "error" in res:
                    raise RuntimeError(f"side {side.label}, {w}, round {r}: {res['error']}")
                values[w][side.label].append(res["value"])
        print(f"  round {r + 1}/{rounds} done ({time.perf_counter() - t0:.0f} s)", flush=True)
    for w, (num, den) in DERIVED.items():
        if w in workloads and (num in errors or den in errors):
            errors[w] = f"needs {num} and {den}"
        elif w in workloads:
            values[w] = {
                s.label: [x / y for x, y in zip(values[num][s.label], values[den][s.label])]
                for s in sides
            }
    return {"values": values, "errors": errors}


def report(res: dict, workloads: list[str], tolerance: float) -> list[dict]:
    rows = []
    for w in workloads:
        if w in res["errors"] or w not in res["values"]:
            rows.append({"workload": w, "error": res["errors"].get(w, "not run")})
            continue
        unit, higher, what = WORKLOADS[w]
        v = res["values"][w]
        rows.append(
            {
                "workload": w,
                "unit": unit,
                "what": what,
                **summarize(v["A"], v["B"], higher, tolerance),
            }
        )
    return rows


def print_table(rows: list[dict], tolerance: float) -> None:
    print(
        f"\n{'workload':<22} {'unit':<8} {'A median':>10} {'B median':>10}  "
        f"{'B/A time [95 % CI]':<22} {'min-max':<13} verdict (tolerance {tolerance:.0%})"
    )
    for r in rows:
        if "error" in r:
            print(f"{r['workload']:<22} error: {r['error']}")
            continue
        lo, hi = r["ratio_ci95"]
        mn, mx = r["ratio_min_max"]
        print(
            f"{r['workload']:<22} {r['unit']:<8} {r['a_median']:>10.4g} {r['b_median']:>10.4g}  "
            f"{r['ratio_median']:.3f} [{lo:.3f}, {hi:.3f}]   {mn:.3f}-{mx:.3f}   {r['verdict']}"
        )
    print("B/A time: B's time over A's for the same work in the same round (> 1: B slower).")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("a", nargs="?", help="side A: a git revision or a checkout's folder")
    ap.add_argument("b", nargs="?", help="side B: a git revision or a checkout's folder")
    ap.add_argument("--rounds", type=int, default=None, help="timed rounds (default 10; 3 quick)")
    ap.add_argument(
        "--workloads",
        default=None,
        help=f"comma-separated (default {','.join(DEFAULT)}; with --quick {','.join(QUICK)})",
    )
    ap.add_argument("--tolerance", type=float, default=0.05, help="B may be this much slower")
    ap.add_argument("--quick", action="store_true", help="a smoke run: little work per round")
    ap.add_argument("--cpu", type=int, default=None, help="pin both sides to this CPU")
    ap.add_argument("--repo", type=Path, default=HERE.parent, help="where revisions are resolved")
    ap.add_argument("--keep", action="store_true", help="keep the worktrees (their paths printed)")
    ap.add_argument("--out", type=Path, default=None, help="also write the results as JSON")
    ap.add_argument("--worker", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--startup-probe", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        worker(args.worker)
        return 0
    if args.startup_probe:
        startup_probe(args.startup_probe)
        return 0
    if not (args.a and args.b):
        ap.error("give two sides: git revisions or checkout folders")
    chosen = args.workloads or ",".join(QUICK if args.quick else DEFAULT)
    workloads = [w.strip() for w in chosen.split(",") if w.strip()]
    unknown = [w for w in workloads if w not in WORKLOADS]
    if unknown:
        ap.error(f"unknown workload(s) {unknown}; known: {', '.join(WORKLOADS)}")
    rounds = args.rounds or (3 if args.quick else 10)
    if rounds < 2:
        ap.error("--rounds must be at least 2")
    tmp = Path(tempfile.mkdtemp(prefix="carshare-ab-"))
    made: list[Path] = []
    sides: list[Side] = []
    t_start = time.perf_counter()
    try:
        described = {}
        for label, spec in (("A", args.a), ("B", args.b)):
            root, desc = checkout(spec, args.repo.resolve(), tmp, label)
            if root.is_relative_to(tmp):
                made.append(root)
            described[label] = desc
            sides.append(Side(label, root, args.cpu))
        for side in sides:
            info = side.ask(cmd="info")
            if "error" in info:
                print(f"side {side.label} cannot import the project: {info['error']}")
                return 1
            print(f"{side.label}: {described[side.label]}")
            for name, f in info["files"].items():
                print(f"   {name} from {f}")
            if not info["inside"]:
                print(f"side {side.label} imports code from outside {side.root}: stopping")
                return 1
            described[side.label] = {"spec": described[side.label], **info}
        print(f"{rounds} rounds of {', '.join(workloads)}{' (quick)' if args.quick else ''}")
        res = measure(sides, workloads, rounds, args.quick)
        rows = report(res, workloads, args.tolerance)
        print_table(rows, args.tolerance)
        wall = time.perf_counter() - t_start
        print(f"{wall:.0f} s in all")
        if args.out:
            meta = {
                "sides": described,
                "rounds": rounds,
                "quick": args.quick,
                "tolerance": args.tolerance,
                "params": params(args.quick),
                "cpu": args.cpu,
                "machine": f"{os.cpu_count()} cores, {platform.machine()}, "
                f"Python {platform.python_version()}",
                "date": time.strftime("%Y-%m-%d %H:%M"),
                "load_average_1_5_15": list(os.getloadavg()),
                "wall_s": wall,
            }
            args.out.write_text(json.dumps({"meta": meta, "workloads": rows}, indent=2) + "\n")
        return 0
    finally:
        for side in sides:
            with contextlib.suppress(Exception):
                side.close()
        if args.keep and made:
            print("worktrees kept (pass a folder as a side to reuse it and its numba cache):")
            print("  " + " ".join(str(p) for p in made))
        else:
            for root in made:
                subprocess.run(
                    ["git", "-C", str(args.repo), "worktree", "remove", "--force", str(root)],
                    capture_output=True,
                )
            with contextlib.suppress(OSError):
                os.rmdir(tmp)


if __name__ == "__main__":
    sys.exit(main())
