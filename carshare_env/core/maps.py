"""The road network a config names: the campus, a grid, a planar city, or a GraphML file.

The builders live in :mod:`~carshare_env.core.network` and :mod:`~carshare_env.core.graphml`;
this module only dispatches on ``network.source``.
"""

from __future__ import annotations

from carshare_env.config import NetworkConfig
from carshare_env.core.graphml import load_graphml
from carshare_env.core.network import (
    NetworkError,
    RoadNetwork,
    campus_graph,
    from_networkx,
    grid_graph,
    planar_graph,
)


def build_network(cfg: NetworkConfig, max_out_degree: int | None = 6) -> RoadNetwork:
    """Build the network a config names; ``max_out_degree`` is the env's ``max_slots``."""
    common = dict(
        k_max_vpm=cfg.k_max_vpm,
        default_lanes=cfg.default_lanes,
        default_speed_mps=cfg.default_speed_mps,
        disconnected=cfg.disconnected,
        max_out_degree=max_out_degree,
    )
    if cfg.source == "campus":
        return from_networkx(campus_graph(), name="campus", **common)
    if cfg.source == "grid":
        gc = cfg.grid
        g = grid_graph(gc.rows, gc.cols, gc.block_m, gc.lanes, gc.speed_mps, gc.two_way)
        return from_networkx(g, name=g.graph["name"], **common)
    if cfg.source == "planar":
        pc = cfg.planar
        g = planar_graph(pc.n_nodes, pc.area_m, pc.max_degree, pc.lanes, pc.speed_mps, pc.map_seed)
        return from_networkx(g, name=g.graph["name"], **common)
    if cfg.source == "graphml":
        if not cfg.graphml_path:
            raise NetworkError("network.graphml_path is required when network.source is 'graphml'")
        return load_graphml(cfg.graphml_path, **common)
    raise NetworkError(
        f"unknown network.source '{cfg.source}'"
    )  # pragma: no cover - config rejects it
