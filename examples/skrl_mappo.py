"""skrl: MAPPO on carshare-env, the policy masking its logits with the observation's mask.

    pip install "carshare-env[skrl]"           # torch==2.13.0 first on CPU-only machines
    python examples/skrl_mappo.py --steps 3000

skrl's PettingZoo wrapper reads the env's ``observation_spaces``, ``action_spaces`` and
``state_space`` and flattens each Dict observation into one tensor; the policy unflattens it
(``unflatten_tensorized_space``) to mask its logits with ``action_mask``. skrl has no masking
of its own. The critic is centralised on ``state()`` (every CAV's observation).
"""

from __future__ import annotations

import argparse
import dataclasses
import time

from skrl.envs.wrappers.torch import wrap_env
from skrl.memories.torch import RandomMemory
from skrl.models.torch import CategoricalMixin, DeterministicMixin, Model
from skrl.multi_agents.torch.base import ExperimentCfg
from skrl.multi_agents.torch.mappo import MAPPO, MAPPO_CFG
from skrl.trainers.torch import SequentialTrainer
from skrl.utils import set_seed
from skrl.utils.spaces.torch import unflatten_tensorized_space
from torch import nn

import carshare_env

DICT_FIELDS = [f.name for f in dataclasses.fields(MAPPO_CFG) if f.default_factory is dict]


def _mlp(n_in: int, n_out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(n_in, 64), nn.Tanh(), nn.Linear(64, 64), nn.Tanh(), nn.Linear(64, n_out)
    )


class MaskedPolicy(CategoricalMixin, Model):
    """Logits from ``observation``; actions the mask forbids get -1e9."""

    def __init__(self, observation_space, action_space, device) -> None:
        Model.__init__(
            self, observation_space=observation_space, action_space=action_space, device=device
        )
        CategoricalMixin.__init__(self, unnormalized_log_prob=True)
        self.net = _mlp(observation_space["observation"].shape[0], action_space.n)

    def compute(self, inputs, role=""):
        obs = unflatten_tensorized_space(self.observation_space, inputs["observations"])
        logits = self.net(obs["observation"])
        return logits.masked_fill(obs["action_mask"] < 0.5, -1e9), {}


class CentralValue(DeterministicMixin, Model):
    def __init__(self, state_space, action_space, device) -> None:
        Model.__init__(self, state_space=state_space, action_space=action_space, device=device)
        DeterministicMixin.__init__(self)
        self.net = _mlp(state_space.shape[0], 1)

    def compute(self, inputs, role=""):
        return self.net(inputs["states"]), {}


def train(
    steps: int = 3000,
    scenario: str = "paper_campus",
    seed: int = 0,
    rollouts: int = 128,
    out: str = "runs/skrl_mappo",
    **overrides,
) -> dict:
    """MAPPO for ``steps`` env steps, skrl's checkpoints and TensorBoard files under ``out``;
    returns agent-steps/s and the env's invalid actions."""
    set_seed(seed)
    raw = carshare_env.parallel_env(scenario, **overrides)
    env = wrap_env(raw, wrapper="pettingzoo")
    device = env.device
    models = {
        a: {
            "policy": MaskedPolicy(env.observation_spaces[a], env.action_spaces[a], device),
            "value": CentralValue(env.state_spaces[a], env.action_spaces[a], device),
        }
        for a in env.possible_agents
    }
    memories = {a: RandomMemory(memory_size=rollouts, device=device) for a in env.possible_agents}
    # skrl 2.1 rejects its own default ``{}`` for the per-agent dict fields (MAPPO_CFG.expand raises
    # "Specified keys (set()) do not match possible agents"), so they are given per agent
    per_agent = {a: {} for a in env.possible_agents}
    cfg = MAPPO_CFG(
        rollouts=rollouts,
        learning_epochs=4,
        mini_batches=2,
        learning_rate=3e-4,
        experiment=ExperimentCfg(directory=out),  # skrl's default is ./runs of the cwd
        **{f: per_agent for f in DICT_FIELDS},
    )
    agent = MAPPO(
        possible_agents=env.possible_agents,
        models=models,
        memories=memories,
        observation_spaces=env.observation_spaces,
        state_spaces=env.state_spaces,
        action_spaces=env.action_spaces,
        device=device,
        cfg=cfg,
    )
    trainer = SequentialTrainer(
        env=env,
        agents=agent,
        cfg={
            "timesteps": steps,
            "headless": True,
            "disable_progressbar": True,
            "close_environment_at_exit": False,
        },
    )
    t0 = time.perf_counter()
    trainer.train()
    elapsed = time.perf_counter() - t0
    n = len(env.possible_agents)
    return {
        "library": "skrl",
        "env_steps": steps,
        "agent_steps": steps * n,
        "updates": steps // rollouts,
        "agent_steps_per_s": steps * n / elapsed,
        "invalid_actions": int(raw.invalid_actions.sum()),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=3000, help="env steps to train for")
    p.add_argument("--scenario", default="paper_campus")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/skrl_mappo", help="skrl's checkpoints and logs")
    print(train(**vars(p.parse_args())))


if __name__ == "__main__":
    main()
