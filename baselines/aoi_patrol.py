"""``aoi_patrol``: the exploration reference, an AoI-greedy patroller that explores only in
slack or idle time.

- **Loaded CAVs:** the fastest route on the twin (β = 0), as the paper's rule.
- **Empty CAVs** (to a pickup): a time budget per trip, fixed at the trip's first decision:
  ``deadline = t + c0 · (1 + slack_fraction) + slack_s``, with ``c0`` the rule's cost to the
  pickup then (eq. 2 with β = ``routing.beta``, so stale jams fade as for
  ``aoi_shortest_path``). At each decision it looks at the ``candidates`` stalest edges that
  no RSU covers and picks the stalest whose head node it can still pass on the way to the
  pickup within the deadline (eq. 2 costs here → head → pickup); it drives there, then on to
  the pickup. Without such an edge it follows the rule. So it detours through stale roads
  only while the pickup can wait, and the whole detour of a trip is bounded.
- **Idle CAVs** (on demand, at a decision): toward the head of the stalest edge no RSU covers
  (the stalest first), which keeps unseen roads fresh while no request waits.

It is a row of the headroom table, not a criterion: it shows what plain exploration of the
twin buys against the tuned rule and the perfect-information ceiling.
"""

from __future__ import annotations

import numpy as np

from carshare_env.core.fleet import IDLE, TO_DROPOFF, TO_PICKUP
from carshare_env.evaluation.policy import PolicyError


class AoIPatrol:
    def __init__(
        self,
        slack_fraction: float = 0.2,
        slack_s: float = 30.0,
        candidates: int = 8,
        min_aoi_s: float = 30.0,
    ) -> None:
        self.slack_fraction, self.slack_s = float(slack_fraction), float(slack_s)
        self.candidates, self.min_aoi_s = int(candidates), float(min_aoi_s)
        self._deadline: dict[
            int, tuple[float, float]
        ] = {}  # cav -> (task start, latest arrival [s])

    def reset(self, seed: int | None = None) -> None:
        self._deadline = {}

    def _stalest(self, sim, here: int, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Head nodes of the ``k`` stalest edges no RSU covers (AoI >= min_aoi_s), and their AoI."""
        aoi = np.where(sim.twin.rsu_covered, -np.inf, sim.twin.aoi(sim.t))
        aoi[sim.net.edge_dst == here] = -np.inf  # already here
        k = min(k, len(aoi))
        top = np.argpartition(-aoi, k - 1)[:k]
        top = top[aoi[top] >= self.min_aoi_s]
        top = top[np.argsort(-aoi[top], kind="stable")]
        return sim.net.edge_dst[top], aoi[top]

    def _toward(self, sim, cav: int, mask: np.ndarray, beta: float, target: int) -> int:
        cost, _ = sim.slot_costs(np.array([cav]), beta, targets=np.array([target]))
        cost = np.where(mask[1 : 1 + cost.shape[1]] == 1, cost[0], np.inf)
        return 1 + int(np.argmin(cost)) if np.isfinite(cost).any() else 0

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
        masks = np.asarray(observation["action_mask"])
        actions = np.zeros(len(masks), dtype=np.int64)
        if env is None or agents is None:
            raise PolicyError("AoIPatrol reads the twin: call predict(..., env=env, agents=agents)")
        sim, f = env.sim, env.sim.fleet
        beta = sim.cfg.routing.beta
        for row, agent in enumerate(agents):
            mask = masks[row]
            if not mask[1:].any():
                continue
            cav = env.possible_agents.index(agent)
            here = int(sim.net.edge_dst[sim.cav_edge[cav]])
            ph = int(f.phase[cav])
            if ph == TO_DROPOFF:
                actions[row] = self._toward(sim, cav, mask, 0.0, int(f.dropoff[cav]))
            elif ph == TO_PICKUP:
                pickup = int(f.pickup[cav])
                heads, _ = self._stalest(sim, here, self.candidates)
                to_pickup = sim.cost_rows(
                    beta, np.array([pickup]), need=np.array([[here, *heads]])
                )[0]
                start = float(f.task_start_s[cav])
                if self._deadline.get(cav, (None,))[0] != start:
                    budget = to_pickup[here] * (1.0 + self.slack_fraction) + self.slack_s
                    self._deadline[cav] = (start, sim.t + budget)
                left = self._deadline[cav][1] - sim.t
                target = pickup
                if len(heads):
                    via = (
                        sim.cost_rows(beta, heads, need=np.full((len(heads), 1), here))[:, here]
                        + to_pickup[heads]
                    )
                    ok = np.flatnonzero(via <= left)
                    if len(ok):
                        target = int(heads[ok[0]])
                actions[row] = self._toward(sim, cav, mask, beta, target)
            elif ph == IDLE:
                heads, _ = self._stalest(sim, here, self.candidates)
                if len(heads):
                    actions[row] = self._toward(sim, cav, mask, beta, int(heads[0]))
        return actions, state
