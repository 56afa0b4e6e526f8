"""The training command line (``train.py`` and the ``carshare-train`` script).

    python train.py --config configs/train/maskable_ppo_paper.yaml --out runs/mppo
    python train.py --config configs/train/maskable_ppo_paper.yaml --total-timesteps 20000 \
        --seed 1 --set hyperparameters.learning_rate=1e-4 --set env_overrides.routing.beta=0.02
    python train.py --resume runs/mppo                      # after Ctrl-C / SIGTERM / a crash
    python train.py --resume runs/mppo --total-timesteps 300000   # extend a finished run
    # RLlib PPO, on a local Ray or a cluster:
    python train.py --engine rllib --config configs/train/rllib_ppo_paper.yaml \
        --out runs/rllib_ppo [--address HOST:PORT | ray://HOST:PORT] [--num-env-runners N]
    python train.py --resume runs/rllib_ppo [--address ...]   # the engine comes from the run folder

The engine is ``--engine``, else the config's ``engine`` key (``engine: rllib`` in RLlib
configs), else SB3; on ``--resume`` it is the run folder's.

Exit codes: 0 done, 2 bad config / run folder / checkpoint, 128 + signal number when
interrupted (after the last checkpoint was saved).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from carshare_env.config import ConfigError, parse_set
from carshare_env.evaluation.arguments import CommandParser, one_line, parse_args, training_seed
from carshare_env.evaluation.policy import PolicyError

ENGINES = ("sb3", "rllib")


def build_parser() -> argparse.ArgumentParser:
    ap = CommandParser(
        prog="carshare-train",
        description="Train routing policies on carshare-env (SB3: shared,"
        " role-conditioned or one per CAV; RLlib PPO on Ray: shared or one per CAV).",
    )
    ap.add_argument(
        "--engine",
        choices=ENGINES,
        default=None,
        help="sb3 or rllib (default: the config's engine key, else sb3; on --resume: the run's)",
    )
    ap.add_argument(
        "--config",
        default=None,
        help="training config YAML (e.g. configs/train/maskable_ppo_paper.yaml)",
    )
    ap.add_argument(
        "--total-timesteps", type=int, default=None, help="override total_timesteps (SB3 steps)"
    )
    ap.add_argument(
        "--seed",
        default=None,
        metavar="S",
        help="override seed: one training seed (not with --resume; one run per seed)",
    )
    ap.add_argument(
        "--out", default=None, help="new run folder (default: runs/<config name>_seed<S>)"
    )
    ap.add_argument(
        "--resume",
        default=None,
        metavar="RUN",
        help="continue the run folder RUN from its latest checkpoint",
    )
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a training config field, e.g. hyperparameters.n_steps=128 or"
        " env_overrides.horizon_s=600",
    )
    ap.add_argument(
        "--address",
        default=None,
        metavar="ADDR",
        help="rllib: a running Ray cluster (HOST:PORT or ray://HOST:PORT); default: a local Ray on"
        " this machine's cores",
    )
    ap.add_argument(
        "--num-env-runners",
        type=int,
        default=None,
        metavar="N",
        help="rllib: override num_env_runners (remote sampling actors; 0: sample in the driver)",
    )
    return ap


def _engine(args) -> str:
    from carshare_agents.config import read_yaml
    from carshare_agents.run_loop import TrainingError

    if args.resume:
        cfg_path = Path(args.resume) / "config.yaml"
        found = (
            str(read_yaml(cfg_path, "run config").get("engine", "sb3"))
            if cfg_path.is_file()
            else "sb3"
        )
        if args.engine and args.engine != found:
            raise TrainingError(
                f"--engine {args.engine}: the run folder '{args.resume}' was trained with {found}"
            )
        return found
    found = (
        str(read_yaml(args.config).get("engine", "sb3")) if args.config else (args.engine or "sb3")
    )
    if found not in ENGINES:
        raise TrainingError(
            f"training config '{args.config}': engine '{found}' is not one of {', '.join(ENGINES)}"
        )
    if args.engine and args.engine != found:
        hint = (
            " (an RLlib config says engine: rllib, e.g. configs/train/rllib_ppo_paper.yaml)"
            if args.engine == "rllib"
            else ""
        )
        raise TrainingError(
            f"--engine {args.engine} does not fit the training config '{args.config}', which is for"
            f" {found}{hint}"
        )
    return found


def main(argv: Sequence[str] | None = None) -> int:
    args, code = parse_args(build_parser(), argv)
    if args is None:
        return code
    full_argv = ["carshare-train", *(argv if argv is not None else sys.argv[1:])]
    from carshare_agents.run_loop import TrainingError

    try:
        args.seed = training_seed(args.seed)
        engine = _engine(args)
        if engine == "rllib":
            return _main_rllib(args, full_argv)
        if args.address is not None or args.num_env_runners is not None:
            raise TrainingError(
                "--address and --num-env-runners apply to --engine rllib (this is an SB3 run)"
            )
    except (ConfigError, TrainingError, PolicyError) as exc:
        print(f"carshare-train: error: {one_line(exc)}", file=sys.stderr)
        return 2
    try:
        from carshare_agents.training import load_train_config, resume, train
    except ImportError as exc:  # the train extra is missing
        print(
            "carshare-train: error: training needs the train extra (pip install -e '.[train]'):"
            f" {exc}",
            file=sys.stderr,
        )
        return 2
    try:
        overrides = parse_set(args.set)
        if args.resume:
            _check_resume_args(args)
            result = resume(
                args.resume,
                total_timesteps=args.total_timesteps,
                overrides=overrides,
                argv=full_argv,
            )
        else:
            cfg = load_train_config(args.config, _fresh_run_overrides(args, overrides))
            result = train(cfg, _run_folder(args, cfg.seed), argv=full_argv)
    except (ConfigError, TrainingError, PolicyError) as exc:
        print(f"carshare-train: error: {one_line(exc)}", file=sys.stderr)
        return 2
    if result.interrupted:
        return 128 + int(result.signum or 2)
    return 0


def _main_rllib(args, full_argv: list[str]) -> int:
    from carshare_agents.rllib.training import load_rllib_config, resume, train
    from carshare_agents.run_loop import TrainingError

    from carshare_env.evaluation.ray_engine import RayUnavailableError

    overrides = parse_set(args.set)
    if args.num_env_runners is not None:
        overrides["num_env_runners"] = args.num_env_runners
    try:
        if args.resume:
            _check_resume_args(args)
            result = resume(
                args.resume,
                total_timesteps=args.total_timesteps,
                overrides=overrides,
                argv=full_argv,
                address=args.address,
            )
        else:
            cfg = load_rllib_config(args.config, _fresh_run_overrides(args, overrides))
            result = train(cfg, _run_folder(args, cfg.seed), argv=full_argv, address=args.address)
    except RayUnavailableError as exc:
        raise TrainingError(f"--engine rllib needs the rllib extra: {exc}") from None
    except ImportError as exc:
        raise TrainingError(
            f"--engine rllib needs the rllib extra (pip install -e '.[rllib]'): {exc}"
        ) from None
    if result.interrupted:
        return 128 + int(result.signum or 2)
    return 0


def _check_resume_args(args) -> None:
    """--resume continues a run as it is: no new config, seed or folder (both engines)."""
    from carshare_agents.run_loop import TrainingError

    if args.config:
        raise TrainingError(
            "--resume continues with the run's own config.yaml; drop --config"
            " (change fields with --set)"
        )
    if args.seed is not None:
        raise TrainingError("--seed cannot change on --resume: the seed belongs to the run")
    if args.out and Path(args.out) != Path(args.resume):
        raise TrainingError("--resume writes into the run folder itself; drop --out")


def _fresh_run_overrides(args, overrides: dict) -> dict:
    """A new run needs --config; --total-timesteps and --seed become config overrides."""
    from carshare_agents.run_loop import TrainingError

    if not args.config:
        raise TrainingError("give --config CONFIG.yaml (or --resume RUN)")
    if args.total_timesteps is not None:
        overrides["total_timesteps"] = args.total_timesteps
    if args.seed is not None:
        overrides["seed"] = args.seed
    return overrides


def _run_folder(args, seed: int) -> Path:
    return Path(args.out) if args.out else Path("runs") / f"{Path(args.config).stem}_seed{seed}"


if __name__ == "__main__":
    raise SystemExit(main())
