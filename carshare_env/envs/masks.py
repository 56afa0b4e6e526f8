"""The action mask, wherever ``env.action_mask`` puts it: one accessor for every consumer.

``env.action_mask`` places the ``np.int8`` mask in ``obs[agent]["action_mask"]`` (``obs``),
in ``infos[agent]["action_mask"]`` beside a bare observation (``info``), or in both
(``both``). The project's own consumers (the evaluator, the policies' ``predict`` batches,
the SB3 VecEnv and ``action_masks()``, the checkpoint loaders, the RLlib wrapper) read it
only through :func:`action_mask` and :func:`with_mask`, so each works under every placement.
The policies' ``predict`` protocol always gets the Dict form (:func:`with_mask`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces

MASK_KEY = "action_mask"
OBS_KEY = "observation"  # the vector observation's key in the Dict form


def action_mask(obs: Any, info: Mapping[str, Any] | None = None) -> np.ndarray:
    """One agent's (or a batch's) mask: ``obs["action_mask"]`` if the observation has one,
    else ``info["action_mask"]``; ``KeyError`` when neither does."""
    if isinstance(obs, Mapping) and MASK_KEY in obs:
        return np.asarray(obs[MASK_KEY])
    if info is not None and MASK_KEY in info:
        return np.asarray(info[MASK_KEY])
    raise KeyError(
        "no action mask in the observation or the info: under env.action_mask: info the mask is in"
        " infos[agent]['action_mask'], so pass the agent's info too"
    )


def with_mask(obs: Any, info: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The observation in the Dict form with the mask: the env's keys (``observation`` for a
    bare vector observation) plus ``action_mask``, whatever the placement."""
    out = dict(obs) if isinstance(obs, Mapping) else {OBS_KEY: obs}
    out[MASK_KEY] = action_mask(obs, info)
    return out


def without_mask(space: spaces.Dict) -> spaces.Space:
    """The observation space of ``env.action_mask: info``: a vector mode's bare ``Box``, or a
    graph mode's ``Dict`` without its ``action_mask`` key."""
    keys = {k: v for k, v in space.spaces.items() if k != MASK_KEY}
    return keys[OBS_KEY] if list(keys) == [OBS_KEY] else spaces.Dict(keys)
