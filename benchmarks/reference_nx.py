"""A straightforward per-vehicle networkx implementation of the same model, for comparison only
(issue 7, P6). Not used by the package; no speed tricks on purpose.

The road graph is a ``networkx.DiGraph`` with edge attributes; every vehicle is a Python
object; every tick loops over vehicles and edges in Python:

- density per edge by counting vehicles, Greenshields speed per edge (incident factors);
- vehicles advance ``v · dt``; at the end of its edge a background vehicle draws its next
  edge among the non-full exits by turn weight (no U-turn but at dead ends); entries are
  admitted in random order while the target edge has room (spillback); vehicles stuck past
  ``max_wait_s`` are teleported to a random edge with room;
- RSUs observe their edges every tick; a CAV observes every edge whose segment is within
  ``cav_radius_m`` of its position (tested against every edge); the twin keeps ``k_hat``
  and the last update time per edge;
- CAVs drive repeated tasks; at each node the empty CAV takes the next hop of
  ``networkx.dijkstra_path`` under the AoI-weighted travel time (eq. 2, weights rewritten
  on the graph's attributes), the loaded one under β = 0.

Scenario parameters come from the package's config (same network, volume, incidents, RSUs).
"""

from __future__ import annotations

import math
import random
import time

import networkx as nx

from carshare_env.config import load_config
from carshare_env.core.maps import build_network


class Vehicle:
    def __init__(self, edge, pos, cav=False):
        self.edge, self.pos, self.wait, self.cav = edge, pos, 0.0, cav
        self.next_edge = None
        self.phase, self.pickup, self.dropoff, self.dwell_until = "to_pickup", None, None, 0.0


class ReferenceSim:
    def __init__(self, scenario: str = "grid_small", seed: int = 0) -> None:
        cfg = load_config(scenario)
        self.cfg = cfg
        net = build_network(cfg.network, cfg.env.max_slots)
        self.rng = random.Random(seed)
        self.g = g = nx.DiGraph()
        for e in range(net.num_edges):
            u, v = int(net.edge_src[e]), int(net.edge_dst[e])
            g.add_edge(
                u,
                v,
                length=float(net.length_m[e]),
                v_free=float(net.speed_mps[e]),
                lanes=float(net.lanes[e]),
                k_max=float(net.k_max_vpm[e]),
                k_hat=0.0,
                u_prime=0.0,
                bearing=float(net.bearing_deg[e]),
            )
        self.xy = {
            i: (float(net.node_xy[i, 0]), float(net.node_xy[i, 1])) for i in range(net.num_nodes)
        }
        self.dt = cfg.traffic.dt_s
        self.t = 0.0
        for _, d in self.edges():
            d["capacity"] = max(1, math.floor(d["k_max"] * d["length"] * d["lanes"] + 1e-9))
        self.rsu_edges = set()
        for rsu in cfg.sensing.rsus:
            if rsu.range_m is not None and rsu.node is not None:
                p = self.xy[net.node_index(rsu.node)]
                self.rsu_edges |= {
                    uv for uv, _ in self.edges() if self.seg_dist(p, uv) <= rsu.range_m
                }
        tw = cfg.traffic.turn_weights
        self.turn_w = {"straight": tw.straight, "left": tw.left, "right": tw.right}
        edges = [uv for uv, _ in self.edges()]
        self.vehicles = [
            Vehicle(self.rng.choice(edges), 0.0) for _ in range(cfg.traffic.n_vehicles)
        ]
        pick = (
            [net.node_index(x) for x in cfg.demand.pickup_nodes]
            if cfg.demand.pickup_nodes
            else list(g.nodes)
        )
        drop = (
            [net.node_index(x) for x in cfg.demand.dropoff_nodes]
            if cfg.demand.dropoff_nodes
            else list(g.nodes)
        )
        self.pickups, self.dropoffs = pick, drop
        self.cavs = []
        for _ in range(cfg.fleet.n_cavs):
            cav = Vehicle(self.rng.choice(edges), 0.0, cav=True)
            cav.pos = g.edges[cav.edge]["length"]
            self.new_task(cav)
            self.cavs.append(cav)
        self.tasks = 0

    def edges(self):
        return (((u, v), d) for u, v, d in self.g.edges(data=True))

    def seg_dist(self, p, uv):
        (ax, ay), (bx, by) = self.xy[uv[0]], self.xy[uv[1]]
        abx, aby = bx - ax, by - ay
        t = max(
            0.0,
            min(1.0, ((p[0] - ax) * abx + (p[1] - ay) * aby) / max(abx * abx + aby * aby, 1e-12)),
        )
        return math.hypot(p[0] - ax - t * abx, p[1] - ay - t * aby)

    def new_task(self, cav):
        node = cav.edge[1]
        cav.pickup = self.rng.choice([n for n in self.pickups if n != node] or self.pickups)
        cav.dropoff = self.rng.choice(
            [n for n in self.dropoffs if n != cav.pickup] or self.dropoffs
        )
        cav.phase = "to_pickup"

    def factors(self, uv):
        sf, cf = 1.0, 1.0
        for inc in self.cfg.traffic.incidents:
            if inc.start_s <= self.t < inc.end_s and [str(uv[0]), str(uv[1])] in [
                [str(a), str(b)] for a, b in inc.edges
            ]:
                sf, cf = sf * inc.speed_factor, cf * inc.capacity_factor
        return sf, cf

    def turn_class(self, e_in, e_out):
        delta = (
            self.g.edges[e_out]["bearing"] - self.g.edges[e_in]["bearing"] + 180.0
        ) % 360.0 - 180.0
        if abs(delta) > 135.0:
            return "uturn"
        if 45.0 <= delta <= 135.0:
            return "right"
        if -135.0 <= delta <= -45.0:
            return "left"
        return "straight"

    def route(self, cav, beta):
        target = cav.pickup if cav.phase == "to_pickup" else cav.dropoff
        for _, d in self.edges():  # eq. 2 on the twin, written into the graph's attributes
            v_f = d["v_free"]
            speed = max(min(self.cfg.traffic.v_min_mps, v_f), v_f * (1.0 - d["k_hat"] / d["k_max"]))
            t_free, t_dyn = d["length"] / v_f, d["length"] / speed
            d["w"] = (t_dyn - t_free) * math.exp(-beta * (self.t - d["u_prime"])) + t_free
        here = cav.edge[1]
        best, best_cost = None, math.inf
        for nxt in self.g.successors(here):
            if nxt == cav.edge[0] and self.g.out_degree(here) > 1:
                continue  # no U-turn
            try:
                c = self.g.edges[here, nxt]["w"] + nx.dijkstra_path_length(
                    self.g, nxt, target, weight="w"
                )
            except nx.NetworkXNoPath:
                continue
            if c < best_cost:
                best, best_cost = (here, nxt), c
        return best

    def tick(self):
        g, dt = self.g, self.dt
        everyone = self.cavs + self.vehicles
        counts = {uv: 0 for uv, _ in self.edges()}
        for veh in everyone:
            counts[veh.edge] += 1
        speed = {}
        for uv, d in self.edges():
            sf, cf = self.factors(uv)
            v_f = d["v_free"] * sf
            k = counts[uv] / (d["length"] * d["lanes"] * cf)
            speed[uv] = max(min(self.cfg.traffic.v_min_mps, v_f), v_f * (1.0 - k / d["k_max"]))
        at_end = []
        for veh in everyone:
            if veh.cav and veh.phase == "dwell":
                continue
            length = g.edges[veh.edge]["length"]
            veh.pos = min(veh.pos + speed[veh.edge] * dt, length)
            if veh.pos >= length:
                at_end.append(veh)
        wants = []
        for veh in at_end:
            if veh.cav:
                if veh.next_edge is not None:
                    wants.append((veh, veh.next_edge))
                continue
            u, v = veh.edge
            exits = [(v, w) for w in g.successors(v)]
            legal = [e for e in exits if e[1] != u] or exits
            weights = [
                self.turn_w[self.turn_class(veh.edge, e)]
                if counts[e] < g.edges[e]["capacity"]
                else 0.0
                for e in legal
            ]
            if sum(weights) > 0:
                wants.append((veh, self.rng.choices(legal, weights)[0]))
        self.rng.shuffle(wants)
        taken = {}
        moved = set()
        for veh, e in wants:
            if counts[e] + taken.get(e, 0) < g.edges[e]["capacity"]:
                taken[e] = taken.get(e, 0) + 1
                veh.edge, veh.pos, veh.wait = e, 0.0, 0.0
                if veh.cav:
                    veh.next_edge = None
                moved.add(id(veh))
        for veh in at_end:
            if id(veh) not in moved:
                veh.wait += dt
                if veh.wait > self.cfg.traffic.max_wait_s and not veh.cav:
                    free = [uv for uv, d in self.edges() if counts[uv] < d["capacity"]]
                    veh.edge, veh.pos, veh.wait = self.rng.choice(free), 0.0, 0.0
        self.t += dt
        # sensing: RSU edges, and every edge near each CAV
        seen = set(self.rsu_edges)
        for cav in self.cavs:
            (ax, ay), (bx, by) = self.xy[cav.edge[0]], self.xy[cav.edge[1]]
            f = cav.pos / g.edges[cav.edge]["length"]
            p = (ax + f * (bx - ax), ay + f * (by - ay))
            seen.add(cav.edge)
            seen |= {
                uv
                for uv, _ in self.edges()
                if self.seg_dist(p, uv) <= self.cfg.sensing.cav_radius_m
            }
        for uv in seen:
            d = g.edges[uv]
            d["k_hat"], d["u_prime"] = counts[uv] / (d["length"] * d["lanes"]), self.t
        # CAVs at nodes: tasks and routes
        for cav in self.cavs:
            if cav.pos < g.edges[cav.edge]["length"] or cav.next_edge is not None:
                continue
            node = cav.edge[1]
            if cav.phase == "to_pickup" and node == cav.pickup:
                cav.phase, cav.dwell_until = "dwell", self.t + self.cfg.fleet.dwell_s
            elif cav.phase == "dwell" and self.t >= cav.dwell_until:
                cav.phase = "to_dropoff"
            elif cav.phase == "to_dropoff" and node == cav.dropoff:
                self.tasks += 1
                self.new_task(cav)
            if cav.phase in ("to_pickup", "to_dropoff"):
                cav.next_edge = self.route(
                    cav, self.cfg.routing.beta if cav.phase == "to_pickup" else 0.0
                )

    def run(self, sim_s: float) -> float:
        """Simulate ``sim_s`` seconds; returns the wall time [s]."""
        t0 = time.perf_counter()
        end = self.t + sim_s
        while self.t < end - 1e-9:
            self.tick()
        return time.perf_counter() - t0


if __name__ == "__main__":
    sim = ReferenceSim("grid_small")
    wall = sim.run(60.0)
    print(f"reference (networkx, per vehicle): {60.0 / wall:.1f} sim s / wall s, {sim.tasks} tasks")
