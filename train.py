"""Train a shared routing policy with SB3 (thin CLI; the logic is in carshare_agents).

    python train.py --config configs/train/maskable_ppo_paper.yaml --out runs/mppo [--total-timesteps N]
        [--seed S] [--set key=value ...]
    python train.py --resume runs/mppo
"""

from carshare_agents.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
