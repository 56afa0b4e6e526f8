"""``informed_aoi_shortest_path``: the benchmark's partial-information reference.

The paper's rule (next hop of the shortest path to the CAV's target, re-planned at every
intersection) on **expected** travel times, built from what the twin knows and what the task's
config publishes about its incident generator, never from the true traffic:

``w[e] = base[e] + P_seen[e] * (T_dyn[e] - T_free[e]) + P_unseen[e] * delay[e]``

- **Memory of seen jams** (``P_seen``, :mod:`carshare_env.envs.jam_memory`): an edge whose
  newest observation is a jam (``k_hat >= jam_threshold * k_max``) costs ``T_free`` plus the
  seen delay times the probability that the queue still stands. A queue of the generator lasts
  ``disruptions.incidents.duration_s`` (``U[lo, hi]``, scaled by ``memory_scale``); its age
  when first seen is uniform between 0 and the time since the edge was last seen free, so
  the probability falls as the time since it was *first* seen nears ``hi``, not with the age
  of the estimate as eq. 2's ``exp(-β AoI)`` does. Other edges: ``base = T_dyn`` (the
  twin's latest density, β = 0).
- **A prior** (in ``P_unseen``): an incident may have started on an edge after it was last
  seen. Per incident, the probability that its stretch covers edge ``e`` follows the
  generator's law from the config: a first edge by ``placement`` weight (demand: the use on
  free-flow fastest pickup <-> drop-off paths), extended ``edges: [lo, hi]`` onward by
  weight, the opposite direction with ``both_directions``. With ``E[count]`` incidents
  starting uniformly in the phase's window, the hazard of a queue standing now on an edge last
  seen at ``u'`` is ``rate[e] * ∫ S`` over the starts since ``u'`` (``S``: the duration's
  survival), times ``prior_scale``; ``P = 1 - exp(-hazard)``.
- **Structure** (in ``P_unseen``): a seen jam's stretch may go on. Its reverse edge is jammed
  with ``both_directions``, the next and previous edge of the stretch with the generator's
  chance that the stretch continues (1/2 for ``edges: [1, 3]``) shared by weight among the
  candidates, and their reverses with ``both_directions`` again; each times the seen jam's
  survival and ``structure_scale``, on edges not seen since the jam was first seen.
- ``delay[e]``: the mean of ``T_dyn - T_free`` over the config's ``jam_fraction`` range
  (times ``delay_scale``). Edges a working RSU covers are always current: no prior there.

It routes **both phases** (its ``env_overrides`` run its episodes with
``env.transport_control: policy``, as the perfect-information reference gets
``sensing.full_information``; ``routing.informed.loaded: rule`` routes loaded CAVs on the
twin's latest data instead, an ablation). Idle CAVs get the no-op (the autopilot), as for
``aoi_shortest_path``. It reads only :meth:`env.twin_view()
<carshare_env.envs.parallel.CarShareParallelEnv.twin_view>`; its parameters are
``routing.informed.*`` (tuned on train seeds with ``evaluate.py --tune``).

The incident model (the generator's law per edge) is
:class:`carshare_env.envs.incident_model.IncidentModel`, which the v1 observation's prior risk
(:mod:`carshare_env.envs.route_risk`) shares.
"""

from __future__ import annotations

import numpy as np

from carshare_env.core.fleet import TO_DROPOFF
from carshare_env.envs.incident_model import IncidentModel
from carshare_env.envs.jam_memory import JamMemory, jam_survival
from carshare_env.envs.masks import action_mask
from carshare_env.envs.twin_view import TwinView
from carshare_env.evaluation.policy import PolicyError

from ._routing import next_hops


class InformedAoIShortestPath:
    """See the module docstring."""

    # applied by the evaluator to this policy's episodes
    # (carshare_env.evaluation.runner.with_policy_overrides)
    env_overrides = {"env": {"transport_control": "policy"}}

    def __init__(self) -> None:
        self.memory = JamMemory()
        self._model: IncidentModel | None = None
        self._model_key = None

    def reset(self, seed: int | None = None) -> None:
        """Called by the evaluator at each episode start: forget the last episode's jams."""
        self.memory.reset(0)

    def weights(self, view: TwinView) -> np.ndarray:
        """(E,) expected travel time [s] of every edge now (also updates the jam memory)."""
        p = view.config.routing.informed
        key = (id(view.config), view.num_edges)
        if self._model_key != key:
            self._model, self._model_key = IncidentModel(view), key
        m = self._model
        mem = self.memory
        mem.threshold = p.jam_threshold
        mem.update(view.t, view.k_hat, view.last_seen_s, view.k_max_vpm)
        t = view.t
        t_free = np.asarray(view.t_free_s)
        t_dyn = view.t_dynamic()
        covered = np.asarray(view.rsu_covered)
        last = np.asarray(view.last_seen_s)
        lo, hi = m.dur[0] * p.memory_scale, m.dur[1] * p.memory_scale
        # memory: seen jams, by their survival
        open_ = mem.open & ~covered
        jams = np.flatnonzero(open_)
        p_seen = np.zeros(view.num_edges)
        if len(jams):
            f = mem.first_seen_s[jams]
            age_bound = f - np.maximum(mem.free_before_s[jams], m.window_start)
            p_seen[jams] = jam_survival(t, f, mem.last_jam_s[jams], age_bound, lo, hi)
        # prior: a queue begun since the edge was last seen
        hazard = p.prior_scale * m.prior_hazard(t, last, lo, hi)
        p_new = np.where(covered, 0.0, -np.expm1(-hazard))
        # structure: the rest of a seen jam's stretch
        p_struct = np.zeros(view.num_edges)
        if len(jams) and p.structure_scale > 0:
            f_all = np.full(view.num_edges, np.inf)
            f_all[jams] = mem.first_seen_s[jams]
            s_all = np.zeros(view.num_edges)
            s_all[jams] = p.structure_scale * p_seen[jams]

            def raise_to(edges, source, prob):
                ok = (edges >= 0) & (last[np.maximum(edges, 0)] < f_all[source])
                np.maximum.at(p_struct, edges[ok], prob[ok])

            raise_to(m.rev[jams], jams, m.both * s_all[jams])
            for near, seed, pr in (
                (m.on_dst, m.on_src, m.on_p),  # onward
                (m.on_src, m.on_dst, m.back_p),  # back
            ):
                sel = open_[seed]
                near, seed, pr = near[sel], seed[sel], pr[sel] * m.p_continue * s_all[seed[sel]]
                raise_to(near, seed, pr)
                raise_to(m.rev[near], seed, m.both * pr)
            p_struct = np.where(covered | open_, 0.0, np.minimum(p_struct, 1.0))
        p_unseen = 1.0 - (1.0 - p_new) * (1.0 - p_struct)
        base = np.where(open_, t_free + p_seen * (t_dyn - t_free), t_dyn)
        return base + p_unseen * p.delay_scale * m.delay

    def predict(
        self,
        observation,
        state=None,
        episode_start=None,
        deterministic=True,
        *,
        env=None,
        agents=None,
    ):
        masks = action_mask(observation)
        actions = np.zeros(len(masks), dtype=np.int64)
        if env is None or agents is None:
            raise PolicyError(
                "InformedAoIShortestPath reads the twin: call predict(..., env=env, agents=agents)"
            )
        view = env.twin_view()
        w = self.weights(view)  # every call: the memory takes in each look
        cavs = np.array([env.possible_agents.index(a) for a in agents], dtype=np.int64)
        rule_loaded = view.config.routing.informed.loaded == "rule"

        def slot_costs(sel, ph):
            weights = view.t_dynamic() if (ph == TO_DROPOFF and rule_loaded) else w
            return view.slot_costs(cavs[sel], weights)

        next_hops(actions, masks, np.asarray(view.phase)[cavs], slot_costs)
        return actions, state
