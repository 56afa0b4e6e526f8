"""What a task's config says about its incident generator, per edge of the map: the prior of a
partial-information policy or observation, from the config and the map only, never from
what the generator drew.

:class:`IncidentModel` (built once per map and config, from a
:class:`~carshare_env.envs.twin_view.TwinView`: the map, the config, the RSU coverage):

- ``rate`` (E,) [1/s]: incidents whose stretch covers the edge, per second of the window in
  which they start (``disruptions.incidents``: ``count``, the first edge by ``placement``
  weight, ``edges: [lo, hi]`` onward by weight without U-turns, the opposite direction with
  ``both_directions``; RSU-covered edges excluded with ``uncovered_only``);
- :meth:`IncidentModel.prior_hazard`: the expected number of queues standing at ``t`` on each
  edge that started after the edge was last seen (``rate`` times the alive integral of the
  duration ``U[lo, hi]`` over the starts since then);
- the stretch structure: ``rev`` (the reverse edge, -1: none), the onward pairs ``on_src`` ->
  ``on_dst`` with their probabilities ``on_p``, ``back_p`` (the previous edge, by Bayes),
  ``p_continue`` (the chance a stretch goes on past a seen edge), ``both``;
- ``delay`` (E,) [s]: the mean delay of a standing queue over ``jam_fraction``.

The partial-information reference ``informed_aoi_shortest_path`` (``baselines/``) weighs edges
with it; ``observation.features: route_risk`` observes its prior risk. Plain numpy.
"""

from __future__ import annotations

import numpy as np

from carshare_env.core.travel_time import t_dynamic
from carshare_env.envs.jam_memory import alive_integral
from carshare_env.envs.twin_view import TwinView

JAM_POINTS = 9  # points of the jam_fraction range the expected delay averages over


def _window(cfg, phase: str | None) -> tuple[float, float]:
    """[start, end) of the named traffic phase (None: the whole episode) [s]."""
    if phase is None:
        return 0.0, float(cfg.horizon_s)
    phases = cfg.traffic.phases
    for i, p in enumerate(phases):
        if p.name == phase:
            end = phases[i + 1].start_s if i + 1 < len(phases) else cfg.horizon_s
            return float(p.start_s), float(min(end, cfg.horizon_s))
    return 0.0, 0.0


class IncidentModel:
    """What the config says about the incident generator, per edge of the map (built once)."""

    def __init__(self, view: TwinView) -> None:
        cfg = view.config
        inc = cfg.disruptions.incidents
        e = view.num_edges
        self.rev = np.asarray(view.reverse_edge)
        self.both = float(inc.both_directions)
        self.dur = (float(inc.duration_s[0]), float(inc.duration_s[1]))
        ws, we = _window(cfg, inc.phase)
        self.window_start = ws
        mean_dur = 0.5 * sum(self.dur)
        if inc.start_s is None:  # uniform where the whole duration fits
            self.starts = (ws, max(ws, we - self.dur[0]))
            span = max(we - ws - mean_dur, 0.25 * (we - ws))
        else:
            self.starts = (ws + float(inc.start_s[0]), ws + float(inc.start_s[1]))
            span = self.starts[1] - self.starts[0]
        span = max(span, float(cfg.traffic.dt_s))
        n_mean = 0.5 * (inc.count[0] + inc.count[1]) if we - ws >= cfg.traffic.dt_s else 0.0
        # the first edge, and the onward steps, by weight (uniform where all weigh 0)
        w = np.asarray(view.placement_weights(), dtype=np.float64).copy()
        if inc.placement != "demand":
            w = np.ones(e)
        allowed = ~np.asarray(view.rsu_covered) if inc.uncovered_only else np.ones(e, bool)
        w = np.where(allowed, w, 0.0)
        if w.sum() <= 0:
            w = allowed.astype(np.float64)
        first = w / w.sum() if w.sum() > 0 else np.zeros(e)
        # onward pairs (edge -> next edge of the stretch, probability), no U-turn
        src, dst, prob = [], [], []
        out_ptr, out_edges, head = (
            np.asarray(view.out_ptr),
            np.asarray(view.out_edges),
            np.asarray(view.edge_dst),
        )
        for a in range(e):
            nxt = out_edges[out_ptr[head[a]] : out_ptr[head[a] + 1]]
            nxt = nxt[(nxt != self.rev[a]) & allowed[nxt]]
            if len(nxt):
                p = w[nxt] + 1e-12
                src.append(np.full(len(nxt), a))
                dst.append(nxt)
                prob.append(p / p.sum())
        self.on_src = np.concatenate(src) if src else np.zeros(0, np.int64)
        self.on_dst = np.concatenate(dst) if dst else np.zeros(0, np.int64)
        self.on_p = np.concatenate(prob) if prob else np.zeros(0)
        lengths = np.arange(inc.edges[0], inc.edges[1] + 1)
        p_len = np.full(len(lengths), 1.0 / len(lengths))
        # coverage: P(edge at position k) * P(length >= k), summed over k
        cover = np.zeros(e)
        pos = first
        for k in range(1, int(lengths.max()) + 1):
            cover += pos * p_len[lengths >= k].sum()
            nxt = np.zeros(e)
            np.add.at(nxt, self.on_dst, pos[self.on_src] * self.on_p)
            pos = nxt
        has_rev = self.rev >= 0
        q = cover.copy()
        q[self.rev[has_rev]] += self.both * cover[has_rev]
        self.rate = n_mean * np.minimum(q, 1.0) / span  # [1/s] incidents covering e, per second
        # a seen stretch edge: the chance the stretch goes on past it (and came from before it)
        self.p_continue = float((p_len * (lengths - 1)).sum() / (p_len * lengths).sum())
        # previous edge of a stretch, by Bayes on the coverage
        back = cover[self.on_src] * self.on_p
        tot = np.zeros(e)
        np.add.at(tot, self.on_dst, back)
        self.back_p = np.where(tot[self.on_dst] > 0, back / np.maximum(tot[self.on_dst], 1e-300), 0)
        # expected delay of a standing queue, over the jam_fraction range
        jf = np.linspace(inc.jam_fraction[0], inc.jam_fraction[1], JAM_POINTS)
        kmax = np.asarray(view.k_max_vpm)
        tt = [t_dynamic(view.length_m, view.speed_mps, f * kmax, kmax, view.v_min_mps) for f in jf]
        self.delay = np.maximum(np.mean(tt, axis=0) - np.asarray(view.t_free_s), 0.0)

    def prior_hazard(self, t: float, last_seen: np.ndarray, lo: float, hi: float) -> np.ndarray:
        """(E,) expected number of queues standing at ``t`` that started after ``last_seen``."""
        s0, s1 = self.starts
        a = np.maximum(last_seen, s0)
        b = np.minimum(t, s1)
        h = alive_integral(t - a, lo, hi) - alive_integral(t - b, lo, hi)
        return self.rate * np.where(b > a, h, 0.0)
