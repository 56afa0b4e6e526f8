"""The road network: a directed graph held as fixed-order numpy arrays plus CSR matrices.

networkx is used only to build and load graphs; the simulation loop reads the arrays.

Conventions
-----------
- Nodes are intersections, indexed ``0 … N-1``; ``node_ids[i]`` is the original label.
- Edges are road segments, indexed ``0 … E-1``, with length [m], free speed [m/s], lanes
  and jam density ``k_max`` [veh/m per lane].
- The exits of a node are ordered by compass bearing (0° = north, clockwise), ties by edge
  index. This is the fixed slot order the env's actions use.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Any

import networkx as nx
import numpy as np
import scipy.sparse as sp

from carshare_env.config import ConfigError


class NetworkError(ConfigError):
    """The road graph is malformed (bad length, speed, degree, connectivity, ...)."""


def edge_capacity(k_max_vpm: np.ndarray, length_m: np.ndarray, lanes: np.ndarray) -> np.ndarray:
    """(E,) int64 vehicles an edge holds at jam density, at least one: ``floor(k_max · length ·
    lanes)``, with ``lanes`` the map's or those an incident leaves open (``1e-9`` absorbs the
    rounding of an exact product)."""
    return np.maximum(1, np.floor(k_max_vpm * length_m * lanes + 1e-9)).astype(np.int64)


@dataclass(eq=False)
class RoadNetwork:
    node_ids: list  # (N,) original node labels
    node_xy: np.ndarray  # (N, 2) [m]
    edge_src: np.ndarray  # (E,) int64 node index
    edge_dst: np.ndarray  # (E,) int64 node index
    length_m: np.ndarray  # (E,) [m]
    speed_mps: np.ndarray  # (E,) [m/s] free speed
    lanes: np.ndarray  # (E,) [-] lanes (float, integral)
    k_max_vpm: np.ndarray  # (E,) [veh/m per lane] jam density
    name: str = "network"
    # derived, filled in __post_init__
    bearing_deg: np.ndarray = field(init=False)  # (E,) compass bearing of the edge
    out_ptr: np.ndarray = field(init=False)  # (N+1,) CSR pointer into out_edges
    out_edges: np.ndarray = field(init=False)  # (E,) edges grouped by source, by bearing
    in_ptr: np.ndarray = field(init=False)  # (N+1,)
    in_edges: np.ndarray = field(init=False)  # (E,) edges grouped by destination
    reverse_edge: np.ndarray = field(init=False)  # (E,) index of (dst, src), or -1
    capacity: np.ndarray = field(init=False)  # (E,) int: max vehicles held, >= 1
    t_free_s: np.ndarray = field(init=False)  # (E,) [s] l / v_free
    slot_of_edge: np.ndarray = field(
        init=False
    )  # (E,) position of the edge among its source's exits

    def __post_init__(self) -> None:
        n, e = self.num_nodes, len(self.edge_src)
        self.edge_src = np.asarray(self.edge_src, dtype=np.int64)
        self.edge_dst = np.asarray(self.edge_dst, dtype=np.int64)
        for name in ("length_m", "speed_mps", "lanes", "k_max_vpm"):
            setattr(self, name, np.asarray(getattr(self, name), dtype=np.float64).reshape(e))
        self.node_xy = np.asarray(self.node_xy, dtype=np.float64).reshape(n, 2)
        d = self.node_xy[self.edge_dst] - self.node_xy[self.edge_src]
        self.bearing_deg = np.mod(np.degrees(np.arctan2(d[:, 0], d[:, 1])), 360.0)
        order = np.lexsort((np.arange(e), self.bearing_deg, self.edge_src))
        self.out_edges = order.astype(np.int64)
        self.out_ptr = np.searchsorted(self.edge_src[order], np.arange(n + 1)).astype(np.int64)
        self.slot_of_edge = np.empty(e, dtype=np.int64)
        self.slot_of_edge[order] = np.arange(e) - self.out_ptr[self.edge_src[order]]
        order_in = np.lexsort((np.arange(e), self.edge_dst))
        self.in_edges = order_in.astype(np.int64)
        self.in_ptr = np.searchsorted(self.edge_dst[order_in], np.arange(n + 1)).astype(np.int64)
        key = self.edge_src * n + self.edge_dst
        rkey = self.edge_dst * n + self.edge_src
        sorter = np.argsort(key)
        pos = np.searchsorted(key, rkey, sorter=sorter)
        pos = np.minimum(pos, e - 1)
        found = key[sorter[pos]] == rkey
        self.reverse_edge = np.where(found, sorter[pos], -1).astype(np.int64)
        self.capacity = edge_capacity(self.k_max_vpm, self.length_m, self.lanes)
        self.t_free_s = self.length_m / self.speed_mps
        self._node_index = {label: i for i, label in enumerate(self.node_ids)}
        self._edge_index = {int(k): i for i, k in enumerate(key)}
        self._reverse_csr: sp.csr_matrix | None = None
        self._reverse_perm: np.ndarray | None = None

    # ------------------------------------------------------------------ sizes and lookups
    @property
    def num_nodes(self) -> int:
        return len(self.node_ids)

    @property
    def num_edges(self) -> int:
        return len(self.edge_src)

    def out_degree(self) -> np.ndarray:
        return np.diff(self.out_ptr)

    def exits(self, node: int) -> np.ndarray:
        """Edges leaving ``node`` in slot (bearing) order."""
        return self.out_edges[self.out_ptr[node] : self.out_ptr[node + 1]]

    def node_index(self, label: Any) -> int:
        """Index of a node label (labels from YAML may come as int or str)."""
        for cand in (label, str(label)):
            try:
                if cand in self._node_index:
                    return self._node_index[cand]
            except TypeError:  # unhashable (a list, a dict): no node label
                continue
        if (
            isinstance(label, str)
            and label.lstrip("-").isdigit()
            and int(label) in self._node_index
        ):
            return self._node_index[int(label)]
        sample = ", ".join(map(str, self.node_ids[:8]))
        raise NetworkError(
            f"unknown node '{label}' in network '{self.name}' (nodes: {sample}, ...)"
        )

    def edge_index(self, u: Any, v: Any) -> int:
        """Index of the edge from node label ``u`` to node label ``v``."""
        iu, iv = self.node_index(u), self.node_index(v)
        idx = self._edge_index.get(iu * self.num_nodes + iv)
        if idx is None:
            raise NetworkError(f"no edge from '{u}' to '{v}' in network '{self.name}'")
        return idx

    def edge_label(self, e: int) -> tuple:
        return (self.node_ids[self.edge_src[e]], self.node_ids[self.edge_dst[e]])

    # ------------------------------------------------------------------ routing matrices
    def reverse_csr(self) -> tuple[sp.csr_matrix, np.ndarray]:
        """CSR matrix of the reversed graph (row = edge head) and the edge order of its data.

        Write edge weights as ``csr.data[:] = weights[perm]``; a Dijkstra from node ``g`` on it
        gives every node's cost *to* ``g``.
        """
        if self._reverse_csr is None:
            n = self.num_nodes
            order = np.lexsort((self.edge_src, self.edge_dst))
            indptr = np.searchsorted(self.edge_dst[order], np.arange(n + 1))
            csr = sp.csr_matrix(
                (
                    self.t_free_s[order].copy(),
                    self.edge_src[order].astype(np.int32),
                    indptr.astype(np.int32),
                ),
                shape=(n, n),
            )
            self._reverse_csr, self._reverse_perm = csr, order
        return self._reverse_csr, self._reverse_perm

    def segment_distance(self, xy: np.ndarray, edges: np.ndarray | None = None) -> np.ndarray:
        """Distance [m] from points ``xy`` (P, 2) to edge segments (P, C) or (P, E)."""
        edges = np.arange(self.num_edges) if edges is None else edges
        a = self.node_xy[self.edge_src[edges]]
        b = self.node_xy[self.edge_dst[edges]]
        ab = b - a
        pts = xy[:, None, :] if edges.ndim == 1 else xy[:, None, :]
        ap = pts - a
        denom = np.maximum((ab * ab).sum(-1), 1e-12)
        t = np.clip((ap * ab).sum(-1) / denom, 0.0, 1.0)
        closest = a + t[..., None] * ab
        return np.sqrt(((pts - closest) ** 2).sum(-1))

    def to_networkx(self, weight: np.ndarray | None = None) -> nx.DiGraph:
        """A networkx DiGraph with the same labels (for checks and plotting, not the step loop)."""
        g = nx.DiGraph(name=self.name)
        for i, label in enumerate(self.node_ids):
            g.add_node(label, x=float(self.node_xy[i, 0]), y=float(self.node_xy[i, 1]))
        w = self.t_free_s if weight is None else weight
        for e in range(self.num_edges):
            u, v = self.edge_label(e)
            g.add_edge(
                u,
                v,
                length=float(self.length_m[e]),
                speed_mps=float(self.speed_mps[e]),
                lanes=int(self.lanes[e]),
                k_max_vpm=float(self.k_max_vpm[e]),
                weight=float(w[e]),
                index=e,
            )
        return g


# ---------------------------------------------------------------------- from networkx


def from_networkx(
    graph: nx.Graph,
    *,
    k_max_vpm: float = 0.15,
    default_lanes: int = 1,
    default_speed_mps: float = 13.9,
    disconnected: str = "largest_scc",
    max_out_degree: int | None = None,
    name: str | None = None,
) -> RoadNetwork:
    """Build a :class:`RoadNetwork` from a networkx (Multi)DiGraph.

    Nodes need ``x``, ``y`` [m]. Edges need ``length`` [m]; optional ``speed_mps`` (or
    ``speed_kph``), ``lanes``, ``k_max_vpm``. Of parallel edges the shortest is kept; an
    undirected graph becomes two-way.
    """
    name = name or str(graph.graph.get("name") or "network")
    if graph.number_of_nodes() == 0:
        raise NetworkError(f"network '{name}' has no nodes")
    g = graph if graph.is_directed() else graph.to_directed()
    for node, data in g.nodes(data=True):
        for key in ("x", "y"):
            if key not in data:
                raise NetworkError(f"node '{node}' has no '{key}' coordinate")
            try:
                val = float(data[key])
            except (TypeError, ValueError):
                raise NetworkError(
                    f"node '{node}' has a non-numeric '{key}': {data[key]!r}"
                ) from None
            if not math.isfinite(val):
                raise NetworkError(f"node '{node}' has a non-finite '{key}': {data[key]!r}")

    best: dict[tuple, dict] = {}
    self_loops = 0
    unreadable: dict[
        str, list
    ] = {}  # attribute -> (u, v, value, what was used instead) of messy edges
    for u, v, data in g.edges(data=True):
        if u == v:
            self_loops += 1
            continue
        attrs = _edge_attrs(u, v, data, default_lanes, default_speed_mps, k_max_vpm, unreadable)
        if (u, v) not in best or attrs["length"] < best[(u, v)]["length"]:
            best[(u, v)] = attrs
    for attr, cases in unreadable.items():
        u, v, value, used = cases[0]
        more = f" (and {len(cases) - 1} more edge(s))" if len(cases) > 1 else ""
        warnings.warn(
            f"network '{name}': edge ({u!r}, {v!r}) has an unusable '{attr}' {value!r}{more};"
            f" {used}",
            UserWarning,
            stacklevel=2,
        )
    if self_loops:
        warnings.warn(f"network '{name}': dropped {self_loops} self-loop edge(s)", stacklevel=2)
    if not best:
        raise NetworkError(f"network '{name}' has no edges")

    dg = nx.DiGraph()
    dg.add_nodes_from(g.nodes(data=True))
    dg.add_edges_from((u, v, a) for (u, v), a in best.items())
    if not nx.is_strongly_connected(dg):
        comps = sorted(nx.strongly_connected_components(dg), key=len, reverse=True)
        if disconnected == "error":
            raise NetworkError(
                f"network '{name}' is not strongly connected: {len(comps)} components, the largest"
                f" has {len(comps[0])} of {dg.number_of_nodes()} nodes (set network.disconnected:"
                " largest_scc)"
            )
        warnings.warn(
            f"network '{name}' is not strongly connected; keeping its largest strongly connected"
            f" component ({len(comps[0])} of {dg.number_of_nodes()} nodes)",
            stacklevel=2,
        )
        dg = dg.subgraph(comps[0]).copy()
        if dg.number_of_edges() == 0:
            raise NetworkError(
                f"network '{name}': the largest strongly connected component has no edges"
            )

    labels = list(dg.nodes())
    index = {label: i for i, label in enumerate(labels)}
    if max_out_degree is not None:
        for label in labels:
            deg = dg.out_degree(label)
            if deg > max_out_degree:
                raise NetworkError(
                    f"node '{label}' of network '{name}' has {deg} exits, more than max_slots ="
                    f" {max_out_degree}; raise env.max_slots to at least {deg}"
                )
    edges = list(dg.edges(data=True))
    return RoadNetwork(
        node_ids=labels,
        node_xy=np.array([[float(dg.nodes[n]["x"]), float(dg.nodes[n]["y"])] for n in labels]),
        edge_src=np.array([index[u] for u, _, _ in edges], dtype=np.int64),
        edge_dst=np.array([index[v] for _, v, _ in edges], dtype=np.int64),
        length_m=np.array([a["length"] for _, _, a in edges]),
        speed_mps=np.array([a["speed_mps"] for _, _, a in edges]),
        lanes=np.array([a["lanes"] for _, _, a in edges]),
        k_max_vpm=np.array([a["k_max_vpm"] for _, _, a in edges]),
        name=name,
    )


def _first_number(value: Any) -> float | None:
    """Parse OSM-style values: 3, '3', '3.5', "['2', '3']", '30 mph', '50;60'."""
    if value is None:
        return None
    if isinstance(value, (list, tuple)):
        nums = [x for x in (_first_number(v) for v in value) if x is not None]
        return min(nums) if nums else None
    if isinstance(value, (int, float, np.number)):
        return float(value)
    text = str(value).strip().strip("[]")
    nums = []
    for part in text.replace(";", ",").replace("|", ",").split(","):
        part = part.strip().strip("'\"").lower()
        factor = 1.609344 if part.endswith("mph") else 1.0
        part = part.replace("mph", "").replace("km/h", "").replace("kph", "").strip()
        try:
            nums.append(float(part) * factor)
        except ValueError:
            continue
    return min(nums) if nums else None


def _given(value: Any) -> bool:
    """An attribute is there (not missing, not an empty string or list)."""
    return value is not None and str(value).strip().strip("[]").strip() != ""


def _edge_attrs(
    u,
    v,
    data: dict,
    default_lanes: int,
    default_speed: float,
    k_max: float,
    unreadable: dict[str, list] | None = None,
) -> dict:
    """One edge's attributes. Missing speeds, lanes and jam densities take the defaults;
    present but unusable ones (``speed_kph="fast"``, ``lanes="many"``, ``lanes="0"``) do too,
    and are listed in ``unreadable`` (attribute -> edges) for one warning per attribute."""
    bad = unreadable if unreadable is not None else {}
    length = _first_number(data.get("length"))
    if length is None:
        raise NetworkError(f"edge ({u!r}, {v!r}) has no numeric 'length'")
    if not math.isfinite(length) or length <= 0:
        raise NetworkError(f"edge ({u!r}, {v!r}) has length {length}; lengths must be > 0 [m]")
    speed = None
    for attr, scale in (("speed_mps", 1.0), ("speed_kph", 1 / 3.6), ("maxspeed", 1 / 3.6)):
        raw = data.get(attr)
        if not _given(raw):
            continue
        num = _first_number(raw)
        if num is None:
            bad.setdefault(attr, []).append(
                (u, v, raw, "the next speed attribute or the default speed is used")
            )
            continue
        speed = num * scale
        break
    speed = default_speed if speed is None else speed
    if not math.isfinite(speed) or speed <= 0:
        raise NetworkError(f"edge ({u!r}, {v!r}) has speed {speed} m/s; speeds must be > 0")
    raw = data.get("lanes")
    lanes = _first_number(raw)
    if lanes is None or not math.isfinite(lanes) or round(lanes) < 1:
        if _given(raw):
            bad.setdefault("lanes", []).append(
                (u, v, raw, f"network.default_lanes ({default_lanes}) is used")
            )
        lanes = float(default_lanes)
    else:
        lanes = float(round(lanes))
    raw = data.get("k_max_vpm")
    kmax = _first_number(raw)
    if kmax is None and _given(raw):
        bad.setdefault("k_max_vpm", []).append((u, v, raw, f"network.k_max_vpm ({k_max}) is used"))
    kmax = k_max if kmax is None else kmax
    if not math.isfinite(kmax) or kmax <= 0:
        raise NetworkError(f"edge ({u!r}, {v!r}) has k_max_vpm {kmax}; it must be > 0")
    return {
        "length": float(length),
        "speed_mps": float(speed),
        "lanes": lanes,
        "k_max_vpm": float(kmax),
    }


# ---------------------------------------------------------------------- generators


def grid_graph(
    rows: int, cols: int, block_m: float, lanes: int, speed_mps: float, two_way: bool
) -> nx.DiGraph:
    """A Manhattan grid; one-way streets alternate direction by row and by column."""
    g = nx.DiGraph(name=f"grid_{rows}x{cols}")
    for r in range(rows):
        for c in range(cols):
            g.add_node(r * cols + c, x=c * block_m, y=r * block_m)
    attrs = {"length": block_m, "speed_mps": speed_mps, "lanes": lanes}
    for r in range(rows):
        for c in range(cols):
            a = r * cols + c
            if c + 1 < cols:
                b = a + 1
                if two_way or r % 2 == 0:
                    g.add_edge(a, b, **attrs)
                if two_way or r % 2 == 1:
                    g.add_edge(b, a, **attrs)
            if r + 1 < rows:
                b = a + cols
                if two_way or c % 2 == 0:
                    g.add_edge(a, b, **attrs)
                if two_way or c % 2 == 1:
                    g.add_edge(b, a, **attrs)
    if not two_way:
        # alternating one-way streets leave the outer ring broken at some corners; close it
        ring = (
            [(0, c) for c in range(cols)]
            + [(r, cols - 1) for r in range(1, rows)]
            + [(rows - 1, c) for c in range(cols - 2, -1, -1)]
            + [(r, 0) for r in range(rows - 2, 0, -1)]
        )
        for (r1, c1), (r2, c2) in zip(ring, ring[1:] + ring[:1]):
            a, b = r1 * cols + c1, r2 * cols + c2
            if not g.has_edge(a, b):
                g.add_edge(a, b, **attrs)
    return g


# The campus: a pickup area (west, 3x3 blocks) and a drop-off area (east, 3x3 blocks)
# joined by a straight 2-lane main road and a winding 1-lane northern alternative (on
# average 1.34x longer between the pickup and drop-off node sets). The
# middle of the main road (M1-M4) is more than 150 m (the default sensing radius) from
# every edge of the alternative and from both campus gates (W12, E10), so only a CAV that
# drives on it sees it.
_CAMPUS_NODES: dict[str, tuple[float, float]] = {
    # west campus (pickup area)
    "W00": (-200, -100),
    "W01": (-100, -100),
    "W02": (0, -100),
    "W10": (-200, 0),
    "W11": (-100, 0),
    "W12": (0, 0),
    "W20": (-200, 100),
    "W21": (-100, 100),
    "W22": (0, 100),
    # main road
    "M1": (160, 0),
    "M2": (300, -10),
    "M3": (440, 0),
    "M4": (580, 10),
    # east campus (drop-off area)
    "E00": (740, -100),
    "E01": (840, -100),
    "E02": (940, -100),
    "E10": (740, 0),
    "E11": (840, 0),
    "E12": (940, 0),
    "E20": (740, 100),
    "E21": (840, 100),
    "E22": (940, 100),
    # northern alternative
    "N1": (60, 310),
    "N2": (220, 380),
    "N3": (440, 390),
    "N4": (640, 320),
    # side streets: a car park south of the main road (a dead end), the library north
    "P1": (300, -150),
    "L1": (340, 490),
}
_CAMPUS_STREETS: list[tuple[list[str], int, float]] = [
    # (chain of nodes, lanes, free speed [m/s]); every street is two-way
    (["W12", "M1", "M2", "M3", "M4", "E10"], 2, 13.9),
    (["W22", "N1", "N2", "N3", "N4", "E20"], 1, 13.9),
    (["M2", "P1"], 1, 5.6),
    (["N2", "L1", "N3"], 1, 8.3),
    (["W00", "W01", "W02"], 1, 8.3),
    (["W10", "W11", "W12"], 1, 8.3),
    (["W20", "W21", "W22"], 1, 8.3),
    (["W00", "W10", "W20"], 1, 8.3),
    (["W01", "W11", "W21"], 1, 8.3),
    (["W02", "W12", "W22"], 1, 8.3),
    (["E00", "E01", "E02"], 1, 8.3),
    (["E10", "E11", "E12"], 1, 8.3),
    (["E20", "E21", "E22"], 1, 8.3),
    (["E00", "E10", "E20"], 1, 8.3),
    (["E01", "E11", "E21"], 1, 8.3),
    (["E02", "E12", "E22"], 1, 8.3),
]
CAMPUS_PICKUP_NODES = ("W00", "W01", "W10", "W11", "W20", "W21")
CAMPUS_DROPOFF_NODES = ("E01", "E02", "E11", "E12", "E21", "E22")
CAMPUS_MAIN_MIDDLE = (("M1", "M2"), ("M2", "M3"), ("M3", "M4"))


def campus_graph() -> nx.DiGraph:
    """The hand-made campus network (30 intersections, irregular)."""
    g = nx.DiGraph(name="campus")
    for label, (x, y) in _CAMPUS_NODES.items():
        g.add_node(label, x=float(x), y=float(y))
    for chain, lanes, speed in _CAMPUS_STREETS:
        for a, b in zip(chain, chain[1:]):
            (xa, ya), (xb, yb) = _CAMPUS_NODES[a], _CAMPUS_NODES[b]
            length = math.hypot(xb - xa, yb - ya)
            for u, v in ((a, b), (b, a)):
                g.add_edge(u, v, length=length, speed_mps=speed, lanes=lanes)
    return g


def planar_graph(
    n_nodes: int, area_m: float, max_degree: int, lanes: int, speed_mps: float, map_seed: int
) -> nx.DiGraph:
    """A random planar city: a Delaunay triangulation of random points, thinned to
    ``max_degree`` streets per intersection by removing the longest streets that keep it
    connected."""
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(map_seed)
    # jittered grid points: a city-like spread without near-duplicate points
    side = int(math.ceil(math.sqrt(n_nodes)))
    cells = rng.permutation(side * side)[:n_nodes]
    cell = area_m / side
    xy = np.stack(
        [
            (cells % side + rng.uniform(0.2, 0.8, n_nodes)) * cell,
            (cells // side + rng.uniform(0.2, 0.8, n_nodes)) * cell,
        ],
        axis=1,
    )
    tri = Delaunay(xy)
    und = nx.Graph()
    und.add_nodes_from(range(n_nodes))
    for simplex in tri.simplices:
        for i in range(3):
            a, b = int(simplex[i]), int(simplex[(i + 1) % 3])
            und.add_edge(a, b, length=float(np.hypot(*(xy[a] - xy[b]))))
    # drop very long hull edges first, then thin high-degree intersections
    for a, b, d in sorted(und.edges(data=True), key=lambda t: -t[2]["length"]):
        if und.degree(a) > max_degree or und.degree(b) > max_degree or d["length"] > 2.5 * cell:
            und.remove_edge(a, b)
            if not nx.has_path(und, a, b):
                und.add_edge(a, b, **d)
    g = nx.DiGraph(name=f"planar_{n_nodes}")
    for i in range(n_nodes):
        g.add_node(i, x=float(xy[i, 0]), y=float(xy[i, 1]))
    for a, b, d in und.edges(data=True):
        for u, v in ((a, b), (b, a)):
            g.add_edge(u, v, length=d["length"], speed_mps=speed_mps, lanes=lanes)
    return g
