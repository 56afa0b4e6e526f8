"""Load a road network from a GraphML file in OSMnx conventions, offline, with networkx only.

Conventions (those of ``osmnx.save_graphml``; every value is stored as a string)
--------------------------------------------------------------------------------
- Nodes carry ``x``, ``y``. In a projected CRS (e.g. UTM) they are metres and used as-is.
  In lon/lat degrees -- graph attribute ``crs`` is EPSG:4326 / WGS84 / ``+proj=longlat``, or
  there is no ``crs`` and the coordinates look like a small lon/lat box -- they are projected
  to metres with a local equirectangular projection around the mean lon/lat (a warning says
  so). A ``crs`` that looks geographic but is not one of those is rejected.
- Edges carry ``length`` [m], ``speed_kph`` or ``maxspeed`` (``'30 mph'``, ``"['30', '50']"``,
  ``'50;60'``) and ``lanes`` (``"['2', '3']"``); they are parsed and checked by
  :func:`~carshare_env.core.network.from_networkx`, which also keeps the shortest of
  parallel edges. Missing speeds and lanes take the defaults.
- The network is named after the file stem.
"""

from __future__ import annotations

import math
import re
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import networkx as nx
import numpy as np

from carshare_env.core.network import NetworkError, RoadNetwork, _first_number, from_networkx

EARTH_RADIUS_M = 6371008.8  # mean Earth radius (IUGG)
_MAX_EXTENT_DEG = 5.0  # without a crs, lon/lat coordinates must span less than this

_PROJECTED = re.compile(r"\+proj=(?!(longlat|latlong|lonlat|latlon)\b)|projcs|projcrs|\butm\b")
_LONLAT = re.compile(
    r"epsg[:/0]*4326\b|crs84|wgs[ _-]?(19)?84|\+proj=(longlat|latlong|lonlat|latlon)\b"
)
_GEOGRAPHIC = re.compile(r"geogcs|geogcrs|geodcrs|\+proj=geocent")


def load_graphml(
    path: str | Path,
    *,
    k_max_vpm: float = 0.15,
    default_lanes: int = 1,
    default_speed_mps: float = 13.9,
    disconnected: str = "largest_scc",
    max_out_degree: int | None = None,
) -> RoadNetwork:
    """Load an OSMnx-style GraphML file as a :class:`RoadNetwork` (raises :class:`NetworkError`)."""
    path = Path(path)
    if not path.is_file():
        raise NetworkError(f"graphml file '{path}' does not exist")
    try:
        graph = nx.read_graphml(path)
    except (ET.ParseError, nx.NetworkXError, OSError, ValueError, KeyError, TypeError) as exc:
        raise NetworkError(f"'{path}' is not a valid GraphML file: {exc}") from None
    xy = _coordinates(graph)  # None if a node lacks numeric x/y: from_networkx names it
    if xy is not None and _is_lonlat(graph, xy, path):
        _project(graph, xy, path)
    return from_networkx(
        graph,
        k_max_vpm=k_max_vpm,
        default_lanes=default_lanes,
        default_speed_mps=default_speed_mps,
        disconnected=disconnected,
        max_out_degree=max_out_degree,
        name=path.stem,
    )


def _coordinates(graph: nx.Graph) -> dict | None:
    try:
        xy = {n: (float(d["x"]), float(d["y"])) for n, d in graph.nodes(data=True)}
    except (KeyError, TypeError, ValueError):
        return None
    ok = xy and all(math.isfinite(x) and math.isfinite(y) for x, y in xy.values())
    return xy if ok else None


def _is_lonlat(graph: nx.Graph, xy: dict, path: Path) -> bool:
    crs = str(graph.graph.get("crs") or "").strip()
    c = crs.lower()
    if c and _PROJECTED.search(c):
        return False
    if c and _LONLAT.search(c):
        for node, (x, y) in xy.items():
            if not (-180.0 <= x <= 180.0 and -90.0 <= y <= 90.0):
                raise NetworkError(
                    f"'{path}': crs '{crs}' is lon/lat, but node '{node}' is at ({x}, {y}), outside"
                    " [-180, 180] x [-90, 90]"
                )
        return True
    looks = _looks_lonlat(graph, xy)
    if c and (looks or _GEOGRAPHIC.search(c)):
        raise NetworkError(
            f"'{path}': crs '{crs}' looks geographic, but only lon/lat in WGS84 (EPSG:4326) can be"
            " projected here; save the graph in EPSG:4326 or project it to metres first"
            " (osmnx.project_graph)"
        )
    return looks


def _looks_lonlat(graph: nx.Graph, xy: dict) -> bool:
    """Coordinates in a small lon/lat box, and edge lengths [m] far larger than coordinate steps."""
    arr = np.array(list(xy.values()))
    if np.abs(arr[:, 0]).max() > 180.0 or np.abs(arr[:, 1]).max() > 90.0:
        return False
    if np.ptp(arr, axis=0).max() >= _MAX_EXTENT_DEG:
        return False
    ratios = []
    for u, v, d in graph.edges(data=True):
        length, step = _first_number(d.get("length")), math.dist(xy[u], xy[v])
        if length is not None and length > 0 and step > 0:
            ratios.append(length / step)
    # a degree is ~1e5 m, so a lon/lat graph has ratios ~1e4..1e5; a metric graph ~1
    return not ratios or float(np.median(ratios)) > 100.0


def _project(graph: nx.Graph, xy: dict, path: Path) -> None:
    lon, lat = np.array(list(xy.values())).T
    lon0, lat0 = float(lon.mean()), float(lat.mean())
    px = EARTH_RADIUS_M * np.radians(lon - lon0) * math.cos(math.radians(lat0))
    py = EARTH_RADIUS_M * np.radians(lat - lat0)
    for node, x, y in zip(xy, px, py, strict=True):
        graph.nodes[node]["x"], graph.nodes[node]["y"] = float(x), float(y)
    warnings.warn(
        f"'{path.name}': node coordinates are lon/lat degrees; projected them to metres (local"
        f" equirectangular projection around lat {lat0:.6f}, lon {lon0:.6f})",
        UserWarning,
        stacklevel=3,
    )
