"""TorchRL: MAPPO with a ``MaskedCategorical`` policy on carshare-env.

    pip install "carshare-env[torchrl]"        # torch==2.13.0 first on CPU-only machines
    python examples/torchrl_mappo.py --steps 3000

The env goes in as shipped (``env.action_mask: obs``, ``env.infos: flat``): TorchRL's
``PettingZooWrapper`` groups the CAVs as ``"cav"``, reads the mask from
``("cav", "action_mask")`` (and keeps the action spec's mask up to date), and the flat infos
arrive as tensors under ``("cav", "info")``; the observation vector is
``("cav", "observation", "observation")``. One shared actor decides for every CAV from its
own observation; the critic is centralised (it sees all CAVs' observations).
"""

from __future__ import annotations

import argparse
import time

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.envs import PettingZooWrapper
from torchrl.modules import MaskedCategorical, MultiAgentMLP, ProbabilisticActor
from torchrl.objectives import ClipPPOLoss, ValueEstimators

import carshare_env

GROUP = "cav"
OBS = (
    GROUP,
    "observation",
    "observation",
)  # the env's Dict observation, without the mask TorchRL took out


def train(
    steps: int = 3000,
    scenario: str = "paper_campus",
    seed: int = 0,
    frames_per_batch: int = 500,
    epochs: int = 4,
    minibatch: int = 100,
    **overrides,
) -> dict:
    """MAPPO for ``steps`` env steps; returns steps, agent-steps/s and the invalid actions seen."""
    torch.manual_seed(seed)
    env = PettingZooWrapper(
        carshare_env.parallel_env(scenario, **overrides), categorical_actions=True, seed=seed
    )
    n_agents = len(env.group_map[GROUP])
    obs_dim = env.observation_spec[OBS].shape[-1]
    n_actions = env.full_action_spec[GROUP, "action"].space.n
    mlp = dict(
        n_agents=n_agents, share_params=True, depth=2, num_cells=64, activation_class=nn.Tanh
    )
    actor = ProbabilisticActor(
        TensorDictModule(
            MultiAgentMLP(obs_dim, n_actions, centralised=False, **mlp),
            in_keys=[OBS],
            out_keys=[(GROUP, "logits")],
        ),
        in_keys={"logits": (GROUP, "logits"), "mask": (GROUP, "action_mask")},
        out_keys=[(GROUP, "action")],
        distribution_class=MaskedCategorical,
        return_log_prob=True,
    )
    critic = TensorDictModule(
        MultiAgentMLP(obs_dim, 1, centralised=True, **mlp),
        in_keys=[OBS],
        out_keys=[(GROUP, "state_value")],
    )
    loss = ClipPPOLoss(actor, critic, entropy_coeff=0.01, normalize_advantage=False)
    loss.set_keys(
        reward=(GROUP, "reward"),
        action=(GROUP, "action"),
        value=(GROUP, "state_value"),
        done=(GROUP, "done"),
        terminated=(GROUP, "terminated"),
    )
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.95)
    optim = torch.optim.Adam(loss.parameters(), lr=3e-4)
    collector = Collector(
        env,
        actor,
        frames_per_batch=frames_per_batch,
        total_frames=steps,
        auto_register_policy_transforms=False,
    )

    t0, frames, invalid, updates = time.perf_counter(), 0, 0, 0
    for data in collector:
        frames += data.numel()
        invalid = max(
            invalid, int(data["next", GROUP, "info", "invalid_actions"].max())
        )  # per-episode counts
        with torch.no_grad():
            loss.value_estimator(
                data,
                params=loss.critic_network_params,
                target_params=loss.target_critic_network_params,
            )
        flat = data.reshape(-1)
        for _ in range(epochs):
            for idx in torch.randperm(len(flat)).split(minibatch):
                out = loss(flat[idx])
                total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
                optim.zero_grad()
                total.backward()
                nn.utils.clip_grad_norm_(loss.parameters(), 1.0)
                optim.step()
                updates += 1
        collector.update_policy_weights_()
    elapsed = time.perf_counter() - t0
    collector.shutdown()
    return {
        "library": "torchrl",
        "env_steps": frames,
        "agent_steps": frames * n_agents,
        "updates": updates,
        "agent_steps_per_s": frames * n_agents / elapsed,
        "invalid_actions": invalid,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=3000, help="env steps to train for")
    p.add_argument("--scenario", default="paper_campus")
    p.add_argument("--seed", type=int, default=0)
    print(train(**vars(p.parse_args())))


if __name__ == "__main__":
    main()
