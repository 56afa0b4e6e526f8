"""Soak: many env steps on one scenario, resetting at every episode end, sampling RSS.

    python benchmarks/soak.py [--steps 1000000] [--every 100000] [--quick]

Reports steps/s over the whole run and the RSS growth from the first sample to the last
(nothing may accumulate per step: logs, histories, caches). Not a test.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import carshare_env


def rss_kb() -> int:
    with open("/proc/self/status") as fh:
        return int(next(line for line in fh if line.startswith("VmRSS")).split()[1])


def soak(scenario: str, steps: int, every: int, seed: int = 0) -> dict:
    env = carshare_env.parallel_env(scenario)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    samples, episodes = [], 1
    t0 = time.perf_counter()
    for step in range(1, steps + 1):
        if not env.agents:
            obs, _ = env.reset()
            episodes += 1
        actions = {a: int(rng.choice(np.flatnonzero(obs[a]["action_mask"]))) for a in env.agents}
        obs, *_ = env.step(actions)
        if step % every == 0:
            samples.append({"step": step, "rss_kb": rss_kb()})
    wall = time.perf_counter() - t0
    growth = (
        100.0 * (samples[-1]["rss_kb"] / samples[0]["rss_kb"] - 1.0) if samples else float("nan")
    )
    return {
        "scenario": scenario,
        "steps": steps,
        "episodes": episodes,
        "steps_per_s": steps / wall,
        "rss": samples,
        "rss_growth_pct": growth,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="paper_campus")
    ap.add_argument("--steps", type=int, default=1_000_000)
    ap.add_argument("--every", type=int, default=100_000, help="sample RSS every this many steps")
    ap.add_argument("--quick", action="store_true", help="20,000 steps, sampled every 4,000")
    ap.add_argument("--out", default=str(Path(__file__).with_name("results_soak.json")))
    args = ap.parse_args()
    steps, every = (20_000, 4_000) if args.quick else (args.steps, args.every)
    res = soak(args.scenario, steps, every)
    print(
        f"{res['scenario']}: {res['steps']:,} steps, {res['episodes']} episodes,"
        f" {res['steps_per_s']:.0f} steps/s, RSS {res['rss'][0]['rss_kb']:,} ->"
        f" {res['rss'][-1]['rss_kb']:,} kB ({res['rss_growth_pct']:+.2f} %)"
    )
    Path(args.out).write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
