"""``oracle_shortest_path``: routes on the *true* current travel times (length over the
true speed of every edge, incidents included). An upper bound on routing quality, not a
deployable policy: no sensor sees every edge."""

from __future__ import annotations

from ._routing import StaticWeightsPolicy


class OracleShortestPath(StaticWeightsPolicy):
    def weights(self, sim):
        return sim.net.length_m / sim.traffic.speeds(sim.traffic.count())
