"""Every performance target in one run: prints target, measured value and pass/fail, writes
``benchmarks/results.json`` and ``benchmarks/results.md`` (the table docs/benchmarks.md
shows between its ``benchmarks:start`` / ``benchmarks:end`` markers, refreshed by a full run).

    python benchmarks/run.py            # the full run, < 10 min on 2 cores
    python benchmarks/run.py --quick    # a smoke run, < 1 min (CI), nothing in the docs

Each figure is the median of several repeats; each ratio comes from paired runs in this
process (the soak runs in a second process, on the other core, while the rest runs).
Timings vary with the machine's load: these are measurements, never test assertions.
To compare two versions of the code on these workloads, interleaved, see ``ab.py``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from env_throughput import EmptyParallelEnv  # noqa: E402
from env_throughput import run as run_steps  # noqa: E402

import carshare_env  # noqa: E402
from carshare_env.core import kernels, routing_kernels  # noqa: E402

DOCS_PAGE = HERE.parent / "docs" / "benchmarks.md"
START, END = "<!-- benchmarks:start -->", "<!-- benchmarks:end -->"


def median(xs):
    return float(statistics.median(xs))


def random_masked_actions(obs, rng) -> dict:
    return {a: int(rng.choice(np.flatnonzero(o["action_mask"]))) for a, o in obs.items()}


def env_sim_rate(env, sim_s: float, seed: int = 0) -> tuple[float, float]:
    """(sim s per wall s, env steps per wall s) of random masked actions from a reset."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    steps = 0
    t0 = time.perf_counter()
    while env.agents and env.sim.t < sim_s:
        obs, *_ = env.step(random_masked_actions(obs, rng))
        steps += 1
    wall = time.perf_counter() - t0
    return env.sim.t / wall, steps / wall


# ---------------------------------------------------------------------------- P1
def p1_step_cost(repeats: int, steps: int) -> dict:
    env = carshare_env.parallel_env("paper_campus")
    empty = EmptyParallelEnv(env)
    run_steps(env, 200)  # warm-up (compiled code loaded)
    try:
        from mpe2 import simple_spread_v3

        peer = simple_spread_v3.parallel_env(N=3, max_cycles=25)
        run_steps(peer, 50, masked=False)
    except ImportError:
        peer = None
    ours, base, other = [], [], []
    for r in range(repeats):  # interleaved: the three see the same machine state
        ours.append(run_steps(env, steps, seed=r)[0])
        base.append(run_steps(empty, steps, seed=r)[0])
        if peer is not None:
            other.append(run_steps(peer, steps, seed=r, masked=False)[0])
    out = {
        "env_step_us": median(ours) * 1e6,
        "empty_step_us": median(base) * 1e6,
        "ratio_to_empty": median([a / b for a, b in zip(ours, base)]),
    }
    if other:
        out["simple_spread_step_us"] = median(other) * 1e6
        out["ratio_to_simple_spread"] = median([a / b for a, b in zip(ours, other)])
    return out


# ---------------------------------------------------------------------------- P2, P3
def p2_city_rate(repeats: int, sim_s: float) -> dict:
    env = carshare_env.parallel_env("city_large")
    rates = [env_sim_rate(env, sim_s, seed=r) for r in range(repeats)]
    return {
        "sim_s_per_wall_s": median([r[0] for r in rates]),
        "env_steps_per_s": median([r[1] for r in rates]),
        "sim_s": sim_s,
        "repeats": repeats,
    }


class _Clock:
    """Exclusive wall time per category, for nested instrumented calls."""

    def __init__(self) -> None:
        self.total: dict[str, float] = {}
        self._stack: list[list] = []

    def wrap(self, obj, name: str, category: str) -> None:
        fn = getattr(obj, name)

        def timed(*args, **kwargs):
            self._stack.append([category, time.perf_counter(), 0.0])
            try:
                return fn(*args, **kwargs)
            finally:
                cat, t0, inner = self._stack.pop()
                dt = time.perf_counter() - t0
                self.total[cat] = self.total.get(cat, 0.0) + dt - inner
                if self._stack:
                    self._stack[-1][2] += dt

        setattr(obj, name, timed)


def p3_breakdown(sim_s: float) -> dict:
    """Wall time of city_large env steps split into routing, traffic, sensing/twin,
    observations and API (the rest: the env's step, actions, infos, per-tick glue).

    Ticks run one by one here (``compiled_loop = False``) so that each subsystem's
    compiled kernel is timed on its own; the same kernels run fused in normal use."""
    env = carshare_env.parallel_env("city_large")
    sim = env.sim
    sim.compiled_loop = False
    clock = _Clock()
    clock.wrap(sim.router, "costs_to", "routing")
    for name in ("route_weights", "slot_costs", "autopilot"):
        clock.wrap(sim.planner, name, "routing")
    clock.wrap(sim.traffic, "tick", "traffic")
    clock.wrap(sim.traffic, "apply_schedule", "traffic")
    clock.wrap(sim.twin, "sense", "sensing/twin")
    clock.wrap(sim, "_record_tick", "sensing/twin")
    clock.wrap(env.obs_builder, "build", "observations")
    clock.wrap(env, "_obs_dict", "observations")
    compiled = {
        name: getattr(routing_kernels, name) for name in ("decision_costs", "autopilot_in_loop")
    }
    for name in compiled:  # the compiled route searches (called through their module)
        clock.wrap(routing_kernels, name, "routing")
    rng = np.random.default_rng(0)
    try:
        obs, _ = env.reset(seed=0)
        clock.total.clear()
        t0 = time.perf_counter()
        while env.agents and sim.t < sim_s:
            obs, *_ = env.step(random_masked_actions(obs, rng))
        wall = time.perf_counter() - t0
    finally:  # the module's functions back, whatever happened
        for name, fn in compiled.items():
            setattr(routing_kernels, name, fn)
    parts = {
        k: clock.total.get(k, 0.0) for k in ("routing", "traffic", "sensing/twin", "observations")
    }
    parts["API"] = wall - sum(parts.values())
    share = {k: 100.0 * v / wall for k, v in parts.items()}
    worst = max((k for k in share if k != "routing"), key=share.get)
    return {
        "percent": share,
        "largest_non_routing": worst,
        "largest_non_routing_pct": share[worst],
        "wall_s": wall,
    }


# ---------------------------------------------------------------------------- P4
def p4_peak_rss(sim_s: float) -> dict:
    """Peak RSS of a fresh process that builds city_large and steps it for ``sim_s``."""
    code = (
        f"import sys, resource; sys.path.insert(0, {str(HERE)!r});"
        "import carshare_env; from run import env_sim_rate;"
        f"env = carshare_env.parallel_env('city_large'); env_sim_rate(env, {float(sim_s)!r});"
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=900
    )
    kb = int(out.stdout.strip().splitlines()[-1])
    return {"peak_rss_mib": kb / 1024.0, "sim_s": sim_s}


# ---------------------------------------------------------------------------- P5
def p5_training_share(rollouts: int, n_steps: int) -> dict:
    """MaskablePPO (the shipped config's hyperparameters, n_envs=4) on paper_campus: the share
    of training wall time spent inside the env's step/reset, and inside our VecEnv adapter."""
    import torch
    from carshare_agents.training import load_train_config
    from carshare_agents.vec_env import CarShareVecEnv
    from sb3_contrib import MaskablePPO

    cfg = load_train_config(HERE.parent / "configs" / "train" / "maskable_ppo_paper.yaml")
    torch.set_num_threads(1)
    venv = CarShareVecEnv("paper_campus", n_envs=cfg.n_envs, seed=0)
    kw = cfg.hyperparameters.sb3_kwargs()
    kw["n_steps"] = n_steps
    kw["batch_size"] = min(kw["batch_size"], n_steps * venv.num_envs)
    model = MaskablePPO("MultiInputPolicy", venv, seed=0, verbose=0, device="cpu", **kw)
    adapter = {"t": 0.0}
    real = venv.step_wait

    def timed():
        t0 = time.perf_counter()
        try:
            return real()
        finally:
            adapter["t"] += time.perf_counter() - t0

    venv.step_wait = timed
    venv.env_step_time_s = 0.0
    steps = rollouts * n_steps * venv.num_envs
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    wall = time.perf_counter() - t0
    return {
        "env_share_pct": 100.0 * venv.env_step_time_s / wall,
        "vec_env_share_pct": 100.0 * adapter["t"] / wall,
        "sb3_steps_per_s": steps / wall,
        "steps": steps,
    }


# ---------------------------------------------------------------------------- P6
def p6_vs_networkx(repeats: int, sim_s: float) -> dict:
    """grid_small under the autopilot for the same simulated window, ours and the reference,
    interleaved per repeat (same seed)."""
    from reference_nx import ReferenceSim

    from carshare_env.core.simulator import Simulator

    sim = Simulator("grid_small")
    sim.reset(0)
    sim.run(until_s=10.0)  # compiled code loaded
    ours, ref = [], []
    for r in range(repeats):
        sim.reset(r)
        t0 = time.perf_counter()
        sim.run(until_s=sim_s)
        ours.append(sim.t / (time.perf_counter() - t0))
        refsim = ReferenceSim("grid_small", seed=r)
        ref.append(sim_s / refsim.run(sim_s))
    return {
        "ours_sim_s_per_wall_s": median(ours),
        "networkx_sim_s_per_wall_s": median(ref),
        "speedup": median([a / b for a, b in zip(ours, ref)]),
        "sim_s": sim_s,
    }


# ---------------------------------------------------------------------------- P7
def p7_scaling(repeats: int, sim_s: float) -> dict:
    """city_large as shipped, with 2× background vehicles and with 2× CAVs, interleaved per
    repeat; each cost is the median of the per-repeat ratios."""
    envs = {
        "base": carshare_env.parallel_env("city_large"),
        "bg": carshare_env.parallel_env("city_large", traffic={"n_vehicles": 20_000}),
        "cav": carshare_env.parallel_env("city_large", fleet={"n_cavs": 400}),
    }
    rates = {k: [] for k in envs}
    for r in range(repeats):
        for k, env in envs.items():
            rates[k].append(env_sim_rate(env, sim_s, seed=r)[0])
    return {
        "base_sim_s_per_wall_s": median(rates["base"]),
        "double_background_cost": median([b / x for b, x in zip(rates["base"], rates["bg"])]),
        "double_cavs_cost": median([b / x for b, x in zip(rates["base"], rates["cav"])]),
        "sim_s": sim_s,
    }


# ---------------------------------------------------------------------------- traffic backends
def backends(sim_s: float) -> dict:
    """The micro backend (highway-env) next to the default meso one on paper_campus."""
    try:
        import highway_env  # noqa: F401
    except ImportError:
        return {}
    from core_throughput import micro_vs_meso

    return micro_vs_meso("paper_campus", sim_s)


# ---------------------------------------------------------------------------- soak
def start_soak(quick: bool, out: Path) -> subprocess.Popen:
    """The soak in a second process, pinned to the last core; this process keeps the others
    (on one core, both share it)."""
    args = [sys.executable, str(HERE / "soak.py"), "--out", str(out)] + (
        ["--quick"] if quick else []
    )
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if len(cores) >= 2:
        os.sched_setaffinity(proc.pid, {cores[-1]})
        os.sched_setaffinity(0, set(cores[:-1]))
    return proc


# ---------------------------------------------------------------------------- report
def rows(r: dict) -> list[tuple[str, str, str, str, bool | None]]:
    """(id, workload, target, measured, passed)."""
    p1, p2, p3, p4, p5, p6, p7, s = (
        r.get(k, {}) for k in ("P1", "P2", "P3", "P4", "P5", "P6", "P7", "soak")
    )
    out = [
        (
            "P1",
            "paper_campus env step ÷ empty ParallelEnv step (default infos and mask)",
            "≤ 5×",
            f"{p1['ratio_to_empty']:.1f}×"
            f" ({p1['env_step_us']:.0f} vs {p1['empty_step_us']:.0f} µs)",
            p1["ratio_to_empty"] <= 5,
        ),
    ]
    if "ratio_to_simple_spread" in p1:
        out.append(
            (
                "P1",
                "paper_campus env step ÷ mpe2 simple_spread_v3 (N=3) step",
                "< 1×",
                f"{p1['ratio_to_simple_spread']:.2f}× ({p1['simple_spread_step_us']:.0f} µs)",
                p1["ratio_to_simple_spread"] < 1,
            )
        )
    out += [
        (
            "P2",
            "city_large simulated s per wall s (env, random masked actions)",
            "≥ 50",
            f"{p2['sim_s_per_wall_s']:.1f}",
            p2["sim_s_per_wall_s"] >= 50,
        ),
        (
            "P3",
            "city_large wall time: largest part but routing (tick by tick, same kernels)",
            "≤ 30 %",
            f"{p3['largest_non_routing']} {p3['largest_non_routing_pct']:.0f} % ("
            + ", ".join(f"{k} {v:.0f} %" for k, v in p3["percent"].items())
            + ")",
            p3["largest_non_routing_pct"] <= 30,
        ),
        (
            "P4",
            "city_large peak RSS",
            "≤ 1 GiB",
            f"{p4['peak_rss_mib']:.0f} MiB",
            p4["peak_rss_mib"] <= 1024,
        ),
        (
            "P5",
            "env share of MaskablePPO training wall time (paper_campus)",
            "≤ 25 %",
            f"{p5['env_share_pct']:.0f} % (with the VecEnv adapter {p5['vec_env_share_pct']:.0f} %;"
            f" {p5['sb3_steps_per_s']:.0f} SB3 steps/s)",
            p5["env_share_pct"] <= 25,
        ),
        (
            "P6",
            "grid_small speed ÷ per-vehicle networkx reference",
            "≥ 50×",
            f"{p6['speedup']:.0f}× ({p6['ours_sim_s_per_wall_s']:,.0f} vs"
            f" {p6['networkx_sim_s_per_wall_s']:,.0f} sim s/s)",
            p6["speedup"] >= 50,
        ),
        (
            "P7",
            "city_large cost of 2× background vehicles (20,000)",
            "< 1.5×",
            f"{p7['double_background_cost']:.2f}×",
            p7["double_background_cost"] < 1.5,
        ),
        (
            "P7",
            "city_large cost of 2× CAVs (400)",
            "≤ 2×",
            f"{p7['double_cavs_cost']:.2f}×",
            p7["double_cavs_cost"] <= 2,
        ),
    ]
    if r.get("backends"):
        b = r["backends"]
        out.append(
            (
                "info",
                "paper_campus sim s per wall s: meso (default) / micro (highway-env)",
                "",
                f"{b['meso']['sim_s_per_wall_s']:,.0f} / {b['micro']['sim_s_per_wall_s']:,.0f}"
                f" (micro {b['micro_slowdown']:.0f}× slower)",
                None,
            )
        )
    if s:
        out.append(
            (
                "soak",
                f"paper_campus {s['steps']:,} env steps with resets: RSS growth",
                "< 5 %",
                f"{s['rss_growth_pct']:+.2f} % ({s['steps_per_s']:,.0f} steps/s, {s['episodes']:,}"
                " episodes)",
                abs(s["rss_growth_pct"]) < 5,
            )
        )
    return out


def markdown(r: dict) -> str:
    lines = ["| # | workload | target | measured | |", "|---|---|---|---|---|"]
    for pid, work, target, measured, ok in rows(r):
        verdict = "" if ok is None else "pass" if ok else "**fail**"
        lines.append(f"| {pid} | {work} | {target} | {measured} | {verdict} |")
    meta = r["meta"]
    lines.append("")
    lines.append(
        f"`python benchmarks/run.py` on {meta['machine']}, {meta['date']}, numba {meta['numba']},"
        f" {meta['wall_s']:.0f} s in all (the soak pinned to one core, the rest to the other;"
        f" load average at the end {meta['load_average_1_5_15'][0]:.1f})."
    )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--quick",
        action="store_true",
        help="a smoke run under a minute (numbers not representative)",
    )
    ap.add_argument(
        "--no-docs",
        "--no-readme",
        dest="no_docs",
        action="store_true",
        help="do not refresh the table in docs/benchmarks.md",
    )
    args = ap.parse_args()
    q = args.quick
    t_start = time.perf_counter()
    soak_out = HERE / ("results_soak_quick.json" if q else "results_soak.json")
    soak = start_soak(q, soak_out)
    res: dict = {}
    steps = [
        ("P1", lambda: p1_step_cost(repeats=1 if q else 5, steps=300 if q else 2000)),
        ("P2", lambda: p2_city_rate(repeats=1 if q else 3, sim_s=15.0 if q else 60.0)),
        ("P3", lambda: p3_breakdown(sim_s=15.0 if q else 60.0)),
        ("P4", lambda: p4_peak_rss(sim_s=15.0 if q else 60.0)),
        ("P5", lambda: p5_training_share(rollouts=1 if q else 3, n_steps=64 if q else 256)),
        ("P6", lambda: p6_vs_networkx(repeats=1 if q else 3, sim_s=60.0 if q else 600.0)),
        ("P7", lambda: p7_scaling(repeats=1 if q else 3, sim_s=10.0 if q else 30.0)),
        ("backends", lambda: backends(sim_s=20.0 if q else 120.0)),
    ]
    for key, fn in steps:
        t0 = time.perf_counter()
        res[key] = fn()
        print(f"[{key} {time.perf_counter() - t0:.0f} s] {json.dumps(res[key])}", flush=True)
    stdout, stderr = soak.communicate(timeout=1800)
    if soak.returncode != 0:
        raise SystemExit(f"soak failed:\n{stderr}")
    res["soak"] = json.loads(soak_out.read_text())
    res["meta"] = {
        "machine": f"{os.cpu_count()} cores, {platform.machine()},"
        f" Python {platform.python_version()}",
        "date": time.strftime("%Y-%m-%d"),
        "numba": getattr(kernels.numba, "__version__", "absent"),
        "compiled": kernels.AVAILABLE,  # simulator.kernels: auto
        "quick": q,
        "wall_s": time.perf_counter() - t_start,
        "load_average_1_5_15": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "peak_rss_mib_this_process": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }
    table = rows(res)
    width = max(len(w) for _, w, *_ in table)
    print()
    for pid, work, target, measured, ok in table:
        verdict = "" if ok is None else "PASS" if ok else "FAIL"
        print(f"{pid:<5} {work:<{width}}  {target:<14} {verdict:<4}  {measured}")
    print(f"\n{res['meta']['wall_s']:.0f} s in all")
    name = "results_quick" if q else "results"
    (HERE / f"{name}.json").write_text(json.dumps(res, indent=2))
    md = markdown(res)
    (HERE / f"{name}.md").write_text(md + "\n")
    if not q and not args.no_docs and DOCS_PAGE.exists():
        text = DOCS_PAGE.read_text()
        if START in text and END in text:
            head, rest = text.split(START, 1)
            _, tail = rest.split(END, 1)
            DOCS_PAGE.write_text(f"{head}{START}\n{md}\n{END}{tail}")


if __name__ == "__main__":
    main()
