"""``perfect_info_aoi_shortest_path``: the paper's rule on a twin that sees every edge every tick.

The same next hop as ``aoi_shortest_path`` (eq. 2 with β = ``routing.beta`` when empty, β = 0
when loaded), but the evaluator runs its episodes with ``sensing.full_information: true``:
the twin observes every edge's density at every tick, so AoI is 0 everywhere and eq. 2 is the
fastest route on current densities in both phases. It is the ceiling that better information
(and so exploration) could reach, the benchmark's normalised score 1. Only the twin changes:
the traffic, demand and fleet draws of a seed are the same as for every other policy (common
random numbers), and the observation's RSU flags still mark the physical RSUs.

Unlike ``oracle_shortest_path`` it routes on what a sensor can see (density, through
Greenshields), not on true speeds: a speed drop on an empty road stays invisible.
"""

from __future__ import annotations

from .aoi_shortest_path import AoIShortestPath


class PerfectInfoAoIShortestPath(AoIShortestPath):
    # applied by the evaluator to this policy's episodes
    # (carshare_env.evaluation.runner.with_policy_overrides)
    env_overrides = {"sensing": {"full_information": True}}
