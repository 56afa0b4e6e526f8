"""highway-env pieces of the microscopic backend: the road graph as a highway-env ``Road``,
and IDM/MOBIL vehicles that stay on it.

Imported only when ``traffic.backend: micro`` (this module imports ``highway_env``, from the
``micro`` extra); :mod:`carshare_env.core.micro` drives it.

- One :class:`~highway_env.road.lane.StraightLane` per edge and lane, registered in
  highway-env's ``RoadNetwork`` from node ``str(src)`` to node ``str(dst)`` (intersections are
  its nodes). Lanes run along the edge's direction for the edge's length ``length_m``, to the
  right of the centreline (lane 0 innermost), so the two directions of a street do not overlap.
- :class:`GraphVehicle` is highway-env's ``IDMVehicle`` (IDM longitudinal control, MOBIL lane
  changes, its steering controller and bicycle kinematics) with four changes that keep it on
  the graph and make a step cost O(1) per vehicle: its lane is looked up among its edge's
  lanes only (highway-env searches every lane of the map, which at an intersection may return
  a crossing street's lane); it does not switch lanes at the end of an edge by itself (the
  backend moves it onto the next edge it was given); gaps are measured along the graph,
  through the junction to the rear of the next edge; it never reverses (speed >= 0). Its
  ``act`` and ``steering_control`` are highway-env's with scalar ``min``/``max`` in place of
  ``np.clip`` on floats (most of their cost; same formulas, equal up to the last bits that
  numpy's and libm's trigonometry round differently); IDM ``acceleration``,
  ``desired_gap`` and ``mobil`` are highway-env's own.
- :class:`GraphRoad` finds a vehicle's leader and follower from per-lane lists sorted by
  position, rebuilt once per integration step, instead of scanning every vehicle.
"""

from __future__ import annotations

import math
from bisect import bisect_left

import numpy as np
from highway_env import utils
from highway_env.road.lane import LineType, StraightLane
from highway_env.road.road import Road
from highway_env.road.road import RoadNetwork as HighwayNetwork
from highway_env.vehicle.behavior import IDMVehicle

from carshare_env.core.network import RoadNetwork

LANE_WIDTH_M = 3.5  # [m]
_NONE: list = []


class GraphRoad(Road):
    """highway-env ``Road`` over our road graph; ``vehicles`` are the vehicles being stepped."""

    def __init__(self, net: RoadNetwork, seed: int) -> None:
        network = HighwayNetwork()
        self.lanes: list[list[StraightLane]] = []  # [edge][lane]
        self.keys: list[list[tuple[str, str, int]]] = []  # [edge][lane] highway-env lane index
        a, b = net.node_xy[net.edge_src], net.node_xy[net.edge_dst]
        for e in range(net.num_edges):
            d = b[e] - a[e]
            norm = float(np.hypot(d[0], d[1]))
            d = d / norm if norm > 0 else np.array([1.0, 0.0])
            left = np.array([-d[1], d[0]])
            n = int(net.lanes[e])
            u, v = str(int(net.edge_src[e])), str(int(net.edge_dst[e]))
            row, keys = [], []
            for i in range(n):
                start = a[e] - (i + 0.5) * LANE_WIDTH_M * left
                lines = (
                    LineType.STRIPED if i > 0 else LineType.CONTINUOUS,
                    LineType.STRIPED if i < n - 1 else LineType.CONTINUOUS,
                )
                lane = StraightLane(
                    start,
                    start + d * net.length_m[e],
                    width=LANE_WIDTH_M,
                    line_types=lines,
                    speed_limit=float(net.speed_mps[e]),
                )
                network.add_lane(u, v, lane)
                row.append(lane)
                keys.append((u, v, i))
            self.lanes.append(row)
            self.keys.append(keys)
        super().__init__(network=network, vehicles=[], np_random=np.random.RandomState(seed))
        self.length_m = net.length_m.tolist()  # (E,) [m] python floats: read per vehicle step
        self.n_lanes = [len(r) for r in self.lanes]
        self._lists: dict[
            tuple[int, int], list[GraphVehicle]
        ] = {}  # (edge, lane) -> vehicles, rear first
        self._s: dict[tuple[int, int], list[float]] = {}  # (edge, lane) -> their positions [m]

    # ------------------------------------------------------------------ neighbours
    def index(self) -> None:
        """Sort the stepped vehicles into per-lane lists by position (once per integration step)."""
        groups: dict[tuple[int, int], list[GraphVehicle]] = {}
        for v in self.vehicles:
            groups.setdefault((v.edge, v.lane_no), []).append(v)
        for vs in groups.values():
            if len(vs) > 1:
                vs.sort(key=_s_of)
        self._lists = groups
        self._s = {k: [v.s for v in vs] for k, vs in groups.items()}

    def lane_vehicles(self, edge: int, lane_no: int) -> list[GraphVehicle]:
        """Stepped vehicles on one lane, rear first (as of the last :meth:`index`, plus moves)."""
        return self._lists.get((edge, lane_no), [])

    def moved(self, vehicle: GraphVehicle, old_key: tuple[int, int]) -> None:
        """Keep the lane lists right after a vehicle crossed a junction (positions are re-read at
        the next :meth:`index`; until then only the lists are used)."""
        old = self._lists.get(old_key)
        if old is not None and vehicle in old:
            old.remove(vehicle)
        self._lists.setdefault((vehicle.edge, vehicle.lane_no), []).insert(0, vehicle)

    def edge_vehicles(self, edge: int) -> list[GraphVehicle]:
        return [v for k in range(self.n_lanes[edge]) for v in self.lane_vehicles(edge, k)]

    def neighbour_vehicles(self, vehicle, lane_index=None):
        """Leader and follower of ``vehicle`` on ``lane_index`` (one of its edge's lanes). With no
        leader on the edge, the leader is the rearmost vehicle of the edge it will enter next."""
        lane_no = vehicle.lane_no if lane_index is None else lane_index[2]
        key = (vehicle.edge, lane_no)
        s_list, vs = self._s.get(key, _NONE), self._lists.get(key, _NONE)
        s = vehicle.s
        i = bisect_left(s_list, s)
        n = len(vs)
        j = i
        while j < n and vs[j] is vehicle:
            j += 1
        front = vs[j] if j < n else None
        rear = None
        k = i - 1
        while k >= 0 and vs[k] is vehicle:
            k -= 1
        if k >= 0:
            rear = vs[k]
        if front is None and vehicle.next_edge >= 0:
            nxt = vehicle.next_edge
            ahead = self._lists.get((nxt, min(lane_no, self.n_lanes[nxt] - 1)), _NONE)
            for cand in ahead[:2]:
                if cand is not vehicle:
                    front = cand
                    break
        return front, rear


def _s_of(v: GraphVehicle) -> float:
    return v.s


def _clip(x: float, bound: float) -> float:
    """``x`` clipped to ``[-bound, bound]``."""
    return -bound if x < -bound else bound if x > bound else x


class GraphVehicle(IDMVehicle):
    """highway-env's IDM/MOBIL vehicle, kept on the road graph (see the module docstring).

    ``edge``, ``lane_no`` and ``s`` (distance from the edge's start [m]) say where it is;
    ``next_edge`` is the edge it enters at the end of this one (-1: none yet); ``row`` is its
    row in the backend's vehicle arrays.
    """

    TARGET_SPEED_MPS = 70.0  # [m/s] above every speed limit: the lane's limit is the desired speed

    def __init__(
        self,
        road: GraphRoad,
        row: int,
        edge: int,
        lane_no: int,
        s_m: float,
        speed_mps: float,
        jam_spacing_m: float,
        lane_changes: bool,
    ) -> None:
        lane = road.lanes[edge][lane_no]
        super().__init__(
            None,
            lane.position(s_m, 0.0),
            heading=lane.heading,
            speed=speed_mps,
            target_speed=self.TARGET_SPEED_MPS,
            enable_lane_change=lane_changes,
        )
        self.road = road
        self.row = row
        self.DISTANCE_WANTED = jam_spacing_m  # IDM jam distance (centre to centre): the map's k_max
        self.next_edge = -1
        self.place(edge, lane_no, s_m, speed_mps)

    def place(self, edge: int, lane_no: int, s_m: float, speed_mps: float | None = None) -> None:
        """Put the vehicle on the centre of a lane at ``s_m``, heading along it."""
        lane = self.road.lanes[edge][lane_no]
        self.edge, self.lane_no, self.s = edge, lane_no, float(s_m)
        self.position = lane.position(self.s, 0.0)
        self.heading = lane.heading
        self.lane = lane
        self.lane_index = self.target_lane_index = self.road.keys[edge][lane_no]
        if speed_mps is not None:
            self.speed = float(speed_mps)

    # ------------------------------------------------------------------ highway-env overrides
    def follow_road(self) -> None:
        """Edge changes are made by the backend (to the edge the vehicle was given)."""

    def on_state_update(self) -> None:
        lanes = self.road.lanes[self.edge]
        if len(lanes) == 1:
            k = 0
            s, _ = lanes[0].local_coordinates(self.position)
        else:
            best = None
            for i, lane in enumerate(lanes):
                si, lat = lane.local_coordinates(self.position)
                if best is None or abs(lat) < best:
                    best, k, s = abs(lat), i, si
        self.lane_no, self.s = k, s
        self.lane = lanes[k]
        self.lane_index = self.road.keys[self.edge][k]

    def act(self, action=None) -> None:
        """highway-env's ``IDMVehicle.act`` (MOBIL, steering, IDM on the current and the target
        lane), with scalar ``min``/``max`` in place of ``np.clip`` on floats."""
        if self.crashed:
            return
        if self.enable_lane_change:
            self.change_lane_policy()
        steering = _clip(self.steering_control(self.target_lane_index), self.MAX_STEERING_ANGLE)
        front, rear = self.road.neighbour_vehicles(self, self.lane_index)
        acc = self.acceleration(ego_vehicle=self, front_vehicle=front, rear_vehicle=rear)
        if self.lane_index != self.target_lane_index:
            front, rear = self.road.neighbour_vehicles(self, self.target_lane_index)
            acc = min(
                acc, self.acceleration(ego_vehicle=self, front_vehicle=front, rear_vehicle=rear)
            )
        self.action = {"steering": steering, "acceleration": _clip(acc, self.ACC_MAX)}

    def steering_control(self, target_lane_index) -> float:
        """highway-env's ``ControlledVehicle.steering_control`` with scalar math (same formulas)."""
        lane = self.road.network.get_lane(target_lane_index)
        s, lat = lane.local_coordinates(self.position)
        future_heading = lane.heading_at(s + self.speed * self.TAU_PURSUIT)
        lateral_speed_command = -self.KP_LATERAL * lat
        heading_command = math.asin(_clip(lateral_speed_command / utils.not_zero(self.speed), 1.0))
        heading_ref = future_heading + _clip(heading_command, math.pi / 4)
        heading_rate_command = self.KP_HEADING * utils.wrap_to_pi(heading_ref - self.heading)
        slip_angle = math.asin(
            _clip(self.LENGTH / 2 / utils.not_zero(self.speed) * heading_rate_command, 1.0)
        )
        return float(_clip(math.atan(2 * math.tan(slip_angle)), self.MAX_STEERING_ANGLE))

    def step(self, dt: float) -> None:
        super().step(dt)
        if self.speed < 0.0:
            self.speed = 0.0

    def lane_distance_to(self, other, lane=None) -> float:
        """Gap along the graph: on the same edge ahead, else through the junction onto the next."""
        if other is None:
            return np.nan
        if other.edge == self.edge and other.s >= self.s:
            return other.s - self.s
        return self.road.length_m[self.edge] - self.s + other.s

    def change_lane_policy(self) -> None:
        """highway-env's MOBIL lane-change policy, checking only the vehicles on this edge."""
        if self.lane_index != self.target_lane_index:
            if self.lane_index[:2] == self.target_lane_index[:2]:
                for v in self.road.edge_vehicles(self.edge):
                    if (
                        v is not self
                        and v.lane_index != self.target_lane_index
                        and (v.target_lane_index == self.target_lane_index)
                    ):
                        d = v.s - self.s
                        if 0 < d < self.desired_gap(self, v):
                            self.target_lane_index = self.lane_index
                            break
            return
        if not utils.do_every(self.LANE_CHANGE_DELAY, self.timer):
            return
        self.timer = 0
        for lane_index in self.road.network.side_lanes(self.lane_index):
            if not self.road.network.get_lane(lane_index).is_reachable_from(self.position):
                continue
            if abs(self.speed) < 1:
                continue
            if self.mobil(lane_index):
                self.target_lane_index = lane_index
