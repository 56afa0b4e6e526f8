"""Training on RLlib / Ray (the ``rllib`` extra), interchangeable with SB3 from the CLI.

    python train.py --engine rllib --config configs/train/rllib_ppo_paper.yaml --out runs/rllib_ppo
    python train.py --engine rllib --config ... --address ray://HEAD:10001 --num-env-runners 8
    python train.py --resume runs/rllib_ppo
    python evaluate.py --policies runs/rllib_ppo,aoi_shortest_path --scenario paper_campus

Modules: :mod:`~carshare_agents.rllib.env` (the observation-key wrapper and the env creator
for ``ParallelPettingZooEnv``), :mod:`~carshare_agents.rllib.module` (the masked PPO
RLModule), :mod:`~carshare_agents.rllib.training` (typed config, the RLlib engine of the
shared :mod:`~carshare_agents.run_loop`), :mod:`~carshare_agents.rllib.checkpoint` (the
evaluator's loader). Importing this package imports neither ray nor torch.
"""

__all__: list[str] = []
