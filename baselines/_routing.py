"""Shared machinery of the analytic baselines: the next hop on a shortest path under
per-edge weights that each baseline chooses."""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from carshare_env.core.fleet import TO_DROPOFF, TO_PICKUP
from carshare_env.envs.masks import action_mask
from carshare_env.evaluation.policy import PolicyError


def next_hops(actions: np.ndarray, masks: np.ndarray, phase: np.ndarray, slot_costs) -> None:
    """Write into ``actions`` (m,) the next hop of each row at a decision (a legal exit besides
    the no-op) whose CAV drives to a target (``phase``, (m,): to the pickup or the drop-off):
    1 + its cheapest legal exit slot under ``slot_costs(rows, phase)``, which returns the
    (len(rows), S) costs-to-target of those rows' slots. Other rows keep their action."""
    rows = np.flatnonzero(masks[:, 1:].any(1) & ((phase == TO_PICKUP) | (phase == TO_DROPOFF)))
    for ph in (TO_PICKUP, TO_DROPOFF):
        sel = rows[phase[rows] == ph]
        if len(sel):
            cost = slot_costs(sel, ph)
            cost = np.where(masks[sel, 1 : 1 + cost.shape[1]] == 1, cost, np.inf)
            actions[sel] = 1 + np.argmin(cost, axis=1)


class RoutingPolicy(ABC):
    """At a decision, take the legal exit slot minimising ``w[e] + cost(head(e) → target)``.

    Subclasses choose the weights (:meth:`slot_costs`). An idle CAV, or a CAV without a
    decision, gets the no-op (0).
    """

    def reset(self, seed: int | None = None) -> None:  # noqa: B027 - optional hook, deterministic policies keep no state
        """Called by the evaluator at each episode start."""

    def predict(
        self,
        observation,
        state=None,
        episode_start=None,
        deterministic=True,
        *,
        env=None,
        agents=None,
    ):
        masks = action_mask(observation)
        actions = np.zeros(len(masks), dtype=np.int64)
        if env is None or agents is None:
            raise PolicyError(
                f"{type(self).__name__} reads the twin: call predict(..., env=env, agents=agents)"
            )
        sim = env.sim
        cavs = np.array([env.possible_agents.index(a) for a in agents], dtype=np.int64)

        def slot_costs(sel, ph):
            return self.slot_costs(sim, cavs[sel], ph)

        next_hops(actions, masks, sim.fleet.phase[cavs], slot_costs)
        return actions, state

    @abstractmethod
    def slot_costs(self, sim, cavs: np.ndarray, phase: int) -> np.ndarray:
        """(m, S) cost-to-target via each exit slot of the CAVs' nodes (inf where illegal)."""


class StaticWeightsPolicy(RoutingPolicy):
    """Routing on weights computed by :meth:`weights` (not the twin's cache)."""

    @abstractmethod
    def weights(self, sim) -> np.ndarray:
        """(E,) the edge weights this policy routes on."""

    def slot_costs(self, sim, cavs, phase):
        w = self.weights(sim)
        targets = sim.fleet.target()[cavs]
        cost, _ = sim.router.slot_costs_at(
            sim.net.edge_dst[sim.cav_edge[cavs]], sim.cav_edge[cavs], targets, w
        )
        return cost
