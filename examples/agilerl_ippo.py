"""AgileRL: IPPO on carshare-env, the mask in the infos.

    pip install "carshare-env[agilerl]"        # torch==2.13.0 first on CPU-only machines
    python examples/agilerl_ippo.py --steps 3000

AgileRL refuses a mask inside the observation and reads it from
``infos[agent]["action_mask"]``, so the env is built with ``env.action_mask: info`` (a bare
``Box`` observation). AgileRL pins ``pettingzoo < 1.27``, which has no registry, so the env
comes from ``carshare_env.parallel_env(...)`` (the package warns once that the ids are not
registered with PettingZoo). AgileRL 2.58 fails on any ndarray mask in the infos (see
:class:`MaskedIPPO`, the one repair this example carries). The CAVs share one actor and one
critic (AgileRL groups agents named ``<group>_<index>``: ``cav_0``, ``cav_1``, ...).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from agilerl.algorithms import IPPO
from agilerl.vector.pz_async_vec_env import AsyncPettingZooVecEnv

import carshare_env
from carshare_env.config import deep_merge

MASK_IN_INFOS = {"env": {"action_mask": "info"}}


class MaskedIPPO(IPPO):
    """IPPO with AgileRL 2.58's mask extraction repaired: its ``extract_action_masks`` tests
    ``None in masks`` on a list of ndarrays, which raises ``ValueError`` ("truth value of an
    array ... is ambiguous") for every ndarray mask. Same extraction, the test per element."""

    def extract_action_masks(self, infos):
        groups = {g: [] for g in self.observation_space}
        for agent_id, info in infos.items():
            if isinstance(info, dict):
                groups[
                    self.get_group_id(agent_id) if self.has_grouped_agents() else agent_id
                ].append(info.get("action_mask"))
        return {
            g: None if not masks or any(m is None for m in masks) else torch.Tensor(np.array(masks))
            for g, masks in groups.items()
        }


def make_env(scenario: str, overrides: dict):
    return carshare_env.parallel_env(scenario, **deep_merge(MASK_IN_INFOS, overrides))


def train(
    steps: int = 3000,
    scenario: str = "paper_campus",
    seed: int = 0,
    num_envs: int = 1,
    learn_step: int = 256,
    **overrides,
) -> dict:
    """IPPO for ``steps`` env steps (over ``num_envs`` copies); returns agent-steps/s and invalid
    actions."""
    torch.manual_seed(seed)
    np.random.seed(seed)
    probe = make_env(scenario, overrides)
    agent_ids = list(probe.possible_agents)
    vec_env = AsyncPettingZooVecEnv(
        [lambda: make_env(scenario, overrides) for _ in range(num_envs)]
    )
    agent = MaskedIPPO(
        observation_spaces=[probe.observation_space(a) for a in agent_ids],
        action_spaces=[probe.action_space(a) for a in agent_ids],
        agent_ids=agent_ids,
        learn_step=learn_step,
        batch_size=64,
        lr=3e-4,
        update_epochs=4,
    )
    agent.set_training_mode(True)
    obs, info = vec_env.reset(seed=seed)
    done = {a: np.zeros(num_envs) for a in agent_ids}
    t0, done_steps, updates, invalid = time.perf_counter(), 0, 0, 0
    while done_steps < steps:
        batch = {
            k: {a: [] for a in agent_ids}
            for k in ("states", "actions", "log_probs", "rewards", "dones", "values")
        }
        for _ in range(-(learn_step // -num_envs)):
            action, log_prob, _, value = agent.get_action(obs=obs, infos=info)
            next_obs, reward, term, trunc, info = vec_env.step(action)
            for a in agent_ids:
                for key, v in (
                    ("states", obs[a]),
                    ("actions", action[a]),
                    ("log_probs", log_prob[a]),
                    ("rewards", reward[a]),
                    ("dones", done[a]),
                    ("values", value[a]),
                ):
                    batch[key][a].append(v)
                invalid = max(
                    invalid, int(np.max(info[a]["invalid_actions"]))
                )  # per-episode counts
            done = {a: np.logical_or(term[a], trunc[a]).astype(float) for a in agent_ids}
            obs = next_obs
            done_steps += num_envs
        agent.learn(
            (
                batch["states"],
                batch["actions"],
                batch["log_probs"],
                batch["rewards"],
                batch["dones"],
                batch["values"],
                next_obs,
                done,
            )
        )
        updates += 1
    elapsed = time.perf_counter() - t0
    vec_env.close()
    return {
        "library": "agilerl",
        "env_steps": done_steps,
        "agent_steps": done_steps * len(agent_ids),
        "updates": updates,
        "agent_steps_per_s": done_steps * len(agent_ids) / elapsed,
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
