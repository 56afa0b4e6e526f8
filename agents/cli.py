"""The training command line (``train.py`` and the ``carshare-train`` script).

    python train.py --config configs/train/maskable_ppo_paper.yaml --out runs/mppo
    python train.py --config configs/train/maskable_ppo_paper.yaml --total-timesteps 20000 --seed 1 \
        --set hyperparameters.learning_rate=1e-4 --set env_overrides.routing.beta=0.02
    python train.py --resume runs/mppo                      # after Ctrl-C / SIGTERM / a crash
    python train.py --resume runs/mppo --total-timesteps 300000   # extend a finished run

Exit codes: 0 done, 2 bad config / run folder / checkpoint, 128 + signal number when
interrupted (after the last checkpoint was saved).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from carshare_env.config import ConfigError, parse_set
from carshare_env.evaluation.policy import PolicyError


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="carshare-train", description="Train routing policies (SB3: shared, role-conditioned or one per CAV) on carshare-env.")
    ap.add_argument("--config", default=None, help="training config YAML (e.g. configs/train/maskable_ppo_paper.yaml)")
    ap.add_argument("--total-timesteps", type=int, default=None, help="override total_timesteps (SB3 steps)")
    ap.add_argument("--seed", type=int, default=None, help="override seed (not with --resume)")
    ap.add_argument("--out", default=None, help="new run folder (default: runs/<config name>_seed<S>)")
    ap.add_argument("--resume", default=None, metavar="RUN", help="continue the run folder RUN from its latest checkpoint")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a training config field, e.g. hyperparameters.n_steps=128 or env_overrides.horizon_s=600")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    full_argv = ["carshare-train", *(argv if argv is not None else sys.argv[1:])]
    try:
        from carshare_agents.training import TrainingError, load_train_config, resume, train
    except ImportError as exc:  # the train extra is missing
        print(f"carshare-train: error: training needs the train extra (pip install -e '.[train]'): {exc}", file=sys.stderr)
        return 2
    try:
        overrides = parse_set(args.set)
        if args.resume:
            if args.config:
                raise TrainingError("--resume continues with the run's own config.yaml; drop --config"
                                    " (change fields with --set)")
            if args.seed is not None:
                raise TrainingError("--seed cannot change on --resume: the seed belongs to the run")
            if args.out and Path(args.out) != Path(args.resume):
                raise TrainingError("--resume writes into the run folder itself; drop --out")
            result = resume(args.resume, total_timesteps=args.total_timesteps, overrides=overrides, argv=full_argv)
        else:
            if not args.config:
                raise TrainingError("give --config CONFIG.yaml (or --resume RUN)")
            if args.total_timesteps is not None:
                overrides["total_timesteps"] = args.total_timesteps
            if args.seed is not None:
                overrides["seed"] = args.seed
            cfg = load_train_config(args.config, overrides)
            out = Path(args.out) if args.out else Path("runs") / f"{Path(args.config).stem}_seed{cfg.seed}"
            result = train(cfg, out, argv=full_argv)
    except (ConfigError, TrainingError, PolicyError) as exc:
        print(f"carshare-train: error: {exc}", file=sys.stderr)
        return 2
    if result.interrupted:
        return 128 + int(result.signum or 2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
