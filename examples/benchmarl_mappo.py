"""BenchMARL: a task class for carshare-env (``CarShareTask``) and a MAPPO / IPPO experiment.

    pip install "carshare-env[benchmarl]"      # torch==2.13.0 first on CPU-only machines
    python examples/benchmarl_mappo.py --steps 3000 --algorithm mappo

BenchMARL 1.5 pins ``torchrl < 0.12``; its env is TorchRL's ``PettingZooWrapper`` over the
env as shipped (``env.action_mask: obs``, ``env.infos: flat``), with the global
``state()`` for the centralised critic. A task is ``CarShareTask.<NAME>.get_task(config)``
with ``config = {"scenario": ..., "max_cycles": ..., "overrides": {...}}`` (the keyword
arguments of ``carshare_env.parallel_env``); the member's name says which shipped scenario
is meant by default.
"""

from __future__ import annotations

import argparse
import copy
import tempfile
import time
from typing import Any

from benchmarl.algorithms import IppoConfig, MappoConfig
from benchmarl.environments.common import Task, TaskClass
from benchmarl.experiment import Callback, Experiment, ExperimentConfig
from benchmarl.models.mlp import MlpConfig
from torchrl.data import Composite
from torchrl.envs import PettingZooWrapper

import carshare_env

GROUP = "cav"


class CarShareTaskClass(TaskClass):
    """One carshare-env scenario as a BenchMARL task (discrete actions, a global state)."""

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None, device):
        cfg = copy.deepcopy(self.config)
        scenario = cfg.get("scenario", self.name.lower())
        return lambda: PettingZooWrapper(
            carshare_env.parallel_env(
                scenario, max_cycles=cfg.get("max_cycles"), **cfg.get("overrides", {})
            ),
            categorical_actions=True,
            device=device,
            seed=seed,
            return_state=True,
        )

    def supports_continuous_actions(self) -> bool:
        return False

    def supports_discrete_actions(self) -> bool:
        return True

    def has_render(self, env) -> bool:
        return False

    def max_steps(self, env) -> int:
        return int(self.config.get("max_cycles") or 10_000)

    def group_map(self, env) -> dict[str, list[str]]:
        return env.group_map

    def _group_keys(self, env, keep: str) -> Composite | None:
        spec = env.observation_spec.clone()
        for group in self.group_map(env):
            for key in list(spec[group].keys()):
                if key != keep:
                    del spec[group][key]
            if spec[group].is_empty():
                del spec[group]
        if "state" in spec.keys():
            del spec["state"]
        return None if spec.is_empty() else spec

    def observation_spec(self, env) -> Composite:
        return self._group_keys(env, "observation")

    def action_mask_spec(self, env) -> Composite | None:
        return self._group_keys(env, "action_mask")

    def info_spec(self, env) -> Composite | None:
        return self._group_keys(env, "info")

    def state_spec(self, env) -> Composite | None:
        return Composite({"state": env.observation_spec["state"].clone()})

    def action_spec(self, env) -> Composite:
        return env.full_action_spec

    @staticmethod
    def env_name() -> str:
        return "carshare_env"


class CarShareTask(Task):
    """carshare-env's shipped scenarios as BenchMARL tasks (configs via ``get_task(config)``)."""

    PAPER_CAMPUS = None
    GRID_SMALL = None
    CAMPUS_ON_DEMAND = None
    CITY_LARGE = None
    POC_COOPERATIVE = None

    @staticmethod
    def associated_class():
        return CarShareTaskClass


class InvalidActions(Callback):
    """The largest per-episode invalid-action count in any collected batch."""

    def __init__(self) -> None:
        super().__init__()
        self.invalid = 0
        self.frames = 0

    def on_batch_collected(self, batch) -> None:
        self.frames += batch.numel()
        self.invalid = max(self.invalid, int(batch["next", GROUP, "info", "invalid_actions"].max()))


def train(
    steps: int = 3000,
    scenario: str = "paper_campus",
    seed: int = 0,
    algorithm: str = "mappo",
    frames_per_batch: int = 500,
    max_cycles: int = 500,
    **overrides: Any,
) -> dict:
    """A BenchMARL experiment for ``steps`` env steps; returns agent-steps/s and invalid actions."""
    task = CarShareTask[scenario.upper()].get_task(
        {"scenario": scenario, "max_cycles": max_cycles, "overrides": overrides}
    )
    exp = ExperimentConfig.get_from_yaml()
    exp.sampling_device = exp.train_device = exp.buffer_device = "cpu"
    exp.max_n_frames = steps
    exp.on_policy_collected_frames_per_batch = frames_per_batch
    exp.on_policy_n_envs_per_worker = 1
    exp.on_policy_minibatch_size = min(100, frames_per_batch)
    exp.on_policy_n_minibatch_iters = 4
    exp.evaluation, exp.render, exp.loggers, exp.create_json = False, False, [], False
    exp.checkpoint_interval, exp.checkpoint_at_end = 0, False
    exp.save_folder = tempfile.mkdtemp(prefix="benchmarl_carshare_")
    algo = {"mappo": MappoConfig, "ippo": IppoConfig}[algorithm].get_from_yaml()
    counter = InvalidActions()
    experiment = Experiment(
        task=task,
        algorithm_config=algo,
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=seed,
        config=exp,
        callbacks=[counter],
    )
    n_agents = len(experiment.group_map[GROUP])
    t0 = time.perf_counter()
    experiment.run()
    elapsed = time.perf_counter() - t0
    return {
        "library": "benchmarl",
        "algorithm": algorithm,
        "env_steps": counter.frames,
        "agent_steps": counter.frames * n_agents,
        "updates": experiment.n_iters_performed,
        "agent_steps_per_s": counter.frames * n_agents / elapsed,
        "invalid_actions": counter.invalid,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=3000, help="env steps to train for")
    p.add_argument("--scenario", default="paper_campus")
    p.add_argument("--algorithm", choices=["mappo", "ippo"], default="mappo")
    p.add_argument("--seed", type=int, default=0)
    print(train(**vars(p.parse_args())))


if __name__ == "__main__":
    main()
