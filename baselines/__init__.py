"""Analytic baseline policies of carshare-env (installed as ``carshare_baselines``).

Importing this package registers them in ``carshare_env``'s policy registry:
``aoi_shortest_path`` (the paper's proposal), ``shortest_path`` (the conventional method),
``free_flow_shortest_path`` (PoC 2's ego decision), ``oracle_shortest_path`` (true travel
times; an upper bound), ``random``, and the benchmark's references
``perfect_info_aoi_shortest_path`` (the rule on a twin that sees every edge every tick) and
``aoi_patrol`` (AoI-greedy exploration in slack and idle time), and the partial-information
reference ``informed_aoi_shortest_path`` (the rule on expected travel times from the twin and
the task's published incident config).
"""

from carshare_env.evaluation.policy import register_policy

from .aoi_patrol import AoIPatrol
from .aoi_shortest_path import AoIShortestPath
from .free_flow_shortest_path import FreeFlowShortestPath
from .informed_aoi_shortest_path import InformedAoIShortestPath
from .oracle_shortest_path import OracleShortestPath
from .perfect_info_aoi_shortest_path import PerfectInfoAoIShortestPath
from .random_policy import RandomPolicy
from .shortest_path import ShortestPath

BASELINES = {
    "aoi_shortest_path": AoIShortestPath,
    "shortest_path": ShortestPath,
    "free_flow_shortest_path": FreeFlowShortestPath,
    "oracle_shortest_path": OracleShortestPath,
    "random": RandomPolicy,
    "perfect_info_aoi_shortest_path": PerfectInfoAoIShortestPath,
    "aoi_patrol": AoIPatrol,
    "informed_aoi_shortest_path": InformedAoIShortestPath,
}


def register() -> None:
    for name, factory in BASELINES.items():
        register_policy(name, factory)


register()

__all__ = [
    "AoIPatrol",
    "AoIShortestPath",
    "BASELINES",
    "FreeFlowShortestPath",
    "InformedAoIShortestPath",
    "OracleShortestPath",
    "PerfectInfoAoIShortestPath",
    "RandomPolicy",
    "ShortestPath",
    "register",
]
