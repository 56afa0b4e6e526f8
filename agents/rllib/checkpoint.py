"""The evaluator's RLlib checkpoint loader.

Accepted paths (directories):

- an RLlib algorithm checkpoint (``Algorithm.save_to_path``: ``rllib_checkpoint.json`` and
  ``learner_group/learner/rl_module/``), e.g. a run's ``checkpoints/step_<N>/``,
  ``best_model/`` or ``final_model/``;
- a ``MultiRLModule`` checkpoint (the ``rl_module/`` folder inside one);
- an RLlib training run folder (``config.yaml`` with ``engine: rllib``), which resolves to
  ``best_model/``, else ``final_model/``, else the latest ``checkpoints/step_<N>/``.

The modules load with ``RLModule.from_checkpoint`` (torch, no Ray cluster needed). One
module (``shared``, or any single id) acts for every CAV; modules named ``cav_0 …
cav_{n-1}`` (``policy_sharing: independent``) act for their CAV (``cav_i`` -> module
``cav_{i mod n}``, so a map with more CAVs reuses them). :class:`RLlibPolicy` answers the
evaluator's ``predict`` protocol and never returns a masked action: the module masks its
logits, and the arg-max (or the sample) is taken over the legal actions again.

Only :func:`load` imports ray and torch, so ``import carshare_agents`` works without the
``rllib`` extra.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from carshare_agents.checkpoint import steps_in

from carshare_env.envs.masks import action_mask
from carshare_env.evaluation.policy import PolicyError

ALGO_MARKER = "rllib_checkpoint.json"
MODULE_SUBDIR = Path("learner_group") / "learner" / "rl_module"
RUN_ENTRIES = ("best_model", "final_model")
STEP_RE = re.compile(r"^step_(\d+)$")
OWN_MODULE_RE = re.compile(r"^cav_(\d+)$")
STATE_FILE = "carshare_state.json"


class RLlibCheckpointError(PolicyError):
    """An RLlib checkpoint is missing, unreadable, or does not fit the env it is used with."""


def is_algorithm_checkpoint(path: Path) -> bool:
    p = Path(path)
    return (p / ALGO_MARKER).is_file() and (p / MODULE_SUBDIR).is_dir()


def is_module_checkpoint(path: Path) -> bool:
    p = Path(path)
    return (
        p.is_dir()
        and (p / "class_and_ctor_args.pkl").is_file()
        and (p / "metadata.json").is_file()
        and any(
            (q / "module_state.pkl").exists() or (q / "module_state").exists()
            for q in p.iterdir()
            if q.is_dir()
        )
    )


def is_rllib_run(path: Path) -> bool:
    """A training run folder of the RLlib engine (``config.yaml`` says ``engine: rllib``)."""
    cfg = Path(path) / "config.yaml"
    if not cfg.is_file():
        return False
    try:
        data = yaml.safe_load(cfg.read_text())
    except (OSError, yaml.YAMLError):
        return False
    return isinstance(data, dict) and data.get("engine") == "rllib"


def checkpoints_in(run_dir: Path) -> list[tuple[int, Path]]:
    """``(step, path)`` of the run's ``checkpoints/step_<N>/`` algorithm checkpoints, oldest
    first."""
    return steps_in(run_dir, STEP_RE, lambda p, m: is_algorithm_checkpoint(p))


def latest_checkpoint(run_dir: Path) -> Path | None:
    found = checkpoints_in(run_dir)
    return found[-1][1] if found else None


def resolve(path: str | os.PathLike) -> Path:
    """The ``MultiRLModule`` folder a checkpoint spec stands for."""
    p = Path(path)
    if not p.exists():
        raise RLlibCheckpointError(f"checkpoint '{p}' does not exist")
    if is_algorithm_checkpoint(p):
        return p / MODULE_SUBDIR
    if is_module_checkpoint(p):
        return p
    if is_rllib_run(p):
        for name in RUN_ENTRIES:
            if is_algorithm_checkpoint(p / name):
                return p / name / MODULE_SUBDIR
        latest = latest_checkpoint(p)
        if latest is not None:
            return latest / MODULE_SUBDIR
        raise RLlibCheckpointError(
            f"RLlib run folder '{p}' holds no best_model/, final_model/ or checkpoints/step_*/"
        )
    raise RLlibCheckpointError(
        f"'{p}' is not an RLlib checkpoint (no {ALGO_MARKER} with {MODULE_SUBDIR}/)"
    )


def accepts(path: Path) -> bool:
    try:
        resolve(path)
    except RLlibCheckpointError:
        return False
    return True


class RLlibPolicy:
    """RLlib RLModules behind the evaluator's ``predict`` protocol (never a masked action)."""

    def __init__(self, modules: dict[str, Any], path: Path) -> None:
        self.path = Path(path)
        self.modules = dict(modules)
        ids = sorted(self.modules)
        own = {int(m.group(1)): mid for mid in ids if (m := OWN_MODULE_RE.match(mid))}
        if len(ids) == 1:
            self.owners = [ids[0]]
        elif len(own) == len(ids) and sorted(own) == list(range(len(ids))):
            self.owners = [own[k] for k in range(len(ids))]
        else:
            raise RLlibCheckpointError(
                f"checkpoint '{self.path}' holds the modules {ids}: expected one module, or one"
                " per CAV named cav_0 … cav_<n-1>"
            )
        first = self.modules[self.owners[0]]
        space = first.observation_space
        try:
            self.obs_dim = int(space["observations"].shape[0])
            self.n_actions = int(first.action_space.n)
        except (KeyError, TypeError, AttributeError):
            raise RLlibCheckpointError(
                f"checkpoint '{self.path}' was not trained on carshare-env's masked observations"
                f" (observation space {space})"
            ) from None

    def _check(self, obs: np.ndarray, masks: np.ndarray) -> None:
        if (
            obs.ndim != 2
            or masks.ndim != 2
            or obs.shape[1] != self.obs_dim
            or masks.shape[1] != self.n_actions
        ):
            raise RLlibCheckpointError(
                f"checkpoint '{self.path}' was trained on observations of size {self.obs_dim} with"
                f" {self.n_actions} actions, but this env gives observations of shape"
                f" {tuple(obs.shape[1:])} with"
                f" {masks.shape[-1]} actions (a different env.max_slots?)"
            )

    def _owner_rows(self, n: int, agents) -> np.ndarray:
        if len(self.owners) == 1:
            return np.zeros(n, np.int64)
        if agents is None or len(agents) != n:
            raise RLlibCheckpointError(
                f"'{self.path}' holds one module per CAV (policy_sharing: independent) and needs"
                " the agent names of the rows (predict(..., agents=[...]))"
            )
        return np.array(
            [int(str(a).rsplit("_", 1)[-1]) % len(self.owners) for a in agents], np.int64
        )

    def predict(self, observation, state=None, episode_start=None, deterministic=True, **kwargs):
        import torch

        obs = np.asarray(observation["observation"], np.float32)
        masks_raw = action_mask(observation)
        if obs.ndim == 1:
            obs, masks_raw = obs[None], masks_raw[None]
        self._check(obs, masks_raw)
        masks = masks_raw.astype(bool)
        owner = self._owner_rows(len(obs), kwargs.get("agents"))
        actions = np.zeros(len(obs), np.int64)
        with torch.no_grad():
            for k in np.unique(owner):
                rows = np.flatnonzero(owner == k)
                module = self.modules[self.owners[k]]
                batch = {
                    "obs": {
                        "observations": torch.as_tensor(obs[rows]),
                        "action_mask": torch.as_tensor(masks[rows].astype(np.float32)),
                    }
                }
                logits = module.forward_inference(batch)["action_dist_inputs"]
                logits = logits.masked_fill(~torch.as_tensor(masks[rows]), float("-inf"))
                if deterministic:
                    acts = logits.argmax(dim=1)
                else:
                    acts = torch.distributions.Categorical(logits=logits).sample()
                actions[rows] = acts.cpu().numpy()
        legal = masks[np.arange(len(actions)), np.clip(actions, 0, self.n_actions - 1)]
        actions[~legal] = 0  # the no-op is always legal (a safety net)
        return actions, state


def load_modules(path: str | os.PathLike) -> tuple[dict[str, Any], Path]:
    """The RLModules of a checkpoint spec (module id -> module) and the folder they came from."""
    target = resolve(path)
    try:
        from ray.rllib.core.rl_module.rl_module import RLModule
    except ImportError as exc:
        raise RLlibCheckpointError(
            f"loading the RLlib checkpoint '{path}' needs the rllib extra"
            f" (pip install -e '.[rllib]'): {exc}"
        ) from None
    try:
        multi = RLModule.from_checkpoint(str(target.resolve()))
    except Exception as exc:  # noqa: BLE001  a torn or foreign checkpoint: name it
        raise RLlibCheckpointError(
            f"cannot load the RLlib checkpoint '{target}': {type(exc).__name__}: {exc}"
        ) from None
    modules = (
        {mid: multi[mid] for mid in multi.keys()} if hasattr(multi, "keys") else {"shared": multi}
    )
    for m in modules.values():
        m.eval()
    return modules, target


def load(path: Path) -> RLlibPolicy:
    """The evaluator's loader: an RLlib checkpoint or run folder -> a policy."""
    modules, _ = load_modules(path)
    return RLlibPolicy(modules, Path(path))


def register() -> None:
    from carshare_env.evaluation.policy import register_checkpoint_loader

    register_checkpoint_loader("rllib", accepts, load)
