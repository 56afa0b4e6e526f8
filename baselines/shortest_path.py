"""``shortest_path``: the paper's conventional method.

β = 0 in both phases: the fastest route on the twin's latest data, ignoring its freshness.
"""

from __future__ import annotations

from ._routing import RoutingPolicy


class ShortestPath(RoutingPolicy):
    def slot_costs(self, sim, cavs, phase):
        cost, _ = sim.slot_costs(cavs, 0.0)
        return cost
