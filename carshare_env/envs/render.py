"""Frames of the car-sharing env, drawn with matplotlib's Agg backend (no pyplot state).

A frame shows the road network (each directed edge drawn on its right-hand side, so both
directions of a street are visible) coloured by the twin's AoI (``env.render_color:
aoi``, the default), its density estimate ``k_hat`` (``density``) or its speed estimate
over the free speed (``speed``), with a colour bar; the RSUs (their range as a circle,
their covered edges with a blue casing); every CAV coloured by its phase (idle /
to_pickup / dwell / loaded) with its planned route (the autopilot's path to its target on
the twin's current weights, a translucent band in the CAV's colour); the waiting pickups
and the drop-off targets; the background vehicles as small dots (the true traffic, so a
stale jam shows as a dense edge without dots); and a clock with the traffic phase, the
spatial mean AoI and the tasks done. Disruptions drawn per episode (config ``disruptions``)
show while active: a magenta halo under an incident's edges, a dashed ring around a volume
surge's area, a red cross over an RSU that is out, and a count in the top right corner.

The static artists (casings, RSUs, node labels, colour bar, legend) are drawn once; a
frame restores that background and redraws only the changing artists (blitting), so a
frame of ``paper_campus`` costs a few milliseconds.

matplotlib is imported only when a renderer is built (``pip install carshare-env[render]``).
"""

from __future__ import annotations

import os
import sys
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from carshare_env.core.fleet import DWELL, IDLE, PHASE_NAMES, TO_DROPOFF, TO_PICKUP

if TYPE_CHECKING:  # pragma: no cover
    from carshare_env.core.simulator import Simulator

INSTALL_HINT = "rendering needs matplotlib: pip install carshare-env[render]"
VIDEO_HINT = "writing videos needs imageio and imageio-ffmpeg: pip install carshare-env[render]"

PHASE_COLORS = {
    IDLE: "#7f7f7f",  # grey
    TO_PICKUP: "#1f77b4",  # blue
    DWELL: "#9467bd",  # purple
    TO_DROPOFF: "#2ca02c",  # green
}
PHASE_LABELS = {
    IDLE: "idle",
    TO_PICKUP: "to pickup (empty)",
    DWELL: "dwell (boarding)",
    TO_DROPOFF: "loaded",
}
CASING = "#dcdcdc"  # light grey road casing
RSU_COLOR = "#4d4d4d"  # neutral, so that no phase colour is confused with coverage
RSU_CASING = "#8a8a8a"  # dark casing: an edge an RSU covers
VEHICLE_COLOR = "#303030"
INCIDENT_COLOR = "#ff00ff"  # magenta halo under an edge with an active drawn incident
SURGE_COLOR = "#0096c7"  # dashed ring: the area of an active volume surge
OUTAGE_COLOR = "#d62728"  # cross over an RSU that is out

# colour map, label and colour bar extension per render_color
COLOR_MODES = {
    "aoi": ("YlOrRd", "twin AoI [s]", "max"),
    "density": ("YlOrRd", "twin density k̂ [veh/m per lane]", "max"),
    "speed": ("YlOrRd_r", "twin speed / free speed [-]", "neither"),  # red = trouble in all three
}


def _matplotlib():
    """The Agg pieces of matplotlib, or an ImportError with the install hint."""
    try:
        import matplotlib.colors as mcolors
        from matplotlib import colormaps
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.collections import LineCollection
        from matplotlib.figure import Figure
        from matplotlib.lines import Line2D
        from matplotlib.patches import Circle
    except ImportError as exc:
        raise ImportError(INSTALL_HINT) from exc
    return Figure, FigureCanvasAgg, LineCollection, Circle, Line2D, colormaps, mcolors


def has_display() -> bool:
    """Whether a window can be opened: on Linux/BSD an X11 or Wayland display must be set."""
    if sys.platform.startswith(("linux", "freebsd", "openbsd", "netbsd")):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def _no_renderer():
    return None


def planned_route(
    sim: Simulator, cav: int, beta: float, target: int, max_hops: int = 200
) -> list[int]:
    """Edges of the autopilot's path of CAV ``cav`` to node ``target`` under β (at most
    ``max_hops``): next hops from the head of its edge, on the twin's current weights
    (``sim.cost_rows`` and the router's legal exits, as the autopilot decides)."""
    net, f = sim.net, sim.fleet
    e_in = int(sim.cav_edge[cav])
    node = int(net.edge_dst[e_in])
    edges: list[int] = []
    if f.next_edge[cav] >= 0:  # already decided at this node
        e_in = int(f.next_edge[cav])
        edges.append(e_in)
        node = int(net.edge_dst[e_in])
    if target < 0 or node == target:
        return edges
    w = sim.route_weights(beta)
    dist = sim.cost_rows(beta, np.array([target]))[0]
    seen = {
        e_in
    }  # a repeated edge would repeat forever (a node may repeat: around a block to turn)
    while node != target and len(edges) < max_hops:
        ex = sim.router.legal_exits_at(np.array([node]), np.array([e_in]))[0]
        ex = ex[ex >= 0]
        if not len(ex):
            break
        cost = w[ex] + dist[net.edge_dst[ex]]
        if not np.isfinite(cost.min()):
            break
        e_in = int(ex[np.argmin(cost)])
        if e_in in seen:
            break
        seen.add(e_in)
        edges.append(e_in)
        node = int(net.edge_dst[e_in])
    return edges


class Renderer:
    """Draws frames of a :class:`Simulator` (HxWx3 uint8) with matplotlib's Agg canvas.

    ``color`` is ``aoi``, ``density`` or ``speed``; ``size`` the frame in pixels (W, H).
    Routes are drawn for at most ``max_routes`` CAVs, labels for at most 20.
    """

    def __init__(
        self,
        sim: Simulator,
        color: str = "aoi",
        size: tuple[int, int] = (960, 720),
        dpi: int = 100,
        max_routes: int = 30,
    ) -> None:
        if color not in COLOR_MODES:
            raise ValueError(f"render color must be one of {sorted(COLOR_MODES)}, got {color!r}")
        self.sim, self.color, self.size, self.dpi, self.max_routes = (
            sim,
            color,
            tuple(size),
            dpi,
            max_routes,
        )
        self._mpl = _matplotlib()
        self._built = False
        self._background = None

    def __reduce__(
        self,
    ):  # copies and pickles of an env drop the figure; a new one is built on demand
        return (_no_renderer, ())

    # ------------------------------------------------------------------ geometry
    def _geometry(self) -> None:
        net = self.sim.net
        a, b = net.node_xy[net.edge_src], net.node_xy[net.edge_dst]
        d = b - a
        unit = d / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]
        lo, hi = net.node_xy.min(0), net.node_xy.max(0)
        extent = float(max(hi - lo)) or 1.0
        self.extent = extent
        e = net.num_edges
        self.lw = 3.2 if e < 300 else 1.8 if e < 3000 else 0.5
        # two-way streets: each direction on its right-hand side
        off = np.where(net.reverse_edge >= 0, 0.0065 * extent * (self.lw / 3.0), 0.0)
        normal = np.stack([unit[:, 1], -unit[:, 0]], axis=1)
        self.offset = off[:, None] * normal  # (E, 2)
        self.seg_a, self.seg_b = a + self.offset, b + self.offset
        self.segments = np.stack([self.seg_a, self.seg_b], axis=1)  # (E, 2, 2)
        self.lw_edges = self.lw * (0.75 + 0.25 * np.minimum(net.lanes, 3))

    def _positions(self, rows: np.ndarray) -> np.ndarray:
        """(m, 2) drawn positions of vehicle rows (on their edge's side)."""
        net, veh = self.sim.net, self.sim.traffic.veh
        e = veh.edge[rows]
        frac = np.clip(veh.pos_m[rows] / net.length_m[e], 0.0, 1.0)[:, None]
        return self.seg_a[e] + frac * (self.seg_b[e] - self.seg_a[e])

    # ------------------------------------------------------------------ static artists
    def _build(self) -> None:
        """The figure: the static map, colour bar, legend and header text (drawn once into the
        background), and the animated artists that each frame updates."""
        Figure, FigureCanvasAgg = self._mpl[:2]
        self._geometry()
        self.rsu_labels, self._label_regions = [], []
        w, h = self.size
        fig = Figure(figsize=(w / self.dpi, h / self.dpi), dpi=self.dpi, facecolor="white")
        self.fig, self.canvas = fig, FigureCanvasAgg(fig)
        ax = fig.add_axes((0.01, 0.10, 0.86, 0.80))
        self.ax = ax
        ax.set_axis_off()
        ax.set_aspect("equal", adjustable="box")  # fixed limits; the box shrinks to fit
        self._build_map(ax)
        self._build_colorbar(fig)
        self._build_legend(fig)
        self._build_dynamic(ax)
        self._build_header(fig)
        self._static_key = None
        self._dynamic = [
            self.route_lc,
            self.edge_lc,
            self.veh_sc,
            self.pick_sc,
            self.drop_sc,
            self.cav_sc,
            self.cav_num,
            *self.value_txt.values(),
        ]
        if self.disrupted:
            self._build_disruptions(fig, ax)
        self._built = True

    def _build_map(self, ax) -> None:
        """Limits, RSU ranges, road casings (dark where an RSU covers the edge), RSU markers
        and names, node labels."""
        LineCollection, Circle, mcolors = self._mpl[2], self._mpl[3], self._mpl[6]
        sim, net = self.sim, self.sim.net
        lo, hi = net.node_xy.min(0), net.node_xy.max(0)
        pad = 0.05 * self.extent
        for rsu_xy, rng, _ in self._rsus():
            if rng is not None:
                lo, hi = np.minimum(lo, rsu_xy - rng), np.maximum(hi, rsu_xy + rng)
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)

        # RSU ranges, road casings (dark where an RSU covers the edge), node labels
        for xy, rng, _ in self._rsus():
            if rng is not None:
                ax.add_patch(
                    Circle(
                        xy,
                        rng,
                        facecolor=RSU_COLOR,
                        alpha=0.08,
                        edgecolor=RSU_COLOR,
                        lw=1.0,
                        ls="--",
                        zorder=0,
                    )
                )
        covered = sim.twin.rsu_covered
        casing = np.where(
            covered[:, None], mcolors.to_rgba_array(RSU_CASING), mcolors.to_rgba_array(CASING)
        )
        ax.add_collection(
            LineCollection(
                self.segments,
                colors=casing,
                linewidths=self.lw_edges + 0.8 * self.lw,
                capstyle="round",
                zorder=1,
            )
        )
        rsus = self._rsus()
        if rsus:
            xy = np.array([r[0] for r in rsus])
            ax.scatter(
                xy[:, 0],
                xy[:, 1],
                marker="^",
                s=90,
                c=RSU_COLOR,
                edgecolors="white",
                linewidths=1.0,
                zorder=6,
            )
            if len(rsus) <= 12:  # names on a white box, pasted back over the roads each frame
                self.rsu_labels = [
                    ax.annotate(
                        name,
                        pos,
                        xytext=(0, -10),
                        textcoords="offset points",
                        ha="center",
                        va="top",
                        fontsize=8,
                        color=RSU_COLOR,
                        zorder=6,
                        bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.85),
                    )
                    for pos, _, name in rsus
                ]
        if net.num_nodes <= 40:
            for i, label in enumerate(net.node_ids):
                ax.annotate(
                    str(label),
                    net.node_xy[i],
                    xytext=(4, 4),
                    textcoords="offset points",
                    fontsize=6.5,
                    color="#8a8a8a",
                    zorder=2,
                )

    def _build_colorbar(self, fig) -> None:
        """The colour bar of the edge colouring (and the stale line in AoI mode)."""
        colormaps, mcolors = self._mpl[5], self._mpl[6]
        net, cfg = self.sim.net, self.sim.cfg
        cmap_name, label, extend = COLOR_MODES[self.color]
        base = colormaps[cmap_name]
        # YlOrRd starts near white: drop its palest part, so fresh edges stand out from the casing
        ramp = np.linspace(0.14, 1.0, 256) if cmap_name == "YlOrRd" else np.linspace(0.0, 0.86, 256)
        self.cmap = mcolors.ListedColormap(base(ramp), name=f"{cmap_name}_trunc")
        if self.color == "aoi":
            vmax = 5.0 * cfg.env.stale_threshold_s
        elif self.color == "density":
            vmax = float(net.k_max_vpm.max())
        else:
            vmax = 1.0
        self.norm = mcolors.Normalize(0.0, vmax)
        from matplotlib.cm import ScalarMappable

        cax = fig.add_axes((0.885, 0.20, 0.022, 0.60))
        cb = fig.colorbar(ScalarMappable(self.norm, self.cmap), cax=cax, extend=extend)
        cb.set_label(label, fontsize=9)
        cb.ax.tick_params(labelsize=8)
        if self.color == "aoi":
            cb.ax.axhline(cfg.env.stale_threshold_s, color="black", lw=1.2)
            cb.ax.text(
                -0.25,
                cfg.env.stale_threshold_s / vmax,
                "stale",
                transform=cb.ax.transAxes,
                fontsize=7.5,
                va="center",
                ha="right",
            )

    def _build_legend(self, fig) -> None:
        """The legend: CAV phases, routes and targets, RSUs, vehicles, and the disruptions."""
        Line2D = self._mpl[4]
        sim = self.sim
        handles = [
            Line2D(
                [],
                [],
                ls="",
                marker="o",
                ms=9,
                mfc=PHASE_COLORS[p],
                mec="black",
                label=PHASE_LABELS[p],
            )
            for p in (IDLE, TO_PICKUP, DWELL, TO_DROPOFF)
        ]
        handles += [
            Line2D(
                [],
                [],
                lw=7,
                color=PHASE_COLORS[TO_PICKUP],
                alpha=0.6,
                ls=(0, (1.0, 0.45)),
                label="planned route",
            ),
            Line2D(
                [],
                [],
                ls="",
                marker="o",
                ms=11,
                mfc="none",
                mec=PHASE_COLORS[TO_PICKUP],
                mew=2,
                label="waiting pickup",
            ),
            Line2D(
                [],
                [],
                ls="",
                marker="s",
                ms=10,
                mfc="none",
                mec=PHASE_COLORS[TO_DROPOFF],
                mew=2,
                label="drop-off target",
            ),
            Line2D(
                [],
                [],
                ls="",
                marker="^",
                ms=9,
                mfc=RSU_COLOR,
                mec="white",
                label="RSU (range; dark casing = covered)",
            ),
            Line2D(
                [], [], ls="", marker=".", ms=6, color=VEHICLE_COLOR, label="background vehicle"
            ),
        ]
        self.disrupted = sim.disruptions.enabled
        if self.disrupted:
            handles += [
                Line2D([], [], lw=6, color=INCIDENT_COLOR, label="incident (drawn)"),
                Line2D([], [], lw=1.5, ls="--", color=SURGE_COLOR, label="volume surge area"),
                Line2D(
                    [], [], ls="", marker="x", ms=9, mew=2.5, color=OUTAGE_COLOR, label="RSU out"
                ),
            ]
        fig.legend(
            handles=handles,
            loc="lower center",
            ncol=5,
            fontsize=8,
            frameon=False,
            bbox_to_anchor=(0.45, 0.0),
            handletextpad=0.4,
            columnspacing=1.2,
        )

    def _build_dynamic(self, ax) -> None:
        """The animated artists, drawn per frame over the saved background."""
        LineCollection = self._mpl[2]
        sim, net = self.sim, self.sim.net
        self.route_lc = LineCollection(
            [],
            linewidths=self.lw_edges.max() + 2.0 * self.lw,
            alpha=0.6,
            capstyle="butt",
            linestyles=(0, (1.0, 0.45)),
            zorder=3,
            animated=True,
        )
        self.edge_lc = LineCollection(
            self.segments,
            cmap=self.cmap,
            norm=self.norm,
            linewidths=self.lw_edges,
            capstyle="butt",
            zorder=4,
            animated=True,
        )
        ax.add_collection(self.route_lc)
        ax.add_collection(self.edge_lc)
        small = net.num_edges >= 3000
        self.veh_sc = ax.scatter(
            [], [], s=3 if small else 9, c=VEHICLE_COLOR, linewidths=0, zorder=5, animated=True
        )
        self.pick_sc = ax.scatter(
            [],
            [],
            s=190,
            facecolors="none",
            edgecolors=PHASE_COLORS[TO_PICKUP],
            linewidths=2.2,
            zorder=7,
            animated=True,
        )
        self.drop_sc = ax.scatter(
            [],
            [],
            s=170,
            marker="s",
            facecolors="none",
            edgecolors=PHASE_COLORS[TO_DROPOFF],
            linewidths=2.2,
            zorder=7,
            animated=True,
        )
        c = sim.n_cavs
        big = c <= 20
        self.cav_sc = ax.scatter(
            np.zeros(c),
            np.zeros(c),
            s=150 if big else 25,
            c=np.zeros((c, 4)),
            edgecolors="black",
            linewidths=1.2 if big else 0.4,
            zorder=8,
            animated=True,
        )
        # CAV numbers as glyph-path markers in one collection (one draw, however many CAVs)
        from matplotlib.collections import PathCollection
        from matplotlib.markers import MarkerStyle
        from matplotlib.transforms import IdentityTransform

        paths = []
        for i in range(c if big else 0):
            m = MarkerStyle(f"${i}$")
            paths.append(m.get_path().transformed(m.get_transform()))
        self.cav_num = PathCollection(
            paths,
            sizes=np.full(len(paths), 30.0 if len(paths) and c <= 10 else 22.0),
            offsets=np.zeros((len(paths), 2)),
            offset_transform=ax.transData,
            facecolors="white",
            edgecolors="none",
            zorder=9,
            animated=True,
        )
        self.cav_num.set_transform(IdentityTransform())
        ax.add_collection(self.cav_num, autolim=False)

    def _build_header(self, fig) -> None:
        """The title and the header lines: labels static, values animated."""
        sim, c, w = self.sim, self.sim.n_cavs, self.size[0]
        # header: the title and the labels are static (drawn into the background); only the
        # values are drawn per frame, in a monospace font at fixed columns (text is the
        # costliest artist: matplotlib rasterises every glyph on each draw)
        self.title_txt = fig.text(
            0.015, 0.975, "", ha="left", va="top", fontsize=12, fontweight="bold"
        )
        mono = dict(ha="left", va="top", fontsize=10.5, family="monospace")
        probe = fig.text(0, 0, "M" * 40, **mono)
        char_w = probe.get_window_extent(renderer=self.canvas.get_renderer()).width / 40 / w
        probe.remove()
        width = {"phase": max(len(p) for p in sim.phase_names), "tasks": 5, "n": len(str(c))}
        line1 = [
            "t = ",
            ("clock", 5),
            f" / {_clock(sim.horizon_s)}   phase: ",
            ("phase", width["phase"]),
            "   mean AoI: ",
            ("aoi", 6),
            " s   tasks done: ",
            ("tasks", width["tasks"]),
        ]
        line2 = ["CAVs "]
        for p in (IDLE, TO_PICKUP, DWELL, TO_DROPOFF):
            line2 += [f" {PHASE_NAMES[p]}: ", (f"n{p}", width["n"]), " "]
        self.header_txt, self.value_txt = [], {}
        for y, items in ((0.925, line1), (0.888, line2)):
            col, template = 0, ""
            for item in items:
                if isinstance(item, str):
                    template += item
                    col += len(item)
                else:
                    key, n = item
                    self.value_txt[key] = fig.text(
                        0.015 + col * char_w, y, "", animated=True, **mono
                    )
                    template += " " * n
                    col += n
            self.header_txt.append(fig.text(0.015, y, template, **mono))
        self.route_txt = fig.text(
            0.015 + (len(self.header_txt[1].get_text()) + 1) * char_w, 0.888, "", **mono
        )

    def _build_disruptions(self, fig, ax) -> None:
        """Active disruptions: under the edges (halo, rings), over the RSUs (crosses)."""
        LineCollection = self._mpl[2]
        self.incident_lc = LineCollection(
            [],
            colors=INCIDENT_COLOR,
            linewidths=self.lw_edges.max() + 4.0 * self.lw,
            alpha=0.85,
            capstyle="round",
            zorder=3,
            animated=True,
        )
        self.surge_lc = LineCollection(
            [], colors=SURGE_COLOR, linewidths=1.6, linestyles="--", zorder=3, animated=True
        )
        self.outage_sc = ax.scatter(
            [], [], s=220, marker="x", c=OUTAGE_COLOR, linewidths=3.0, zorder=7, animated=True
        )
        ax.add_collection(self.incident_lc)
        ax.add_collection(self.surge_lc)
        self.disruption_txt = fig.text(
            0.985,
            0.975,
            "",
            ha="right",
            va="top",
            fontsize=10,
            color=INCIDENT_COLOR,
            family="monospace",
            animated=True,
        )
        self._dynamic = [
            self.incident_lc,
            self.surge_lc,
            *self._dynamic,
            self.outage_sc,
            self.disruption_txt,
        ]
        self._rsu_xy = self._rsu_positions()

    def _rsus(self) -> list[tuple[np.ndarray, float | None, str]]:
        return [
            (xy, rsu.range_m, rsu.name)
            for rsu, xy in zip(self.sim.cfg.sensing.rsus, self._rsu_positions())
            if np.isfinite(xy).all()
        ]

    def _rsu_positions(self) -> np.ndarray:
        """(R, 2) where each RSU is drawn: its node or position, an edge-list RSU at the middle
        of its first edge (NaN: none of these)."""
        net = self.sim.net
        out = np.full((len(self.sim.cfg.sensing.rsus), 2), np.nan)
        for i, rsu in enumerate(self.sim.cfg.sensing.rsus):
            if rsu.node is not None:
                out[i] = net.node_xy[net.node_index(rsu.node)]
            elif rsu.x_m is not None and rsu.y_m is not None:
                out[i] = rsu.x_m, rsu.y_m
            elif rsu.edges:
                e = net.edge_index(*rsu.edges[0])
                out[i] = 0.5 * (net.node_xy[net.edge_src[e]] + net.node_xy[net.edge_dst[e]])
        return out

    def _update_disruptions(self) -> None:
        sim = self.sim
        d, t = sim.disruptions, sim.t
        incidents = [edges for start, end, edges, *_ in d.incidents() if start <= t < end]
        edges = np.concatenate(incidents) if incidents else np.zeros(0, np.int64)
        self.incident_lc.set_segments(self.segments[edges])
        rings = []
        angle = np.linspace(0.0, 2.0 * np.pi, 65)
        ring = np.stack([np.cos(angle), np.sin(angle)], 1)
        for j in range(d.n_surges):
            if d.surge_start_s[j] <= t < d.surge_end_s[j]:
                rings.append(sim.net.node_xy[d.surge_center[j]] + d.surge_radius_m[j] * ring)
        self.surge_lc.set_segments(rings)
        down = self._rsu_xy[sim.twin.rsus_down]
        down = down[np.isfinite(down).all(1)]
        self.outage_sc.set_offsets(down if len(down) else np.zeros((0, 2)))
        n_out = int(sim.twin.rsus_down.sum())
        parts = [
            f"{n} {name}"
            for n, name in ((len(incidents), "incident"), (len(rings), "surge"), (n_out, "RSU out"))
            if n
        ]
        self.disruption_txt.set_text("active: " + ", ".join(parts) if parts else "")

    # ------------------------------------------------------------------ per frame
    def edge_values(self) -> np.ndarray:
        """(E,) what the edges are coloured by (see ``COLOR_MODES``)."""
        sim = self.sim
        twin = sim.twin
        if self.color == "aoi":
            return twin.aoi(sim.t)
        if self.color == "density":
            return twin.k_hat.copy()
        return sim.net.t_free_s / twin.t_dynamic()

    def _update(self, route_beta) -> None:
        sim, net, f = self.sim, self.sim.net, self.sim.fleet
        c = sim.n_cavs
        self.edge_lc.set_array(self.edge_values())
        veh = sim.traffic.veh
        rows = np.flatnonzero(veh.active[c:]) + c
        self.veh_sc.set_offsets(self._positions(rows) if len(rows) else np.zeros((0, 2)))
        cav_xy = self._positions(np.arange(c))
        self.cav_sc.set_offsets(cav_xy)
        colors = self._mpl[6].to_rgba_array([PHASE_COLORS[int(p)] for p in f.phase])
        self.cav_sc.set_facecolors(colors)
        self.cav_num.set_offsets(cav_xy[: len(self.cav_num.get_paths())])

        # planned routes: empty CAVs under route_beta (default routing.beta), loaded under β = 0
        beta_empty = self._route_betas(route_beta)
        segs, seg_colors = [], []
        for i in range(min(c, self.max_routes)):
            ph = int(f.phase[i])
            if ph == TO_PICKUP:
                target, beta = int(f.pickup[i]), float(beta_empty[i])
            elif ph in (DWELL, TO_DROPOFF):
                target, beta = int(f.dropoff[i]), 0.0
            elif (
                ph == IDLE
                and sim.idle_target[i] >= 0
                and sim.cfg.demand.idle_policy == "aoi_patrol"
            ):
                target, beta = int(sim.idle_target[i]), float(beta_empty[i])
            else:
                continue
            edges = planned_route(sim, i, beta, target)  # dwell: the path it takes once loaded
            e_now = int(sim.cav_edge[i])
            path = [np.stack([cav_xy[i], self.seg_b[e_now]])]
            path += [self.segments[e] for e in edges]
            segs += path
            seg_colors += [PHASE_COLORS[ph]] * len(path)
        self.route_lc.set_segments(segs)
        self.route_lc.set_color(seg_colors if seg_colors else "none")

        # waiting pickups (the CAVs' next pickups, and on demand every request not yet picked up)
        pick = list(f.pickup[f.phase == TO_PICKUP])
        svc = sim.service
        if svc is not None and len(svc.book):
            st = svc.book.status
            pick += list(svc.book.pickup_node[(st == 0) | (st == 1)])  # waiting, assigned
        drop = list(f.dropoff[(f.phase == DWELL) | (f.phase == TO_DROPOFF)])
        self.pick_sc.set_offsets(
            net.node_xy[np.unique(np.asarray(pick, np.int64))] if pick else np.zeros((0, 2))
        )
        self.drop_sc.set_offsets(
            net.node_xy[np.unique(np.asarray(drop, np.int64))] if drop else np.zeros((0, 2))
        )

        # clock and headline numbers (the labels are static)
        t = sim.t
        n = sim.metrics.n
        mean_aoi = float(sim.metrics.mean_aoi_s[n - 1]) if n else sim.twin.mean_aoi(t)
        counts = np.bincount(f.phase.astype(np.int64), minlength=4)
        v = self.value_txt
        v["clock"].set_text(_clock(t))
        v["phase"].set_text(sim.phase_names[sim.traffic.schedule.phase_index(t)])
        v["aoi"].set_text(f"{mean_aoi:6.1f}")
        v["tasks"].set_text(str(len(sim.task_log)))
        for p in (IDLE, TO_PICKUP, DWELL, TO_DROPOFF):
            v[f"n{p}"].set_text(str(counts[p]))
        if self.disrupted:
            self._update_disruptions()

    def _route_betas(self, route_beta) -> np.ndarray:
        beta = self.sim.cfg.routing.beta if route_beta is None else route_beta
        return np.broadcast_to(np.asarray(beta, float), (self.sim.n_cavs,))

    def _set_static(self, title: str | None, route_beta) -> None:
        """Texts of the background; a change redraws it once."""
        sim = self.sim
        b = self._route_betas(route_beta)
        route = (
            f"  route β (empty) = {b[0]:g} 1/s"
            if np.all(b == b[0])
            else "  route β (empty): per CAV"
        )
        key = (title if title is not None else f"{sim.cfg.name} ({sim.net.name})", route)
        if key != self._static_key:
            self._static_key = key
            self.title_txt.set_text(key[0])
            self.route_txt.set_text(key[1])
            self._background = None

    def frame(self, title: str | None = None, route_beta=None) -> np.ndarray:
        """The current state as an (H, W, 3) uint8 image.

        ``route_beta`` [1/s] (a number or one per CAV; default ``routing.beta``) is the β of
        the empty CAVs' planned routes, so that a policy that routes with another β (e.g.
        ``shortest_path``, β = 0) is drawn with the route it takes.
        """
        if not self._built:
            self._build()
        canvas = self.canvas
        self._set_static(title, route_beta)
        self._update(route_beta)
        if self._background is None:
            canvas.draw()  # the static artists (animated ones are skipped)
            self._background = canvas.copy_from_bbox(self.fig.bbox)
            r = canvas.get_renderer()
            self._label_regions = [
                canvas.copy_from_bbox(a.get_bbox_patch().get_window_extent(r))
                for a in self.rsu_labels
            ]
        else:
            canvas.restore_region(self._background)
        for art in self._dynamic:
            if art is self.pick_sc:  # over roads and traffic, under targets and CAVs
                for region in self._label_regions:
                    canvas.restore_region(region)
            if art.axes is not None:
                art.axes.draw_artist(art)
            else:
                self.fig.draw_artist(art)
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        self._built = False
        self._background = None
        self.fig = self.canvas = None


def _clock(t: float) -> str:
    t = max(0.0, float(t))
    return f"{int(t // 60):02d}:{int(t % 60):02d}"


class Window:
    """A window showing frames (``render_mode="human"``), through an interactive matplotlib
    backend created without pyplot; :meth:`open` returns None when none can be opened."""

    BACKENDS = ("qtagg", "tkagg", "gtk4agg", "gtk3agg", "wxagg")

    def __init__(self, manager, image, canvas) -> None:
        self.manager, self.image, self.canvas = manager, image, canvas

    def __reduce__(self):  # a copied env does not share (or copy) the window
        return (_no_renderer, ())

    @classmethod
    def open(cls, shape: tuple[int, int], title: str = "carshare_env") -> Window | None:
        if not has_display():
            return None
        import importlib

        Figure = _matplotlib()[0]
        names = [os.environ.get("MPLBACKEND", "").lower()]
        if sys.platform == "darwin":
            names.append("macosx")
        for name in dict.fromkeys(n for n in (*names, *cls.BACKENDS) if n):
            try:
                mod = importlib.import_module(f"matplotlib.backends.backend_{name}")
                canvas_cls = mod.FigureCanvas
                if not getattr(canvas_cls, "manager_class", None):
                    continue  # a non-interactive backend
                h, w = shape
                fig = Figure(figsize=(w / 100, h / 100), dpi=100)
                ax = fig.add_axes((0, 0, 1, 1))
                ax.set_axis_off()
                image = ax.imshow(np.zeros((h, w, 3), np.uint8), interpolation="antialiased")
                manager = canvas_cls.new_manager(fig, 1)
                manager.set_window_title(title)
                manager.show()
                return cls(manager, image, fig.canvas)
            except Exception:  # no such toolkit, or it cannot reach the display: try the next
                continue
        return None

    def show(self, frame: np.ndarray) -> bool:
        """Show a frame; False once the window is gone."""
        try:
            self.image.set_data(frame)
            self.canvas.draw_idle()
            self.canvas.flush_events()
            return True
        except Exception:
            return False

    def close(self) -> None:
        try:
            self.manager.destroy()
        except Exception:
            pass


# ---------------------------------------------------------------------- videos


def ffmpeg_available() -> bool:
    """Whether imageio can write MP4 (imageio and imageio-ffmpeg's encoder are present)."""
    try:
        import imageio  # noqa: F401
        import imageio_ffmpeg

        imageio_ffmpeg.get_ffmpeg_exe()
        return True
    except Exception:
        return False


class VideoWriter:
    """Append (H, W, 3) uint8 frames; :meth:`close` writes ``<stem>.mp4`` (imageio with
    imageio-ffmpeg, H.264) or, without an encoder, ``<stem>.gif`` (Pillow, which matplotlib
    brings) and returns the path."""

    def __init__(self, stem: str | Path, fps: float = 10.0) -> None:
        stem = Path(stem)
        stem.parent.mkdir(parents=True, exist_ok=True)
        self.fps = float(fps)
        self.n_frames = 0
        if ffmpeg_available():
            import imageio.v2 as iio

            self.path = stem.with_suffix(".mp4")
            self._writer = iio.get_writer(
                self.path,
                format="FFMPEG",
                mode="I",
                fps=self.fps,
                codec="libx264",
                quality=7,
                pixelformat="yuv420p",
                macro_block_size=16,
                ffmpeg_log_level="error",
            )
            self._gif = None
        else:
            warnings.warn(
                f"no MP4 encoder (imageio-ffmpeg) found; writing GIF instead. {VIDEO_HINT}",
                stacklevel=2,
            )
            self.path = stem.with_suffix(".gif")
            self._writer = None
            self._gif: list | None = []

    def append(self, frame: np.ndarray) -> None:
        frame = np.ascontiguousarray(frame, dtype=np.uint8)
        if self._writer is not None:
            self._writer.append_data(frame)
        else:
            from PIL import Image

            self._gif.append(
                Image.fromarray(frame).quantize(colors=255, method=Image.Quantize.MEDIANCUT)
            )
        self.n_frames += 1

    def close(self) -> Path:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        elif self._gif is not None:
            if self._gif:
                self._gif[0].save(
                    self.path,
                    save_all=True,
                    append_images=self._gif[1:],
                    loop=0,
                    duration=int(round(1000.0 / self.fps)),
                )
            self._gif = None
        return self.path


__all__ = [
    "COLOR_MODES",
    "INSTALL_HINT",
    "PHASE_COLORS",
    "Renderer",
    "VideoWriter",
    "Window",
    "ffmpeg_available",
    "has_display",
    "planned_route",
]
