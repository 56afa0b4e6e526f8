"""The traffic model, chosen by ``traffic.backend``: ``meso`` (default, numpy queues) or
``micro`` (highway-env IDM vehicles; needs the ``micro`` extra, which
:mod:`~carshare_env.core.micro` imports only when one is built)."""

from __future__ import annotations

from carshare_env.config import TrafficConfig
from carshare_env.core.micro import MicroTraffic
from carshare_env.core.network import RoadNetwork
from carshare_env.core.traffic import Traffic


def make_traffic(cfg: TrafficConfig, net: RoadNetwork, n_cavs: int, compiled: bool = True):
    """The traffic backend named by ``cfg.backend``, with the same public interface;
    ``compiled``: the simulator's engine (the mesoscopic tick in numba, when numba can run)."""
    if cfg.backend == "micro":
        return MicroTraffic(cfg, net, n_cavs)
    return Traffic(cfg, net, n_cavs, compiled=compiled)
