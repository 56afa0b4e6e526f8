"""DIAGNOSTIC ONLY: the true traffic on each exit's route, appended to the vector observation.

``observation.diagnostic_truth: true`` (off by default; nothing in the benchmark tasks sets it)
appends :data:`TRUTH_SLOT_FEATURES` per exit slot after every other column of the vector
observation. It reads the simulator's **true** traffic (``sim.traffic.density()``), which no
deployable policy can see: a policy trained with it is a *privileged check* of the learner
(can the optimiser use route information at all, if it is perfect?), never a shipped policy
and never a benchmark entry. See docs/learned.md, "carshare-v1: first rungs (Campus)".

Per slot ``j`` (CAVs at a decision with a target, legal slots; zeros otherwise), on the slot's
route as :mod:`carshare_env.envs.route_risk` defines it (the slot's exit, then the twin's
fastest path, β = 0, to the CAV's target, at most ``MAX_HOPS`` edges:
:func:`carshare_env.envs.route_features.follow_routes`):

- ``true_route_density``: the densest **true** edge on the route, ``max k / k_max`` (clipped
  to 1), from the traffic's vehicle counts at the moment of the observation.
"""

from __future__ import annotations

import numpy as np

from carshare_env.core.simulator import Simulator
from carshare_env.envs.route_features import follow_routes

TRUTH_SLOT_FEATURES = ("true_route_density",)


def truth_size(max_slots: int) -> int:
    return max_slots * len(TRUTH_SLOT_FEATURES)


class DiagnosticTruth:
    """Builds the (C, truth_size) diagnostic columns (see the module docstring)."""

    def __init__(self, sim: Simulator, max_slots: int) -> None:
        self.sim, self.S = sim, max_slots
        self.size = truth_size(max_slots)

    def true_density(self) -> np.ndarray:
        """(E,) the true density of every edge now, as a fraction of its jam density, in [0, 1]."""
        sim = self.sim
        return np.clip(sim.traffic.density() / sim.net.k_max_vpm, 0.0, 1.0)

    def build(self, deciding: np.ndarray, exits: np.ndarray) -> np.ndarray:
        """``deciding`` (m,) CAVs at a decision, ``exits`` (m, S) their legal exits (-1 padded)."""
        sim = self.sim
        out = np.zeros((sim.n_cavs, self.size), np.float32)
        targets = sim.fleet.target()[deciding] if len(deciding) else np.zeros(0, np.int64)
        pair_row, pair_slot, route = follow_routes(sim, targets, exits, self.S)
        if len(pair_row) == 0:
            return out
        k = self.true_density()
        on = route >= 0
        worst = np.where(on, k[np.where(on, route, 0)], 0.0).max(axis=1)
        out[deciding[pair_row], pair_slot * len(TRUTH_SLOT_FEATURES)] = worst
        return out


class WithDiagnosticTruth:
    """A vector observation builder (:class:`~carshare_env.envs.observations.SlotObservation`)
    with the :class:`DiagnosticTruth` columns appended; the same interface."""

    def __init__(self, builder, truth: DiagnosticTruth) -> None:
        self.builder, self.truth = builder, truth
        self.size = builder.size + truth.size

    @property
    def route_risk(self):
        return self.builder.route_risk

    def reset(self) -> None:
        self.builder.reset()

    def build(self, deciding: np.ndarray, masks: np.ndarray, exits: np.ndarray) -> np.ndarray:
        base = self.builder.build(deciding, masks, exits)
        return np.concatenate([base, self.truth.build(deciding, exits)], axis=1)

    def __getattr__(self, name: str):  # anything else of the wrapped builder (e.g. base_size)
        if name in ("builder", "truth"):  # not set yet (copy, unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.builder, name)
