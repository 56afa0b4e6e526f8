"""Learned policies of carshare-env (installed as ``carshare_agents``): SB3 and RLlib training.

Importing this package registers the ``sb3`` checkpoint loader in ``carshare_env``'s
evaluator (``.zip`` files and training run folders) and the ``rllib`` one (RLlib checkpoints
and run folders), without importing torch or ray.

    python train.py --config configs/train/maskable_ppo_paper.yaml --out runs/mppo
    python evaluate.py --policies runs/mppo,aoi_shortest_path --scenario paper_campus

Modules: :mod:`~carshare_agents.vec_env` (the SB3 VecEnv with parameter sharing),
:mod:`~carshare_agents.config` (the typed training configs),
:mod:`~carshare_agents.run_loop` (the run loop every engine shares: run folder, signals,
evaluation, checkpoints, progress, resume), :mod:`~carshare_agents.training` (SB3 training:
one shared model, or independent per-CAV models), :mod:`~carshare_agents.callbacks` (its SB3
callbacks), :mod:`~carshare_agents.checkpoint` (the evaluator's loader),
:mod:`~carshare_agents.cli`, :mod:`~carshare_agents.rllib` (training on RLlib / Ray).
"""

from carshare_agents.checkpoint import register as _register_checkpoint_loader
from carshare_agents.rllib.checkpoint import register as _register_rllib_loader

_register_checkpoint_loader()
_register_rllib_loader()

__all__: list[str] = []
