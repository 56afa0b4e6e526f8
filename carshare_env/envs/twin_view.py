"""A read-only view of what the fleet knows at a decision: the twin, the map, the fleet, the
clock and the task's config, and nothing of the true traffic.

Policies receive ``env`` and could read ``env.sim.traffic`` (true counts and speeds) or
``env.disruptions()`` (the drawn incidents). A policy that must stay on partial information
(the reference ``informed_aoi_shortest_path``) reads :meth:`CarShareParallelEnv.twin_view()
<carshare_env.envs.parallel.CarShareParallelEnv.twin_view>` instead, a :class:`TwinView`:

- the twin: ``k_hat`` (E,) [veh/m per lane] the latest density estimate, ``last_seen_s`` (E,)
  [s] its time ``u'``, ``aoi_s`` (E,) [s] its age ``t - u'``, ``rsu_covered`` (E,) the edges a
  working RSU observes every tick, and :meth:`TwinView.t_dynamic` (Greenshields on ``k_hat``);
- the static map: ``edge_src``, ``edge_dst``, ``length_m``, ``speed_mps``, ``lanes``,
  ``k_max_vpm``, ``t_free_s``, ``reverse_edge`` (-1: none), ``out_ptr`` / ``out_edges`` (the
  edges leaving each node), ``v_min_mps``; :meth:`TwinView.costs_to` and
  :meth:`TwinView.slot_costs` search it under weights the caller gives;
- the fleet's own state: ``cav_edge`` (C,) the edge each CAV drives (as of the env's last
  observation), ``phase``, ``pickup``, ``dropoff``, ``target`` (C,);
- the clock ``t`` [s] and the task's ``config`` (the frozen
  :class:`~carshare_env.config.CarShareConfig`: the generator's public ranges, never what it
  drew); :meth:`TwinView.placement_weights`,
  the generator's demand placement weights, computed from that config and the map.

Every array is a numpy view with ``writeable=False`` on the live data: valid for the
decision it was taken at (take a new view after the next env step). The view holds no handle
to the traffic, the disruptions or the simulator.
"""

from __future__ import annotations

import numpy as np

from carshare_env.config import CarShareConfig
from carshare_env.core.disruptions import demand_edge_usage, demand_nodes
from carshare_env.core.fleet import Fleet
from carshare_env.core.network import RoadNetwork
from carshare_env.core.routing import Router
from carshare_env.core.travel_time import t_dynamic
from carshare_env.core.twin import DigitalTwin


def read_only(a: np.ndarray) -> np.ndarray:
    """A view of ``a`` that cannot be written through."""
    v = np.asarray(a).view()
    v.flags.writeable = False
    return v


class MapView:
    """The static parts of a :class:`TwinView`, built once per env: the map's arrays, its
    searches, the config, and the generator's placement weights (on first use)."""

    def __init__(
        self, cfg: CarShareConfig, net: RoadNetwork, router: Router, v_min_mps: float
    ) -> None:
        self.config = cfg
        self._net, self._router = net, router
        self.v_min_mps = float(v_min_mps)
        self.num_edges, self.num_nodes = int(net.num_edges), int(net.num_nodes)
        for name in (
            "edge_src",
            "edge_dst",
            "length_m",
            "speed_mps",
            "lanes",
            "k_max_vpm",
            "t_free_s",
            "reverse_edge",
            "out_ptr",
            "out_edges",
        ):
            setattr(self, name, read_only(getattr(net, name)))
        self._placement: np.ndarray | None = None

    def placement_weights(self) -> np.ndarray:
        """(E,) the incident generator's weight of each edge as a stretch's first edge, from the
        config and the map only (``disruptions.incidents.placement``: demand, the use on
        free-flow fastest pickup <-> drop-off paths, as :mod:`carshare_env.core.disruptions`
        computes it; uniform: ones)."""
        if self._placement is None:
            cfg, net = self.config, self._net
            if cfg.disruptions.incidents.placement == "demand":
                pick, pw, drop, dw = demand_nodes(cfg, net)
                w = demand_edge_usage(net, pick, pw, drop, dw) + demand_edge_usage(
                    net, drop, dw, pick, pw
                )
            else:
                w = np.ones(net.num_edges)
            self._placement = read_only(w)
        return self._placement

    def costs_to(self, targets: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """(len(targets), N) cost [s] from every node to each target under ``weights`` (E,)."""
        return self._router.costs_to(np.asarray(targets, np.int64), np.asarray(weights, float))

    def slot_costs_at(
        self, edges: np.ndarray, targets: np.ndarray, weights: np.ndarray
    ) -> np.ndarray:
        """(m, S) cost [s] to ``targets`` via each legal exit slot after arriving along
        ``edges`` (the env's action slots; inf where illegal), under ``weights`` (E,)."""
        edges = np.asarray(edges, np.int64)
        cost, _ = self._router.slot_costs_at(
            np.asarray(self.edge_dst)[edges], edges, np.asarray(targets, np.int64), weights
        )
        return cost


class TwinView:
    """What a partial-information policy may read at a decision (see the module docstring)."""

    def __init__(
        self, static: MapView, twin: DigitalTwin, fleet: Fleet, t: float, cav_edge: np.ndarray
    ) -> None:
        self._static = static
        self.config = static.config
        self.t = float(t)
        self.k_hat = read_only(twin.k_hat)
        self.last_seen_s = read_only(twin.u_prime)
        self.aoi_s = read_only(twin.aoi(self.t))
        self.rsu_covered = read_only(twin.rsu_covered)
        self.cav_edge = read_only(cav_edge)
        self.phase = read_only(fleet.phase)
        self.pickup = read_only(fleet.pickup)
        self.dropoff = read_only(fleet.dropoff)
        self.target = read_only(fleet.target())

    def __getattr__(self, name: str):  # the map's arrays and searches
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self._static, name)

    def t_dynamic(self) -> np.ndarray:
        """(E,) [s] Greenshields travel time on ``k_hat`` (eq. 2 with β = 0)."""
        s = self._static
        return t_dynamic(s.length_m, s.speed_mps, self.k_hat, s.k_max_vpm, s.v_min_mps)

    def slot_costs(self, cavs: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """(m, S) cost [s] to each CAV's target via each legal exit slot of its node (the
        env's action slots; inf where illegal), under ``weights`` (E,)."""
        cavs = np.asarray(cavs, np.int64)
        return self._static.slot_costs_at(self.cav_edge[cavs], self.target[cavs], weights)
