"""``free_flow_shortest_path``: the ego decision of the paper's PoC 2.

Routes on the static map's free-flow times ``T_free``, with no shared data at all.
"""

from __future__ import annotations

from ._routing import StaticWeightsPolicy


class FreeFlowShortestPath(StaticWeightsPolicy):
    def weights(self, sim):
        return sim.net.t_free_s
