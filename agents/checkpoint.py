"""The evaluator's SB3 checkpoint loader, and checkpoint helpers shared with training.

A checkpoint is an SB3 ``.zip`` (MaskablePPO or PPO, detected from the saved policy class)
or a training run folder, which resolves to ``best_model.zip``, else ``final_model.zip``,
else the latest ``checkpoints/step_*.zip``. A run with independent policies
(``policy_sharing: independent``) holds *model sets* instead: folders of one zip per CAV
(``best_model/cav_0.zip``, ``final_model/cav_<k>.zip``, ``checkpoints/step_<N>/cav_<k>.zip``);
such a folder (or its run folder) loads as one :class:`IndependentPolicy` that routes each
agent's rows to its own model (``cav_i`` -> model ``i mod n``). The loaded
:class:`SB3Policy` answers the evaluator's ``predict`` protocol on a batch of agents'
observations and never returns a masked action: MaskablePPO predicts with ``action_masks``,
PPO's logits are masked before the arg-max (or the sample).

Heavy imports (torch, SB3) happen inside functions, so ``import carshare_agents`` works
without the training extra.
"""

from __future__ import annotations

import json
import os
import re
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from carshare_env.envs.masks import action_mask
from carshare_env.evaluation.policy import PolicyError

RUN_FILES = ("best_model.zip", "final_model.zip")
RUN_ENTRIES = ("best_model.zip", "best_model", "final_model.zip", "final_model")
CHECKPOINT_RE = re.compile(r"^step_(\d+)(\.zip)?$")
MODEL_SET_RE = re.compile(r"^cav_(\d+)\.zip$")


class CheckpointError(PolicyError):
    """A checkpoint is missing, unreadable, or does not fit the env it is used with."""


# ---------------------------------------------------------------------- files


def model_set_files(folder: Path) -> list[Path]:
    """The ``cav_<k>.zip`` of a model set (independent policies), by index; [] if not one.

    The indices must be ``0 .. n-1``.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found = {}
    for p in folder.iterdir():
        m = MODEL_SET_RE.match(p.name)
        if m and p.is_file():
            found[int(m.group(1))] = p
    if not found or sorted(found) != list(range(len(found))):
        return []
    return [found[k] for k in range(len(found))]


def is_model_set(path: Path) -> bool:
    return bool(model_set_files(path))


def steps_in(run_dir: Path, pattern: re.Pattern, keep) -> list[tuple[int, Path]]:
    """``(step, path)`` of the entries of the run's ``checkpoints/`` whose name matches
    ``pattern`` (group 1: the step) and that ``keep(path, match)`` accepts, oldest first
    (both engines' run folders)."""
    folder = Path(run_dir) / "checkpoints"
    if not folder.is_dir():
        return []
    found = []
    for p in folder.iterdir():
        m = pattern.match(p.name)
        if m and keep(p, m):
            found.append((int(m.group(1)), p))
    return sorted(found)


def checkpoints_in(run_dir: Path) -> list[tuple[int, Path]]:
    """``(step, path)`` of the run's ``checkpoints/step_*.zip`` (or ``step_*/`` model sets), oldest
    first."""
    return steps_in(
        run_dir,
        CHECKPOINT_RE,
        lambda p, m: (m.group(2) and p.is_file()) or (not m.group(2) and is_model_set(p)),
    )


def latest_checkpoint(run_dir: Path) -> Path | None:
    found = checkpoints_in(run_dir)
    return found[-1][1] if found else None


def resolve_checkpoint(path: str | os.PathLike) -> Path:
    """The ``.zip`` (or model-set folder) a checkpoint spec stands for (a file, a model set, or a
    run folder)."""
    p = Path(path)
    if p.is_dir():
        if is_model_set(p):
            return p
        for name in RUN_ENTRIES:
            q = p / name
            if (q.is_file() and name.endswith(".zip")) or is_model_set(q):
                return q
        latest = latest_checkpoint(p)
        if latest is not None:
            return latest
        raise CheckpointError(
            f"run folder '{p}' holds no {' / '.join(RUN_FILES)} (or best_model/ / final_model/"
            " with cav_<k>.zip) and no checkpoints/step_*"
        )
    if not p.is_file():
        raise CheckpointError(f"checkpoint '{p}' does not exist")
    return p


def is_sb3_zip(path: Path) -> bool:
    try:
        with zipfile.ZipFile(path) as z:
            return "data" in z.namelist() and "policy.pth" in z.namelist()
    except (OSError, zipfile.BadZipFile):
        return False


def accepts(path: Path) -> bool:
    """The evaluator's test: an SB3 ``.zip``, or a run folder with a model in it."""
    path = Path(path)
    if path.is_dir():
        try:
            target = resolve_checkpoint(path)
        except CheckpointError:
            return False
        if target.is_dir():
            return all(is_sb3_zip(f) for f in model_set_files(target))
        return is_sb3_zip(target)
    return path.suffix == ".zip" and path.is_file() and is_sb3_zip(path)


def read_meta(path: str | os.PathLike) -> dict[str, Any]:
    """Algorithm, spaces and step counter of a checkpoint, without building the model."""
    from stable_baselines3.common.save_util import json_to_data

    p = resolve_checkpoint(path)
    if p.is_dir():  # a model set: the meta of its first model (all share the spaces)
        p = model_set_files(p)[0]
    try:
        with zipfile.ZipFile(p) as z:
            raw = z.read("data").decode()
    except (OSError, KeyError, zipfile.BadZipFile) as exc:
        raise CheckpointError(f"'{p}' is not an SB3 checkpoint: {exc}") from None
    module = json.loads(raw).get("policy_class", {}).get("__module__", "")
    skip = {
        k: None
        for k in (
            "policy_class",
            "lr_schedule",
            "learning_rate",
            "clip_range",
            "clip_range_vf",
            "_last_obs",
            "_last_episode_starts",
            "_last_original_obs",
            "ep_info_buffer",
            "ep_success_buffer",
            "rollout_buffer_class",
            "rollout_buffer_kwargs",
            "action_noise",
            "policy_kwargs",
        )
    }
    data = json_to_data(raw, custom_objects=skip)
    return {
        "path": p,
        "algorithm": "maskable_ppo" if module.startswith("sb3_contrib") else "ppo",
        "observation_space": data["observation_space"],
        "action_space": data["action_space"],
        "num_timesteps": int(data.get("num_timesteps", 0)),
        "n_envs": int(data.get("n_envs", 1)),
    }


def algorithm_class(name: str):
    if name == "maskable_ppo":
        from sb3_contrib import MaskablePPO

        return MaskablePPO
    if name == "ppo":
        from stable_baselines3 import PPO

        return PPO
    raise CheckpointError(f"unknown algorithm '{name}' (maskable_ppo or ppo)")


def describe_spaces(obs_space, act_space) -> str:
    parts = []
    for key, sp in getattr(obs_space, "spaces", {"obs": obs_space}).items():
        parts.append(f"{key}{tuple(sp.shape)}")
    n = getattr(act_space, "n", None)
    return (
        f"obs {{{', '.join(parts)}}}, actions Discrete({int(n)})"
        if n is not None
        else f"obs {{{', '.join(parts)}}}, {act_space}"
    )


def check_spaces(meta: dict, obs_space, act_space, what: str = "this env") -> None:
    """Raise :class:`CheckpointError` naming both sides when a checkpoint does not fit."""
    if meta["observation_space"] != obs_space or meta["action_space"] != act_space:
        raise CheckpointError(
            f"checkpoint '{meta['path']}' does not fit {what}: it was trained on"
            f" {describe_spaces(meta['observation_space'], meta['action_space'])}, but {what} has"
            f" {describe_spaces(obs_space, act_space)} (different env.max_slots, or another"
            " policy_sharing?)"
        )


def load_model(path: str | os.PathLike, env=None, for_training: bool = False):
    """Load an SB3 model; for inference the saved seed is dropped (no global reseeding)."""
    meta = read_meta(path)
    cls = algorithm_class(meta["algorithm"])
    if env is not None:
        check_spaces(meta, env.observation_space, env.action_space, "the training env")
    custom = None if for_training else {"seed": None}
    return cls.load(str(meta["path"]), env=env, device="cpu", custom_objects=custom), meta


# ---------------------------------------------------------------------- the policy


class SB3Policy:
    """A trained SB3 model behind the evaluator's ``predict`` protocol (never a masked action)."""

    def __init__(self, model, algorithm: str, path: Path) -> None:
        self.model = model
        self.algorithm = algorithm
        self.path = Path(path)
        space = model.observation_space
        self.obs_dim = int(space["observation"].shape[0])
        self.n_actions = int(model.action_space.n)
        self.roles = int(space["role"].shape[0]) if "role" in space.spaces else 0

    def _check(self, obs: np.ndarray, masks: np.ndarray) -> None:
        if (
            obs.ndim != 2
            or masks.ndim != 2
            or obs.shape[1] != self.obs_dim
            or masks.shape[1] != self.n_actions
        ):
            raise CheckpointError(
                f"checkpoint '{self.path}' was trained on observations of size {self.obs_dim} with"
                f" {self.n_actions} actions, but this env gives observations of shape"
                f" {tuple(obs.shape[1:])} with"
                f" {masks.shape[-1]} actions (a different env.max_slots?)"
            )

    def _role_rows(self, n: int, agents) -> np.ndarray:
        if agents is None or len(agents) != n:
            raise CheckpointError(
                f"checkpoint '{self.path}' is agent-conditioned (policy_sharing: role_conditioned)"
                " and needs"
                " the agent names of the rows (predict(..., agents=[...]))"
            )
        role = np.zeros((n, self.roles), np.float32)
        for r, agent in enumerate(agents):
            idx = int(str(agent).rsplit("_", 1)[-1])
            role[r, idx % self.roles] = 1.0  # more CAVs than at training: roles repeat
        return role

    def predict(self, observation, state=None, episode_start=None, deterministic=True, **kwargs):
        obs = np.asarray(observation["observation"], np.float32)
        masks_raw = action_mask(observation)
        if obs.ndim == 1:
            obs, masks_raw = obs[None], masks_raw[None]
        self._check(obs, masks_raw)
        masks = masks_raw.astype(bool)
        batch = {"observation": obs, "action_mask": masks_raw.astype(np.int8)}
        if self.roles:
            batch["role"] = self._role_rows(len(obs), kwargs.get("agents"))
        if self.algorithm == "maskable_ppo":
            actions, _ = self.model.predict(
                batch, state, episode_start, deterministic, action_masks=masks
            )
        else:
            actions = self._masked_ppo(batch, masks, deterministic)
        actions = np.asarray(actions, np.int64).reshape(-1)
        rows = np.arange(len(actions))
        illegal = (
            ~masks[rows, np.clip(actions, 0, self.n_actions - 1)]
            | (actions < 0)
            | (actions >= self.n_actions)
        )
        actions[illegal] = (
            0  # the no-op is always legal (never hit with masked logits; a safety net)
        )
        return actions, state

    def _masked_ppo(self, batch: dict, masks: np.ndarray, deterministic: bool) -> np.ndarray:
        import torch as th

        policy = self.model.policy
        policy.set_training_mode(False)
        obs_t, _ = policy.obs_to_tensor(batch)
        with th.no_grad():
            logits = policy.get_distribution(obs_t).distribution.logits
            logits = logits.masked_fill(~th.as_tensor(masks, device=logits.device), float("-inf"))
            if deterministic:
                acts = logits.argmax(dim=1)
            else:
                acts = th.distributions.Categorical(logits=logits).sample()
        return acts.cpu().numpy()


class IndependentPolicy:
    """A model set (one SB3 model per CAV) behind the evaluator's ``predict`` protocol.

    Row ``r`` goes to model ``i mod n`` for agent ``cav_i`` (``agents=`` is required); each
    model never returns a masked action (:class:`SB3Policy`).
    """

    def __init__(self, policies: list[SB3Policy], path: Path) -> None:
        self.policies = list(policies)
        self.path = Path(path)

    def predict(self, observation, state=None, episode_start=None, deterministic=True, **kwargs):
        obs = np.asarray(observation["observation"])
        masks = action_mask(observation)
        if obs.ndim == 1:
            obs, masks = obs[None], masks[None]
        agents = kwargs.get("agents")
        if agents is None or len(agents) != len(obs):
            raise CheckpointError(
                f"'{self.path}' holds one model per CAV (policy_sharing: independent) and needs"
                " the agent names of the rows (predict(..., agents=[...]))"
            )
        owner = np.array(
            [int(str(a).rsplit("_", 1)[-1]) % len(self.policies) for a in agents], np.int64
        )
        actions = np.zeros(len(obs), np.int64)
        for k in np.unique(owner):
            rows = np.flatnonzero(owner == k)
            acts, _ = self.policies[k].predict(
                {"observation": obs[rows], "action_mask": masks[rows]}, None, None, deterministic
            )
            actions[rows] = acts
        return actions, state


# The training env options that decide what a policy sees and controls. The evaluator applies
# the ones a checkpoint was trained with to that policy's episodes (``env_overrides``); rewards
# and everything that shapes traffic are not among them, so common random numbers hold.
POLICY_ENV_OPTIONS = {
    "observation": None,  # the whole section: features, mode, ...
    "env": ("transport_control", "time_scale_s", "stale_threshold_s", "max_slots"),
}


def training_config_of(target: Path) -> Path | None:
    """The training config a checkpoint came with: ``config.yaml`` of the run folder holding it
    (the checkpoint itself, ``best_model.zip``, ``checkpoints/step_N.zip`` or a model set's
    ``cav_k.zip``), else a ``<name>.config.yaml`` beside a bare ``<name>.zip``."""
    target = Path(target)
    for folder in (target, *list(target.parents)[:3]):
        if (folder / "config.yaml").is_file() and (folder / "command.txt").is_file():
            return folder / "config.yaml"
    side = target.with_name(target.name.removesuffix(".zip") + ".config.yaml")
    return side if side.is_file() else None


def policy_env_overrides(target: Path) -> dict[str, Any]:
    """The options of :data:`POLICY_ENV_OPTIONS` the checkpoint's training config set in its
    ``env_overrides`` (empty without a training config)."""
    import yaml

    path = training_config_of(target)
    if path is None:
        return {}
    try:
        overrides = (yaml.safe_load(path.read_text()) or {}).get("env_overrides") or {}
    except (OSError, yaml.YAMLError, AttributeError) as exc:
        raise CheckpointError(f"the training config '{path}' of a checkpoint: {exc}") from None
    out: dict[str, Any] = {}
    for section, keys in POLICY_ENV_OPTIONS.items():
        given = overrides.get(section)
        if not isinstance(given, dict):
            continue
        picked = dict(given) if keys is None else {k: given[k] for k in keys if k in given}
        if picked:
            out[section] = picked
    return out


def load(path: Path) -> SB3Policy | IndependentPolicy:
    """The evaluator's loader: a ``.zip``, a model set or a run folder -> a policy, carrying the
    env options it was trained with (:func:`policy_env_overrides`) as ``env_overrides``."""
    try:
        target = resolve_checkpoint(path)
        if target.is_dir():
            policies = []
            for f in model_set_files(target):
                model, meta = load_model(f)
                policies.append(SB3Policy(model, meta["algorithm"], meta["path"]))
            policy: SB3Policy | IndependentPolicy = IndependentPolicy(policies, target)
        else:
            model, meta = load_model(path)
            policy = SB3Policy(model, meta["algorithm"], meta["path"])
    except CheckpointError:
        raise
    except ImportError as exc:
        raise CheckpointError(
            f"loading '{path}' needs the training extra (torch, stable-baselines3, sb3-contrib):"
            f" {exc}"
        ) from None
    policy.env_overrides = policy_env_overrides(target)
    return policy


def register() -> None:
    from carshare_env.evaluation.policy import register_checkpoint_loader

    register_checkpoint_loader("sb3", accepts, load)
