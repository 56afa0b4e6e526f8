"""Train routing policies with SB3 or RLlib (thin CLI; the logic is in carshare_agents).

python train.py --config configs/train/maskable_ppo_paper.yaml --out runs/mppo [--total-timesteps N]
    [--seed S] [--set key=value ...]
python train.py --engine rllib --config configs/train/rllib_ppo_paper.yaml --out runs/rllib_ppo
    [--address HOST:PORT | ray://HOST:PORT] [--num-env-runners N]
python train.py --resume runs/mppo
"""

from carshare_agents.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
