"""Episode statistics of a finished carshare-env episode (shared by the SB3 and RLlib adapters; no
RL library)."""

from __future__ import annotations

from typing import Any

from carshare_env.envs.parallel import CarShareParallelEnv

# the statistics the trainers log per episode (``carshare/<key>``)
LOGGED_KEYS = (
    "delivery_rate_tasks_per_min",
    "mean_aoi_s",
    "peak_mean_aoi_s",
    "twin_error",
    "total_tasks",
    "invalid_actions",
    "empty_km",
)
# ... and per traffic phase (``carshare/<phase>/<key>``)
PHASE_KEYS = ("tasks_per_min", "mean_aoi_s", "peak_mean_aoi_s")


def episode_stats(env: CarShareParallelEnv) -> dict[str, Any]:
    """Statistics of the episode that just ended in ``env`` (fleet-wide)."""
    sim = env.sim
    summary = sim.summary()
    m = sim.metrics.as_dict()
    minutes = max(float(summary["sim_time_s"]), 1e-9) / 60.0
    aoi = m["mean_aoi_s"]
    return {
        "total_tasks": int(summary["total_tasks"]),
        "delivery_rate_tasks_per_min": summary["total_tasks"] / minutes,
        "mean_aoi_s": float(aoi.mean()) if len(aoi) else float("nan"),
        "peak_mean_aoi_s": float(aoi.max()) if len(aoi) else float("nan"),
        "twin_error": float(m["twin_error"].mean()) if len(aoi) else float("nan"),
        "sim_time_s": float(summary["sim_time_s"]),
        "empty_km": float(summary["empty_km"]),
        "phases": {
            name: {k: float(p[k]) for k in PHASE_KEYS} for name, p in summary["phases"].items()
        },
    }
