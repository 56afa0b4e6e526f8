"""Tianshou: one masked DQN per CAV on carshare-env (the AEC view).

    pip install "carshare-env[tianshou]"       # torch==2.13.0 first on CPU-only machines
    python examples/tianshou_dqn.py --steps 3000

Tianshou's ``PettingZooEnv`` wraps the AEC view (``carshare_env.env()``) as shipped: it reads
the mask from ``obs["action_mask"]`` (``env.action_mask: obs``, the default) into
``batch.obs.mask``, which DQN uses both for its greedy action and for its ε-random one.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from tianshou.algorithm import DQN, MultiAgentOffPolicyAlgorithm
from tianshou.algorithm.modelfree.dqn import DiscreteQLearningPolicy
from tianshou.algorithm.optim import AdamOptimizerFactory
from tianshou.data import Collector, VectorReplayBuffer
from tianshou.env import DummyVectorEnv
from tianshou.env.pettingzoo_env import PettingZooEnv
from tianshou.utils.net.common import Net
from tianshou.utils.torch_utils import policy_within_training_step

import carshare_env


def train(
    steps: int = 3000,
    scenario: str = "paper_campus",
    seed: int = 0,
    collect_per_update: int = 50,
    batch_size: int = 64,
    **overrides,
) -> dict:
    """Independent DQNs for ``steps`` agent steps (AEC turns); returns agent-steps/s and invalid
    actions."""
    torch.manual_seed(seed)
    np.random.seed(seed)
    aec = carshare_env.env(scenario, **overrides)
    probe = PettingZooEnv(aec)
    obs_space = probe.observation_space["observation"]
    n_actions = int(probe.action_space.n)
    algorithms = []
    for _ in probe.agents:
        net = Net(state_shape=obs_space.shape, action_shape=n_actions, hidden_sizes=[64, 64])
        policy = DiscreteQLearningPolicy(
            model=net, action_space=probe.action_space, eps_training=0.1
        )
        algorithms.append(
            DQN(
                policy=policy,
                optim=AdamOptimizerFactory(lr=1e-3),
                gamma=0.99,
                target_update_freq=100,
            )
        )
    algorithm = MultiAgentOffPolicyAlgorithm(algorithms=algorithms, env=probe)
    venv = DummyVectorEnv([lambda: probe])
    venv.seed(seed)
    collector = Collector(algorithm, venv, VectorReplayBuffer(20_000, 1), exploration_noise=True)
    collector.reset()

    t0, done_steps, updates = time.perf_counter(), 0, 0
    while done_steps < steps:
        with policy_within_training_step(algorithm.policy):
            stats = collector.collect(n_step=collect_per_update)
            done_steps += stats.n_collected_steps
            if len(collector.buffer) >= batch_size:
                algorithm.update(buffer=collector.buffer, sample_size=batch_size)
                updates += 1
    elapsed = time.perf_counter() - t0
    invalid = int(
        aec.unwrapped.invalid_actions.sum()
    )  # of the running episode (the env counts them)
    return {
        "library": "tianshou",
        "agent_steps": done_steps,
        "updates": updates,
        "agent_steps_per_s": done_steps / elapsed,
        "invalid_actions": invalid,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=3000, help="agent steps (AEC turns) to train for")
    p.add_argument("--scenario", default="paper_campus")
    p.add_argument("--seed", type=int, default=0)
    print(train(**vars(p.parse_args())))


if __name__ == "__main__":
    main()
