"""Reward components of one env step and their weights (``env.rewards``).

Every component is reported in ``infos[agent]["reward_components"]`` already weighted, and
the reward is their sum. Costs are integrated over the step's simulated duration.

| component   | per CAV                                                                  |
|-------------|--------------------------------------------------------------------------|
| delivery    | ``delivery`` × drop-offs this step                                       |
| pickup      | ``pickup`` × pickups this step                                           |
| time_cost   | −``time_cost`` × step duration [s]                                       |
| info_gain   | ``info_gain`` × AoI [s] this CAV's sensing reset (split between sensors) |
| team_aoi    | −``team_aoi`` × ∫ spatial mean AoI dt over the step [s²]                 |
| team_delivery | ``team_delivery`` × drop-offs of the whole fleet this step (shared)    |

``team_delivery`` pays every CAV for every drop-off of the fleet: a CAV whose detour keeps the
twin fresh for another's trip is paid when that trip ends (credit assignment between CAVs).
"""

from __future__ import annotations

import numpy as np

from carshare_env.config import RewardConfig

COMPONENTS = ("delivery", "pickup", "time_cost", "info_gain", "team_aoi", "team_delivery")


def reward_components(
    w: RewardConfig,
    dropoffs: np.ndarray,
    pickups: np.ndarray,
    dt_s: float,
    info_gain_s: np.ndarray,
    aoi_integral_s2: float,
) -> dict[str, np.ndarray]:
    """(C,) arrays per component, weighted."""
    c = len(dropoffs)
    return {
        "delivery": w.delivery * dropoffs.astype(np.float64),
        "pickup": w.pickup * pickups.astype(np.float64),
        "time_cost": _filled(c, -w.time_cost * dt_s),
        "info_gain": w.info_gain * info_gain_s,
        "team_aoi": _filled(c, -w.team_aoi * aoi_integral_s2),
        "team_delivery": _filled(c, w.team_delivery * float(dropoffs.sum())),
    }


def _filled(c: int, value: float) -> np.ndarray:
    """``np.full(c, value)`` (its dtype too) at a fraction of its per-call cost."""
    out = np.empty(c, np.asarray(value).dtype)
    out.fill(value)
    return out
