"""``aoi_shortest_path``: the paper's proposal.

Empty CAVs take the next hop of the shortest path to the pickup under the AoI-weighted
travel time (eq. 2) with β = ``routing.beta``; loaded CAVs use β = 0 (the fastest route on
the twin's latest data). It re-plans at every intersection on the twin's current data, and
equals the core's autopilot.
"""

from __future__ import annotations

from carshare_env.core.fleet import TO_PICKUP

from ._routing import RoutingPolicy


class AoIShortestPath(RoutingPolicy):
    def __init__(self, beta: float | None = None) -> None:
        self.beta = beta  # None: the scenario's routing.beta

    def slot_costs(self, sim, cavs, phase):
        beta = (
            (sim.cfg.routing.beta if self.beta is None else self.beta)
            if phase == TO_PICKUP
            else 0.0
        )
        cost, _ = sim.slot_costs(cavs, beta)
        return cost
