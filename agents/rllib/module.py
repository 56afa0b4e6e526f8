"""The masked PPO RLModule (RLlib new API stack, torch).

:class:`MaskedPPOTorchRLModule` follows RLlib's action-masking example
(``ray.rllib.examples.rl_modules.classes.action_masking_rlm``): the observation is a Dict
``{"observations": Box, "action_mask": Box}`` (:mod:`carshare_agents.rllib.env` maps the
env's keys to these); the networks of RLlib's default PPO module see only
``observations``, and the mask is applied to the action logits of every forward pass
(inference, exploration, training), so a masked action has probability 0 and is never
sampled. Unlike the example, the batch is not modified in place, and the mask may come
as any numeric dtype.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
from carshare_agents.rllib.env import MASK_KEY, OBS_KEY
from ray.rllib.algorithms.ppo.torch.default_ppo_torch_rl_module import DefaultPPOTorchRLModule
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.apis.value_function_api import ValueFunctionAPI
from ray.rllib.core.rl_module.rl_module import RLModule
from ray.rllib.utils.annotations import override
from ray.rllib.utils.framework import try_import_torch
from ray.rllib.utils.torch_utils import FLOAT_MIN

torch, _ = try_import_torch()


class MaskedPPOTorchRLModule(DefaultPPOTorchRLModule):
    """RLlib's default PPO module on ``obs["observations"]``, with ``obs["action_mask"]`` applied to
    the logits."""

    def __init__(
        self, *args: Any, observation_space: gym.Space | None = None, **kwargs: Any
    ) -> None:
        if not isinstance(observation_space, gym.spaces.Dict) or set(observation_space.spaces) != {
            OBS_KEY,
            MASK_KEY,
        }:
            raise ValueError(
                f"MaskedPPOTorchRLModule needs a Dict observation space with the keys '{OBS_KEY}'"
                f" and '{MASK_KEY}'"
                " (wrap the env in carshare_agents.rllib.env.RLlibObservationKeys), got"
                f" {observation_space}"
            )
        self.observation_space_with_mask = observation_space
        super().__init__(*args, observation_space=observation_space[OBS_KEY], **kwargs)

    @override(DefaultPPOTorchRLModule)
    def setup(self) -> None:
        super().setup()  # the networks are built for the observations alone
        self.observation_space = self.observation_space_with_mask

    @staticmethod
    def _split(batch: dict[str, Any]) -> tuple[Any, dict[str, Any]]:
        obs = batch[Columns.OBS]
        if isinstance(obs, dict):
            return obs[MASK_KEY], {**batch, Columns.OBS: obs[OBS_KEY]}
        if MASK_KEY not in batch:
            raise ValueError(f"MaskedPPOTorchRLModule: the batch holds no '{MASK_KEY}'")
        return batch[MASK_KEY], batch

    @staticmethod
    def _mask(out: dict[str, Any], mask: Any) -> dict[str, Any]:
        logits = out[Columns.ACTION_DIST_INPUTS]
        allowed = torch.as_tensor(mask, device=logits.device) > 0
        out[Columns.ACTION_DIST_INPUTS] = torch.where(
            allowed, logits, torch.full_like(logits, FLOAT_MIN)
        )
        return out

    @override(RLModule)
    def _forward_inference(self, batch: dict[str, Any], **kwargs: Any) -> dict[str, Any]:
        mask, inner = self._split(batch)
        return self._mask(super()._forward_inference(inner, **kwargs), mask)

    @override(RLModule)
    def _forward_exploration(self, batch: dict[str, Any], **kwargs: Any) -> dict[str, Any]:
        mask, inner = self._split(batch)
        return self._mask(super()._forward_exploration(inner, **kwargs), mask)

    @override(RLModule)
    def _forward_train(self, batch: dict[str, Any], **kwargs: Any) -> dict[str, Any]:
        mask, inner = self._split(batch)
        return self._mask(super()._forward_train(inner, **kwargs), mask)

    @override(ValueFunctionAPI)
    def compute_values(self, batch: dict[str, Any], embeddings: Any = None):
        _, inner = self._split(batch) if isinstance(batch[Columns.OBS], dict) else (None, batch)
        return super().compute_values(inner, embeddings)
