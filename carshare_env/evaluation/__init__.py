"""The evaluator: runs policies over seeds and writes the paper's metrics, tables and figures.

It looks policies up in :mod:`carshare_env.evaluation.policy`'s registry, which the
``baselines`` and ``agents`` packages fill when imported; it imports neither.
"""

from carshare_env.evaluation.policy import (
    Policy,
    PolicyError,
    make_policy,
    policy_names,
    register_checkpoint_loader,
    register_policy,
)
from carshare_env.evaluation.runner import aggregate, run_episode, run_jobs

__all__ = [
    "Policy",
    "PolicyError",
    "aggregate",
    "make_policy",
    "policy_names",
    "register_checkpoint_loader",
    "register_policy",
    "run_episode",
    "run_jobs",
]
