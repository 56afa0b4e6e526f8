"""The fused tick loop, compiled (numba), bit-identical to the numpy reference code.

:func:`advance` runs many simulator ticks in one call, in the order of
:meth:`Simulator.tick <carshare_env.core.simulator.Simulator.tick>`, until a CAV reaches a
node without a next edge (the caller handles the event) or a tick budget ends. It is the only
compiled code that crosses mechanics; each mechanic's own compiled code sits beside its numpy
reference:

- :mod:`~carshare_env.core.traffic_kernels`: the traffic tick, beside :mod:`traffic`;
- :mod:`~carshare_env.core.twin_kernels`: sensing, beside :mod:`twin`;
- :mod:`~carshare_env.core.routing_kernels`: the searches, slot and decision costs and the
  autopilot, beside :mod:`routing` and :mod:`planner`;
- the equations (Greenshields, eq. 2, the spatial mean AoI) as scalar twins in
  :mod:`~carshare_env.core.travel_time` and :mod:`~carshare_env.core.metrics`.

They do the same arithmetic in the same order, and draw the same random numbers from the
same generators (numba's ``np.random.Generator`` advances the very bit generator NumPy
uses), so a run gives the same result with or without numba: ``tests/test_kernels.py``
checks it on every scenario.

numba is optional (the shim :mod:`~carshare_env.core.jit`). A simulator's engine is chosen
once, when it is built: config ``simulator.kernels``, resolved by
:func:`~carshare_env.core.jit.choose` into ``sim.kernels``. Without numba (or with
``CARSHARE_ENV_NUMBA=0`` in the environment) ``auto`` runs the numpy code: same results,
slower. Sums that numpy computes by pairwise summation use
:func:`~carshare_env.core.jit.pairwise_sum`, a port of numpy's algorithm, so that means
match to the last bit.
"""

from __future__ import annotations

import numpy as np

from carshare_env.core.fleet import DWELL, IDLE, TO_DROPOFF, TO_PICKUP
from carshare_env.core.jit import (  # noqa: F401 - the shim's names, read as kernels.<name>
    AVAILABLE,
    CACHE_DIR,
    COMPILED_MODULES,
    choose,
    jit,
    numba,
    pairwise_sum,
    user_cache_dir,
)
from carshare_env.core.metrics import record_tick
from carshare_env.core.routing_kernels import autopilot_in_loop
from carshare_env.core.traffic_kernels import traffic_tick
from carshare_env.core.twin_kernels import sense

ARRIVED, BUDGET = 1, 0  # why advance() returned


#: the clock and budget of one :func:`advance` call, built per call: the ticks done so far,
#: ``dt``, and the callers' loop tests (see :func:`advance`)
CLOCK = ("ticks0", "dt", "t0", "max_after_s", "stop_at_s", "no_start_s")
#: the static inputs of :func:`advance`, one tuple that the simulator builds once
#: (``Simulator._loop_inputs``) of the tuples that their owners built once: the traffic's
#: (``traffic_kernels.TICK_INPUTS``), the twin's (``twin_kernels.SENSING_INPUTS``), the
#: planner's (``Planner.compiled_inputs``) and the simulator's own :data:`PARAMS`
INPUTS = ("tick_inputs", "sensing_inputs", "compiled_inputs", "params")
#: the simulator's constants: ``demand.idle_decision_interval_s``, ``fleet.dwell_s``, the
#: schedule's phase starts, and which phases and which CAVs an external controller drives
PARAMS = ("idle_interval", "dwell_s", "phase_starts", "controlled_phase", "controlled_cavs")
#: the simulator's per-CAV totals and step accumulators (``Simulator._totals``), built per call
TOTALS = ("odometer", "empty_m", "idle_next_decision", "gain_acc", "pickups_acc")


@jit
def advance(clock, inputs, rng, traffic, fleet, totals, twin, metrics):
    """Simulator ticks in the order of :meth:`Simulator.tick`, at least one.

    After each tick at clock ``t`` it stops when ``t - t0 + dt > max_after_s`` or
    ``t >= stop_at_s`` (the callers' loop tests), and before a tick that would start at or
    after ``no_start_s`` (a schedule change, applied in Python). Events at nodes that need no
    Python are handled here, as :meth:`Simulator._handle_nodes` would: a boarding CAV waits;
    a CAV at its pickup starts boarding; a CAV done boarding turns loaded when its next edge
    is decided here too; a CAV away from its target with a single legal exit takes it; and
    (with ``auto_beta >= 0``) a CAV away from its target that no external controller drives
    takes the autopilot's next hop (:func:`autopilot_in_loop`); a CAV the controller drives is
    marked pending and the loop ends after that tick (recorded). Any other CAV (a drop-off, an
    idle CAV) at a node without a next edge stops the loop after that tick's sensing, before
    its metrics are recorded (the caller handles the node, then records). It also stops when
    the metrics arrays are full (they need room for one record at least). Returns
    ``(ticks done, ARRIVED or BUDGET, teleports, counts, speed)``: the traffic's vehicles per
    edge after the last tick and the speeds used in it.

    The episode's state comes as one tuple per owner, each built per call (a reset or a
    restore may put new arrays in place of the old): ``traffic`` (``traffic_kernels.STATE``),
    ``fleet`` (``fleet.LOOP_STATE``), ``totals`` (:data:`TOTALS`), ``twin``
    (``twin_kernels.STATE``) and ``metrics`` (``metrics.STATE``); ``rng`` is the traffic's
    generator, passed alone (numba types a tuple holding one in Python, slowly).
    """
    ticks0, dt, t0, max_after_s, stop_at_s, no_start_s = clock
    tick_inputs, sensing_inputs, plan, params = inputs
    n_cavs, length, _, _, _, _, _, _ = tick_inputs
    _, _, node_xy, edge_src, edge_dst, _, _ = sensing_inputs
    auto_beta, _, graph = plan
    legal_by_edge = graph[0]
    idle_interval, dwell_s, phase_starts, controlled_phase, controlled_cavs = params
    edge, pos, wait, _, _, _, _, _ = traffic
    next_edge, phase, pickup, dropoff, dwell_until, phase_since, task_pickup, pending = fleet
    odometer, empty_m, idle_next_decision, gain_acc, pickups_acc = totals
    m_time, _, _, _, _, m_n, _ = metrics

    c = n_cavs
    n_veh, n_edges = len(edge), len(length)
    scratch = (np.empty(n_veh, np.int64), np.empty(n_veh))
    counts, speed = np.empty(n_edges, np.int64), np.empty(n_edges)
    entered = np.zeros(c, np.bool_)
    tick_out = (counts, speed, entered)
    moving = np.empty(c, np.bool_)
    empty = np.empty(c, np.bool_)
    e0 = np.empty(c, np.int64)
    p0 = np.empty(c)
    gain = np.zeros(c)
    xy = np.empty((c, 2))
    n_sensors = np.zeros(n_edges, np.int64)
    buf = np.empty(max(n_edges, 1))
    auto = np.empty(c, np.int64)
    teleports = 0
    n_slots = legal_by_edge.shape[1]
    k = 0
    while True:
        if k > 0 and ((ticks0 + k) * dt >= no_start_s or m_n + k >= len(m_time)):
            # a schedule change, or no room for more records
            return k, BUDGET, teleports, counts, speed
        for i in range(c):
            if next_edge[i] < 0:
                wait[i] = 0.0
            e0[i] = edge[i]
            p0[i] = pos[i]
            empty[i] = phase[i] == IDLE or phase[i] == TO_PICKUP
            moving[i] = phase[i] != DWELL
        teleports += traffic_tick(
            1, tick_inputs, traffic, rng, next_edge, moving, tick_out, scratch
        )
        for i in range(c):
            if entered[i]:
                next_edge[i] = -1
                moved = length[e0[i]] - p0[i] + pos[i]
            else:
                moved = pos[i] - p0[i]
            odometer[i] += moved
            empty_m[i] += moved if empty[i] else 0.0
            if entered[i] and phase[i] == IDLE:
                idle_next_decision[i] = 0.0
        t = (ticks0 + k + 1) * dt
        for i in range(c):
            e = edge[i]
            frac = pos[i] / length[e]
            a, b = edge_src[e], edge_dst[e]
            for d in range(2):
                xy[i, d] = node_xy[a, d] + frac * (node_xy[b, d] - node_xy[a, d])
        sense(t, counts, edge[:c], xy, sensing_inputs, twin, gain, n_sensors)
        arrived = False
        n_auto = 0
        n_pending = 0
        for i in range(c):
            gain_acc[i] += gain[i]
            e = edge[i]
            if next_edge[i] >= 0 or pos[i] < length[e]:
                continue
            ph = phase[i]
            if ph == DWELL and t < dwell_until[i] - 1e-9:
                continue  # boarding
            node = edge_dst[e]
            n_legal, only = 0, -1
            for s in range(n_slots):
                if legal_by_edge[e, s] >= 0:
                    n_legal += 1
                    only = max(only, legal_by_edge[e, s])
            if ph == TO_PICKUP and node == pickup[i]:
                until = t + dwell_s
                if t < until - 1e-9:  # the pickup: boarding starts (a zero dwell: Python)
                    task_pickup[i] = t
                    dwell_until[i] = until
                    phase[i] = DWELL
                    phase_since[i] = t
                    pickups_acc[i] += 1
                    continue
            elif (
                ph == DWELL
                and node != dropoff[i]
                and (
                    n_legal == 1
                    or auto_beta >= 0.0
                    and not (controlled_phase[TO_DROPOFF] and controlled_cavs[i])
                )
            ):
                phase[i] = TO_DROPOFF  # boarding over; the next edge below, as for any loaded CAV
                phase_since[i] = t
                ph = TO_DROPOFF
            if (ph == TO_PICKUP and node != pickup[i]) or (ph == TO_DROPOFF and node != dropoff[i]):
                if n_legal == 1:
                    next_edge[i] = only
                    continue
                if controlled_phase[ph] and controlled_cavs[i]:
                    # a decision for the external controller: the loop ends after this tick
                    pending[i] = True
                    n_pending += 1
                    continue
                if auto_beta >= 0.0:
                    auto[n_auto] = i
                    n_auto += 1
                    continue
            arrived = True
        if n_auto > 0 and not autopilot_in_loop(
            auto[:n_auto], t, plan, twin, fleet, edge, idle_next_decision, idle_interval
        ):
            arrived = True  # an AoI outside the table: Python decides
        k += 1
        if arrived:
            return k, ARRIVED, teleports, counts, speed
        record_tick(m_n + k - 1, t, phase_starts, twin, sensing_inputs, counts, metrics, buf)
        if n_pending > 0 or t - t0 + dt > max_after_s or t >= stop_at_s:
            return k, BUDGET, teleports, counts, speed
