"""The v1 tasks' observation: what a partial-information policy needs about each exit's route.

``observation.features: route_risk`` (the ``carshare-v1`` tasks) appends
:data:`RISK_SLOT_FEATURES` per exit slot and :data:`RISK_GLOBAL_FEATURES` to the vector
observation, after the base features (whose positions and values stay as in
``observation.features: base``).

Per slot ``j`` (CAVs at a decision with a target, legal slots; zeros otherwise), on the
slot's **route** (it leaves by the slot's exit, then follows the twin's fastest path, β = 0,
to the CAV's target, exit edge included, at most ``MAX_HOPS`` edges:
:func:`carshare_env.envs.route_features.follow_routes`) and on the route's **neighbours**
(per route edge ``e``: the edges leaving its head and entering its tail, its reverse among
them, ``e`` itself excluded):

- ``route_prior_risk``: the probability that at least one queue the twin has not seen stands
  on the route, ``1 - prod(1 - p[e])``, with ``p[e] = 1 - exp(-hazard[e])`` the incident
  generator's prior (:class:`~carshare_env.envs.incident_model.IncidentModel`, the model of
  the reference ``informed_aoi_shortest_path``, on the config's own duration range): the
  queues the config's ``disruptions.incidents`` starts on ``e`` after ``u'[e]`` that still
  stand now; 0 on edges a working RSU covers;
- ``route_aoi``: the mean AoI of the route's edges, squashed ``x / (x + time_scale_s)``;
- ``route_density``: the densest last-seen estimate on the route, ``max k_hat / k_max``
  (clipped to 1);
- ``route_jam_age``: the time since the youngest open seen jam on the route was **first**
  seen (squashed; 1 where the route has none): a jam first seen long ago has likely cleared,
  whatever the age of its latest estimate;
- ``near_prior_risk``, ``near_aoi``, ``near_density``, ``near_jam_age``: the same on the
  neighbours: the largest neighbour prior risk ``p``, the mean over the route's edges of
  their neighbours' mean AoI (squashed), the densest neighbour estimate, the youngest
  neighbour jam (a seen jam's stretch may go on onto the next edge or the other direction).

Global: ``open_jam_fraction`` (share of edges whose newest estimate is a jam) and
``mean_prior_risk`` (mean ``p`` over the edges).

An edge's estimate is a jam when ``k_hat >= JAM_FRACTION * k_max``. The memory of when each
jam was first seen (:class:`~carshare_env.envs.jam_memory.JamMemory`) takes in the twin at
every observation; it is part of the env's snapshot (:meth:`RouteRisk.state_dict`).
Everything reads the twin (``k_hat``, ``u'``, the RSU coverage), the map, the fleet's own
targets, the clock and the task's config, never the true traffic or the drawn disruptions.
"""

from __future__ import annotations

import numpy as np

from carshare_env.core.simulator import Simulator
from carshare_env.envs.incident_model import IncidentModel
from carshare_env.envs.jam_memory import FIELDS as MEMORY_FIELDS
from carshare_env.envs.jam_memory import JamMemory
from carshare_env.envs.route_features import JAM_FRACTION, follow_routes
from carshare_env.envs.twin_view import MapView, TwinView

RISK_SLOT_FEATURES = (
    "route_prior_risk",
    "route_aoi",
    "route_density",
    "route_jam_age",
    "near_prior_risk",
    "near_aoi",
    "near_density",
    "near_jam_age",
)
RISK_GLOBAL_FEATURES = ("open_jam_fraction", "mean_prior_risk")
RISK_CAP = 1.0 - 1e-12  # a prior risk below 1, so that log(1 - p) stays finite


def route_risk_size(max_slots: int) -> int:
    return max_slots * len(RISK_SLOT_FEATURES) + len(RISK_GLOBAL_FEATURES)


def neighbour_pairs(net) -> tuple[np.ndarray, np.ndarray]:
    """(edge, neighbour) pairs of the map, each once: the edges leaving an edge's head and
    entering its tail (its reverse among them), the edge itself excluded."""
    into = np.argsort(net.edge_dst, kind="stable")  # edges grouped by head node
    in_ptr = np.searchsorted(net.edge_dst[into], np.arange(net.num_nodes + 1))
    src, nb = [], []
    for e in range(net.num_edges):
        head, tail = net.edge_dst[e], net.edge_src[e]
        near = np.concatenate(
            [
                net.out_edges[net.out_ptr[head] : net.out_ptr[head + 1]],
                into[in_ptr[tail] : in_ptr[tail + 1]],
            ]
        )
        near = np.unique(near[near != e])
        src.append(np.full(len(near), e))
        nb.append(near)
    return np.concatenate(src).astype(np.int64), np.concatenate(nb).astype(np.int64)


class RouteRisk:
    """Builds the (C, route_risk_size) extra columns of every CAV (see the module docstring)."""

    def __init__(self, sim: Simulator, max_slots: int, time_scale_s: float) -> None:
        self.sim, self.S, self.scale = sim, max_slots, time_scale_s
        self.size = route_risk_size(max_slots)
        self.memory = JamMemory(threshold=JAM_FRACTION)
        self.memory.reset(sim.net.num_edges)
        self.nb_src, self.nb_dst = neighbour_pairs(sim.net)
        self.nb_count = np.bincount(self.nb_src, minlength=sim.net.num_edges)
        # the generator's law, from the config and the map (and the RSUs' coverage before any
        # outage), built once: the same in an env restored from a snapshot
        static = MapView(sim.cfg, sim.net, sim.router, sim.cfg.traffic.v_min_mps)
        self.model = IncidentModel(TwinView(static, sim.twin, sim.fleet, 0.0, sim.cav_edge))

    def reset(self) -> None:
        """At every episode start: forget the last episode's jams."""
        self.memory.reset(self.sim.net.num_edges)

    def edge_features(self) -> dict[str, np.ndarray]:
        """(E,) per edge, now: ``prior_risk`` p, ``aoi_s``, ``density`` and ``jam_age_s`` (inf:
        no open jam), after taking the twin's newest estimates into the jam memory."""
        sim, twin, net = self.sim, self.sim.twin, self.sim.net
        mem = self.memory
        mem.update(sim.t, twin.k_hat, twin.u_prime, net.k_max_vpm)
        lo, hi = self.model.dur
        hazard = self.model.prior_hazard(sim.t, np.asarray(twin.u_prime), lo, hi)
        prior = np.where(twin.rsu_covered, 0.0, -np.expm1(-hazard))
        return {
            "prior_risk": np.minimum(prior, RISK_CAP),
            "aoi_s": twin.aoi(sim.t),
            "density": np.clip(twin.k_hat / net.k_max_vpm, 0.0, 1.0),
            "jam_age_s": np.where(mem.open, sim.t - mem.first_seen_s, np.inf),
        }

    def neighbour_features(self, edge: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """(E,) per edge, over its neighbours: the largest prior risk, the mean AoI [s], the
        largest density and the smallest jam age [s] (0, 0, 0, inf without neighbours)."""
        e, src, dst = self.sim.net.num_edges, self.nb_src, self.nb_dst
        prior, density, age = np.zeros(e), np.zeros(e), np.full(e, np.inf)
        np.maximum.at(prior, src, edge["prior_risk"][dst])
        np.maximum.at(density, src, edge["density"][dst])
        np.minimum.at(age, src, edge["jam_age_s"][dst])
        aoi_sum = np.bincount(src, weights=edge["aoi_s"][dst], minlength=e)
        aoi = aoi_sum / np.maximum(self.nb_count, 1)
        return {"prior_risk": prior, "aoi_s": aoi, "density": density, "jam_age_s": age}

    def build(self, deciding: np.ndarray, exits: np.ndarray) -> np.ndarray:
        """``deciding`` (m,) CAVs at a decision, ``exits`` (m, S) their legal exits (-1 padded)."""
        sim, scale = self.sim, self.scale
        out = np.zeros((sim.n_cavs, self.size), np.float32)
        edge = self.edge_features()
        g0 = self.S * len(RISK_SLOT_FEATURES)
        out[:, g0] = float(self.memory.open.mean())
        out[:, g0 + 1] = float(edge["prior_risk"].mean())
        targets = sim.fleet.target()[deciding] if len(deciding) else np.zeros(0, np.int64)
        pair_row, pair_slot, route = follow_routes(sim, targets, exits, self.S)
        if len(pair_row) == 0:
            return out
        near = self.neighbour_features(edge)
        groups = []
        for f in (edge, near):  # route, then neighbours
            k = len(pair_row)
            log_clear = np.zeros(k)  # sum of log(1 - p): the route, or the largest p (near)
            risk_max, aoi_sum = np.zeros(k), np.zeros(k)
            density, age = np.zeros(k), np.full(k, np.inf)
            hops = np.zeros(k)
            for h in range(route.shape[1]):  # hop by hop, in the route's order
                on = route[:, h] >= 0
                e = route[on, h]
                log_clear[on] += np.log1p(-f["prior_risk"][e])
                risk_max[on] = np.maximum(risk_max[on], f["prior_risk"][e])
                aoi_sum[on] += f["aoi_s"][e]
                density[on] = np.maximum(density[on], f["density"][e])
                age[on] = np.minimum(age[on], f["jam_age_s"][e])
                hops[on] += 1
            risk = -np.expm1(log_clear) if f is edge else risk_max
            mean_aoi = aoi_sum / np.maximum(hops, 1)
            groups += [risk, mean_aoi / (mean_aoi + scale), density, _squash_inf(age, scale)]
        cav = deciding[pair_row]
        col = pair_slot * len(RISK_SLOT_FEATURES)
        for j, values in enumerate(groups):
            out[cav, col + j] = np.clip(values, 0.0, 1.0)
        return out

    # ------------------------------------------------------------------ snapshots
    def state_dict(self) -> dict:
        """The jam memory (plain arrays and numbers): what a restored env needs to observe the
        same."""
        return self.memory.state_dict()

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict`; ``ValueError`` naming the first entry that does not fit
        this map (checked before anything is written)."""
        check_memory_state(state, self.sim.net.num_edges)
        self.memory.load_state_dict(state)


def check_memory_state(state, n_edges: int) -> None:
    """``ValueError`` unless ``state`` is a jam memory's :meth:`RouteRisk.state_dict` for a
    map of ``n_edges`` edges."""
    if not isinstance(state, dict):
        raise ValueError(
            f"snapshot: env.observation_memory must be a dict, got {type(state).__name__}"
        )
    for key in ("threshold", *MEMORY_FIELDS):
        if key not in state:
            raise ValueError(f"snapshot: env.observation_memory is missing {key!r}")
        value = state[key]
        if key in ("threshold", "_t"):
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
                raise ValueError(
                    f"snapshot: env.observation_memory.{key} must be a number, got {value!r}"[:200]
                )
            continue
        arr = np.asarray(value)
        if arr.shape != (n_edges,) or arr.dtype.kind != "f":
            raise ValueError(
                f"snapshot: env.observation_memory.{key} must be a float array of shape"
                f" ({n_edges},), got {arr.dtype} {arr.shape}"
            )
    if float(state["threshold"]) != JAM_FRACTION:
        raise ValueError(
            f"snapshot: env.observation_memory.threshold is {state['threshold']!r}, this"
            f" observation's is {JAM_FRACTION}"
        )


def _squash_inf(x: np.ndarray, scale: float) -> np.ndarray:
    """``x / (x + scale)``, with inf (nothing there) as 1."""
    x = np.asarray(x, dtype=np.float64)
    finite = np.isfinite(x)
    return np.where(finite, np.where(finite, x, 0.0) / (np.where(finite, x, 0.0) + scale), 1.0)
