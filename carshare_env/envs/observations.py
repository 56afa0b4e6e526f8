"""Flat per-CAV observations with map-independent shapes and fixed ranges.

Times, AoIs and costs are squashed as ``x / (x + s)`` with ``s = env.time_scale_s``, which
maps ``[0, ∞]`` onto ``[0, 1]`` (``inf`` → 1), so no feature depends on the map's size.
"""

from __future__ import annotations

import numpy as np

from carshare_env.core.fleet import NUM_PHASES
from carshare_env.core.simulator import Simulator

OWN_FEATURES = ("phase_idle", "phase_to_pickup", "phase_dwell", "phase_to_dropoff", "time_in_phase", "at_decision")
SLOT_FEATURES = (
    "valid", "t_free", "t_dynamic", "aoi", "rsu", "other_cavs", "cost_to_target_beta0", "cost_to_target_beta",
)
GLOBAL_FEATURES = ("mean_aoi", "stale_fraction", "traffic_phase", "episode_progress")


def obs_size(max_slots: int) -> int:
    return len(OWN_FEATURES) + max_slots * len(SLOT_FEATURES) + len(GLOBAL_FEATURES)


def squash(x: np.ndarray, scale: float) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    out = np.where(np.isinf(x), 1.0, x / (np.where(np.isinf(x), 1.0, x) + scale))
    return np.clip(out, 0.0, 1.0)


class SlotObservation:
    """Builds the (C, obs_size) observation matrix of every CAV from the simulator's state."""

    def __init__(self, sim: Simulator, max_slots: int, time_scale_s: float, stale_threshold_s: float) -> None:
        self.sim, self.S, self.scale, self.stale = sim, max_slots, time_scale_s, stale_threshold_s
        self.size = obs_size(max_slots)
        n_phases = len(sim.phase_names)
        self._phase_div = max(1, n_phases - 1)

    def build(self, deciding: np.ndarray, masks: np.ndarray, exits: np.ndarray) -> np.ndarray:
        """``deciding`` (m,) CAVs at a decision, ``exits`` (m, S) their legal exits (-1 padded)."""
        sim, s, scale = self.sim, self.S, self.scale
        f, t, c = sim.fleet, sim.t, sim.n_cavs
        obs = np.zeros((c, self.size), dtype=np.float32)
        obs[np.arange(c), f.phase] = 1.0
        obs[:, NUM_PHASES] = squash(t - f.phase_since_s, scale)
        obs[deciding, NUM_PHASES + 1] = 1.0
        g0 = len(OWN_FEATURES) + s * len(SLOT_FEATURES)
        aoi = sim.twin.aoi(t)
        obs[:, g0] = squash(sim.twin.mean_aoi(t), scale)
        obs[:, g0 + 1] = float((aoi > self.stale).mean())
        obs[:, g0 + 2] = sim.traffic.schedule.phase_index(t) / self._phase_div
        obs[:, g0 + 3] = min(1.0, max(0.0, t / sim.horizon_s))
        if len(deciding):
            obs[deciding, len(OWN_FEATURES):g0] = self._slots(deciding, exits, aoi).reshape(len(deciding), -1)
        return obs

    def _slots(self, cavs: np.ndarray, exits: np.ndarray, aoi: np.ndarray) -> np.ndarray:
        sim, scale = self.sim, self.scale
        twin = sim.twin
        m = len(cavs)
        feats = np.zeros((m, self.S, len(SLOT_FEATURES)))
        valid = exits >= 0
        safe = np.where(valid, exits, 0)
        heading = np.where(sim.fleet.next_edge >= 0, sim.fleet.next_edge, sim.cav_edge)
        per_edge = np.bincount(heading, minlength=sim.net.num_edges)
        mine = (heading[cavs][:, None] == safe).astype(np.float64)
        cost0 = np.full((m, self.S), np.inf)
        costb = np.full((m, self.S), np.inf)
        c0, _ = sim.slot_costs(cavs, 0.0)
        cb, _ = sim.slot_costs(cavs, sim.cfg.routing.beta)
        cost0[:, : c0.shape[1]], costb[:, : cb.shape[1]] = c0, cb
        no_target = sim.fleet.target()[cavs] < 0
        cost0[no_target] = np.inf
        costb[no_target] = np.inf
        feats[..., 0] = valid
        feats[..., 1] = squash(twin.t_free[safe], scale)
        feats[..., 2] = squash(twin.t_dynamic()[safe], scale)
        feats[..., 3] = squash(aoi[safe], scale)
        feats[..., 4] = twin.rsu_covered[safe]
        others = per_edge[safe] - mine
        feats[..., 5] = others / (others + 1.0)
        feats[..., 6] = squash(cost0, scale)
        feats[..., 7] = squash(costb, scale)
        feats[~valid] = 0.0
        return feats
