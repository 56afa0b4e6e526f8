"""Env throughput with random masked actions, next to an empty ParallelEnv with the same
agents and spaces and (if installed, ``pip install .[bench]``) PettingZoo's mpe2
``simple_spread_v3`` (N=3), all measured in this one run; prints the ratios.

    python benchmarks/env_throughput.py [--steps 2000]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from pettingzoo import ParallelEnv

import carshare_env


class EmptyParallelEnv(ParallelEnv):
    """Same agents and spaces as the env under test, and no dynamics at all."""

    metadata = {"name": "empty_v0", "render_modes": []}

    def __init__(self, like) -> None:
        self.possible_agents = list(like.possible_agents)
        self._obs_space = like.observation_space(self.possible_agents[0])
        self._act_space = like.action_space(self.possible_agents[0])
        sample = like.observation_space(self.possible_agents[0]).sample()
        sample["action_mask"][:] = 0
        sample["action_mask"][0] = 1  # the no-op, as a CAV without a decision sees it
        self._obs = {a: sample for a in self.possible_agents}
        self.agents = []

    def observation_space(self, agent):
        return self._obs_space

    def action_space(self, agent):
        return self._act_space

    def reset(self, seed=None, options=None):
        self.agents = list(self.possible_agents)
        return dict(self._obs), {a: {} for a in self.agents}

    def step(self, actions):
        zero = {a: 0.0 for a in self.agents}
        false = {a: False for a in self.agents}
        return dict(self._obs), zero, false, dict(false), {a: {} for a in self.agents}


def run(env, steps: int, seed: int = 0, masked: bool = True) -> tuple[float, int]:
    """Wall seconds per env step and agent-steps done, with random (masked) actions."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    n_agent_steps = 0
    t0 = time.perf_counter()
    for _ in range(steps):
        if not env.agents:
            obs, _ = env.reset()
        acts = {}
        for a in env.agents:
            o = obs[a]
            if masked and isinstance(o, dict) and "action_mask" in o:
                acts[a] = int(rng.choice(np.flatnonzero(o["action_mask"])))
            else:
                acts[a] = env.action_space(a).sample()
        n_agent_steps += len(acts)
        obs, *_ = env.step(acts)
    return (time.perf_counter() - t0) / steps, n_agent_steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--scenarios", default="paper_campus,grid_small,city_large")
    ap.add_argument("--out", default=str(Path(__file__).with_name("results_env.json")))
    args = ap.parse_args()
    rows = []
    peer = None
    try:
        from mpe2 import simple_spread_v3

        peer_env = simple_spread_v3.parallel_env(N=3, max_cycles=25)
        peer, _ = run(peer_env, args.steps, masked=False)
    except ImportError:
        print("mpe2 not installed: no simple_spread comparison (pip install .[bench])")
    for scen in args.scenarios.split(","):
        steps = args.steps if scen != "city_large" else max(20, args.steps // 50)
        env = carshare_env.parallel_env(scen)
        per_step, agent_steps = run(env, steps)
        sim_s = env.sim.t
        empty, _ = run(EmptyParallelEnv(env), steps)
        row = {
            "scenario": scen,
            "agents": len(env.possible_agents),
            "steps": steps,
            "steps_per_s": 1.0 / per_step,
            "agent_steps_per_s": agent_steps / (per_step * steps),
            "empty_steps_per_s": 1.0 / empty,
            "ratio_to_empty": per_step / empty,
            "sim_s_in_last_episode": sim_s,
        }
        if peer is not None:
            row["simple_spread_steps_per_s"] = 1.0 / peer
            row["ratio_to_simple_spread"] = per_step / peer
        rows.append(row)
    print(
        f"{'scenario':<14}{'agents':>7}{'steps/s':>10}{'agent-steps/s':>15}{'empty steps/s':>15}"
        f"{'x empty':>9}{'x simple_spread':>17}"
    )
    for r in rows:
        ss = (
            f"{r['ratio_to_simple_spread']:>17.2f}"
            if "ratio_to_simple_spread" in r
            else f"{'n/a':>17}"
        )
        print(
            f"{r['scenario']:<14}{r['agents']:>7}{r['steps_per_s']:>10.0f}{r['agent_steps_per_s']:>15.0f}"
            f"{r['empty_steps_per_s']:>15.0f}{r['ratio_to_empty']:>9.1f}{ss}"
        )
    Path(args.out).write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
