"""Paired statistics over seeds: what a reader needs to tell two policies apart.

Every policy is run on the same seeds, so seed ``s`` of policy A and seed ``s`` of the
baseline B saw the same background traffic (common random numbers). The statistics here
use that pairing:

- the mean paired difference ``mean_s (A_s - B_s)`` with a 95 % **percentile bootstrap**
  interval (``scipy.stats.bootstrap``, :data:`RESAMPLES` resamples of the seeds, a generator
  seeded with :data:`RNG_SEED` for every statistic, so the same inputs give the same numbers);
- the relative change ``mean(A) / mean(B) - 1`` (a ratio of means), bootstrapped on the
  seeds jointly;
- win / tie / loss counts per seed, in the metric's direction (:data:`DIRECTIONS`), and the
  paired probability of improvement ``(wins + ties / 2) / n``;
- the normalised delivery score ``(mean(A) - mean(R0)) / (mean(R1) - mean(R0))`` of a task
  (R0 = the tuned rule scores 0, R1 = the perfect-information reference scores 1), from
  task-level means, its interval bootstrapped by resampling seeds jointly over A, R0, R1;
- across tasks, the interquartile mean (IQM) of the per-seed normalised scores, with a
  stratified bootstrap (seeds resampled within each task).

Edge cases never give NaN: fewer than 2 paired seeds give the point value and no interval
(``None``); data without spread (every paired difference equal) give the point value, the
point as its interval, and a note.

The percentile bootstrap is the plain one: with very few seeds (5) it is too narrow (it
cannot see beyond the seeds it has), so read it with the seed count beside it.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
from scipy import stats

SCHEMA_VERSION = (
    2  # metrics.json: 1 had no version key; 2 adds paired, normalised_score, no interval for 1 seed
)
CONFIDENCE = 0.95
RESAMPLES = 10_000
RNG_SEED = 0
METHOD = "percentile"

# metric -> which way is better ("higher", "lower", or "none": reported without a winner)
DIRECTIONS: dict[str, str] = {
    "throughput_tasks_per_min": "higher",
    "peak_mean_aoi_s": "lower",
    "mean_aoi_s": "lower",
    "total_tasks": "higher",
    "mean_task_time_s": "lower",
    "mean_travel_time_s": "lower",
    "empty_km": "lower",
    "requests": "none",
    "served": "higher",
    "dropped": "lower",
    "waiting": "lower",
    "pickup_wait_mean_s": "lower",
    "pickup_wait_p95_s": "lower",
    "in_vehicle_mean_s": "lower",
    "in_vehicle_p95_s": "lower",
}

# the normalised delivery score's references: the tuned rule (0) and the same rule on a twin
# that sees every edge every tick (1); on a task, aoi_shortest_path runs with the tuned beta
SCORE_ZERO = "aoi_shortest_path"
SCORE_ONE = "perfect_info_aoi_shortest_path"
SCORE_METRIC = "total_tasks"

BRACKETS = (
    f"Brackets in the paired tables: the {100 * CONFIDENCE:.0f} % {METHOD} bootstrap interval over"
    f" seeds ({RESAMPLES:,} resamples of the seeds, generator seed {RNG_SEED}); n/a with fewer than"
    " 2 seeds."
)


def method() -> dict[str, Any]:
    """How the intervals were computed (stored in ``metrics.json``)."""
    return {
        "interval": f"{METHOD} bootstrap",
        "confidence": CONFIDENCE,
        "resamples": RESAMPLES,
        "rng_seed": RNG_SEED,
        "resampling_unit": "seed",
    }


def _bootstrap(
    data: tuple[np.ndarray, ...], statistic: Callable, paired: bool = True
) -> list[float] | None:
    """The percentile interval of ``statistic`` (vectorised over ``axis=-1``), or None if not
    finite."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = stats.bootstrap(
            data,
            statistic,
            n_resamples=RESAMPLES,
            vectorized=True,
            paired=paired,
            confidence_level=CONFIDENCE,
            method=METHOD,
            rng=np.random.default_rng(RNG_SEED),
            axis=-1,
        )
    lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
    return [lo, hi] if np.isfinite(lo) and np.isfinite(hi) else None


def _finite_pairs(
    baseline: Sequence[float | None], policy: Sequence[float | None]
) -> tuple[np.ndarray, np.ndarray]:
    b = np.array([np.nan if v is None else v for v in baseline], dtype=np.float64)
    p = np.array([np.nan if v is None else v for v in policy], dtype=np.float64)
    ok = np.isfinite(b) & np.isfinite(p)
    return b[ok], p[ok]


def _mean(x: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(x, axis=axis)


def _mean_diff(b: np.ndarray, p: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(p, axis=axis) - np.mean(b, axis=axis)


def _ratio_minus_one(b: np.ndarray, p: np.ndarray, axis: int = -1) -> np.ndarray:
    mb = np.mean(b, axis=axis)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.mean(p, axis=axis) / mb - 1.0


def paired_difference(
    baseline: Sequence[float | None], policy: Sequence[float | None], direction: str = "higher"
) -> dict[str, Any]:
    """Policy against baseline on the same seeds (index ``i`` of both = one seed).

    Seeds where either value is missing (None or NaN, e.g. no task in a phase) are left out;
    ``n`` counts the pairs used.
    """
    if direction not in ("higher", "lower", "none"):
        raise ValueError(f"direction must be 'higher', 'lower' or 'none', got {direction!r}")
    if len(baseline) != len(policy):
        raise ValueError(
            f"paired values need the same seeds: {len(baseline)} baseline vs {len(policy)} policy"
            " values"
        )
    b, p = _finite_pairs(baseline, policy)
    n = len(b)
    out: dict[str, Any] = {
        "n": n,
        "direction": direction,
        "baseline_mean": None,
        "policy_mean": None,
        "mean_diff": None,
        "ci95": None,
        "relative_change": None,
        "relative_ci95": None,
        "wins": None,
        "ties": None,
        "losses": None,
        "prob_improvement": None,
        "prob_improvement_ci95": None,
        "note": None,
    }
    if n == 0:
        out["note"] = "no seed with a value for both policies"
        return out
    d = p - b
    notes = []
    out.update(
        baseline_mean=float(b.mean()), policy_mean=float(p.mean()), mean_diff=float(d.mean())
    )
    mb = float(b.mean())
    if mb != 0.0:
        out["relative_change"] = float(p.mean() / mb - 1.0)
    else:
        notes.append("relative change undefined: the baseline mean is 0")
    if direction != "none":
        scale = max(1.0, float(np.max(np.abs(np.concatenate([b, p])))))
        tie = np.abs(d) <= 1e-9 * scale
        better = (d > 0) if direction == "higher" else (d < 0)
        score = np.where(tie, 0.5, better.astype(np.float64))  # per seed: 1 win, 1/2 tie, 0 loss
        out.update(
            wins=int((better & ~tie).sum()),
            ties=int(tie.sum()),
            losses=int((~better & ~tie).sum()),
            prob_improvement=float(score.mean()),
        )
    if n < 2:
        notes.append("one paired seed: no interval")
        out["note"] = "; ".join(notes)
        return out
    if np.ptp(d) == 0.0:  # the bootstrap would only return the point (scipy warns on such data)
        out["ci95"] = [float(d[0]), float(d[0])]
        notes.append("all paired differences equal: the interval is the point")
    else:
        out["ci95"] = _bootstrap((b, p), _mean_diff)
    if out["relative_change"] is not None:
        if np.ptp(b) == 0.0 and np.ptp(p) == 0.0:
            out["relative_ci95"] = [out["relative_change"], out["relative_change"]]
        else:
            out["relative_ci95"] = _bootstrap((b, p), _ratio_minus_one)
            if out["relative_ci95"] is None:
                notes.append(
                    "relative interval undefined: some resamples have a baseline mean of 0"
                )
    if direction != "none":
        if np.ptp(score) == 0.0:
            out["prob_improvement_ci95"] = [out["prob_improvement"], out["prob_improvement"]]
        else:
            out["prob_improvement_ci95"] = _bootstrap((score,), _mean)
    out["note"] = "; ".join(notes) or None
    return out


# ---------------------------------------------------------------------- over a metrics.json


def _per_seed(entry: Mapping, seeds: Sequence[int]) -> dict[int, Mapping]:
    rows = {int(r["seed"]): r for r in entry["per_seed"]}
    return {s: rows.get(s, {}) for s in seeds}


def _metric_series(entry: Mapping, seeds: Sequence[int]) -> dict[tuple[str, ...], list]:
    """(section..., metric) -> values in seed order, from a policy's ``per_seed`` rows."""
    rows = _per_seed(entry, seeds)
    out: dict[tuple[str, ...], list] = {}
    for s in seeds:
        row = rows[s]
        for ph, vals in row.get("phases", {}).items():
            for k, v in vals.items():
                out.setdefault(("phases", ph, k), []).append(v)
        for k in ("total_tasks", "mean_task_time_s", "mean_travel_time_s", "empty_km"):
            if k in row:
                out.setdefault((k,), []).append(row[k])
        for k, v in row.get("service", {}).items():
            out.setdefault(("service", k), []).append(v)
    return {k: v for k, v in out.items() if len(v) == len(seeds)}


def paired_section(metrics: Mapping, baseline: str) -> dict[str, Any] | None:
    """The ``paired`` block of ``metrics.json``: every other policy against ``baseline``, per
    phase and metric and for the totals (None with one policy)."""
    policies = metrics["policies"]
    if baseline not in policies:
        raise ValueError(
            f"baseline {baseline!r} is not among the evaluated policies {list(policies)}"
        )
    if len(policies) < 2:
        return None
    seeds = [int(s) for s in metrics["seeds"]]
    base = _metric_series(policies[baseline], seeds)
    out: dict[str, Any] = {
        "baseline": baseline,
        "difference": "policy - baseline, per seed",
        **method(),
        "directions": {},
        "policies": {},
    }
    for name, entry in policies.items():
        if name == baseline:
            continue
        series = _metric_series(entry, seeds)
        block: dict[str, Any] = {}
        for key, b_vals in base.items():
            if key not in series:
                continue
            metric = key[-1]
            direction = DIRECTIONS.get(metric, "none")
            out["directions"][metric] = direction
            node = block
            for part in key[:-1]:
                node = node.setdefault(part, {})
            node[metric] = paired_difference(b_vals, series[key], direction)
        out["policies"][name] = block
    return out


def _ratio_of_gaps(p: np.ndarray, z: np.ndarray, o: np.ndarray, axis: int = -1) -> np.ndarray:
    mz = np.mean(z, axis=axis)
    with np.errstate(divide="ignore", invalid="ignore"):
        return (np.mean(p, axis=axis) - mz) / (np.mean(o, axis=axis) - mz)


def _joint_resamples(n: int, rng: np.random.Generator) -> np.ndarray:
    return rng.integers(0, n, size=(RESAMPLES, n))  # (RESAMPLES, n) seed indices


def _percentile_finite(values: np.ndarray) -> tuple[list[float] | None, int]:
    """The percentile interval of the finite values, and how many resamples were not finite."""
    finite = values[np.isfinite(values)]
    dropped = int(len(values) - len(finite))
    if len(finite) == 0:
        return None, dropped
    alpha = (1.0 - CONFIDENCE) / 2.0
    lo, hi = np.percentile(finite, [100 * alpha, 100 * (1 - alpha)])
    return [float(lo), float(hi)], dropped


def normalised_score(
    policy: Sequence[float], zero: Sequence[float], one: Sequence[float]
) -> dict[str, Any]:
    """The normalised score of ``policy`` on one task: 0 = the ``zero`` reference's mean, 1 = the
    ``one`` reference's, all on the same seeds (index i = one seed).

    ``score`` is None ("n/a") where the references' paired gap ``one - zero`` has an interval
    that includes 0 (or fewer than 2 seeds): the scale is then not known. The interval
    resamples the seeds jointly (the same seeds for the policy and both references); resamples
    whose gap is 0 are dropped and counted in ``note``.
    """
    p, z, o = (np.asarray(x, dtype=np.float64) for x in (policy, zero, one))
    if not (len(p) == len(z) == len(o)):
        raise ValueError(
            f"normalised score needs the same seeds: {len(p)}, {len(z)}, {len(o)} values"
        )
    gap = paired_difference(z, o, "higher")
    out: dict[str, Any] = {
        "score": None,
        "ci95": None,
        "gap": gap["mean_diff"],
        "gap_ci95": gap["ci95"],
        "n": len(p),
        "note": None,
    }
    if gap["ci95"] is None:
        out["note"] = "n/a: fewer than 2 seeds, the reference gap has no interval"
        return out
    if gap["ci95"][0] <= 0.0 <= gap["ci95"][1]:
        out["note"] = "n/a: the interval of the references' gap includes 0"
        return out
    out["score"] = float(_ratio_of_gaps(p, z, o))
    idx = _joint_resamples(len(p), np.random.default_rng(RNG_SEED))
    ci, dropped = _percentile_finite(_ratio_of_gaps(p[idx], z[idx], o[idx]))
    out["ci95"] = ci
    if dropped:
        out["note"] = (
            f"{dropped} of {RESAMPLES} resamples had a zero reference gap and were dropped"
        )
    return out


def score_section(
    metrics: Mapping, zero: str = SCORE_ZERO, one: str = SCORE_ONE, metric: str = SCORE_METRIC
) -> dict[str, Any] | None:
    """The ``normalised_score`` block of ``metrics.json`` (None unless both references ran)."""
    policies = metrics["policies"]
    if zero not in policies or one not in policies:
        return None
    seeds = [int(s) for s in metrics["seeds"]]
    series = {name: _metric_series(entry, seeds)[(metric,)] for name, entry in policies.items()}
    return {
        "metric": metric,
        "zero": zero,
        "one": one,
        "from": "task-level means",
        **method(),
        "resampling": "seeds jointly (policy and both references)",
        "policies": {
            name: normalised_score(v, series[zero], series[one]) for name, v in series.items()
        },
    }


def add_statistics(
    metrics: dict, baseline: str | None = None, zero: str = SCORE_ZERO, one: str = SCORE_ONE
) -> dict:
    """Add ``paired`` (every policy against ``baseline``, default the first) and, when both
    score references ran, ``normalised_score`` to a ``metrics.json`` document; returns it."""
    if not metrics["policies"]:
        return metrics
    baseline = baseline if baseline is not None else next(iter(metrics["policies"]))
    paired = paired_section(metrics, baseline)
    if paired is not None:
        metrics["paired"] = paired
    score = score_section(metrics, zero, one)
    if score is not None:
        metrics["normalised_score"] = score
    return metrics


def iqm(values: np.ndarray, axis: int = -1) -> np.ndarray:
    """The interquartile mean: the mean of the middle 50 % (``scipy.stats.trim_mean``, 25 % cut
    each side)."""
    return stats.trim_mean(values, 0.25, axis=axis)


def _stratified_iqm(
    tasks: Sequence[Sequence[Sequence[float]]], per_seed: Callable[..., np.ndarray], zero_note: str
) -> dict[str, Any]:
    """The IQM of ``per_seed(*task)`` pooled over every (task, seed), with a stratified
    percentile bootstrap: each task's seeds resampled on their own, jointly over its arrays."""
    arrays = [tuple(np.asarray(x, dtype=np.float64) for x in t) for t in tasks]
    if not arrays:
        return {"iqm": None, "ci95": None, "tasks": 0, "note": "no task"}

    def pooled(
        groups,
    ):  # per task a tuple of (..., n_task) arrays -> (...) IQM over the pooled values
        with np.errstate(divide="ignore", invalid="ignore"):
            return iqm(np.concatenate([per_seed(*g) for g in groups], axis=-1))

    point = float(pooled(arrays))
    if any(len(t[0]) < 2 for t in arrays):
        return {
            "iqm": point,
            "ci95": None,
            "tasks": len(arrays),
            "note": "a task with fewer than 2 seeds: no interval",
        }
    rng = np.random.default_rng(RNG_SEED)
    resampled = [
        tuple(x[idx] for x in t) for t in arrays for idx in [_joint_resamples(len(t[0]), rng)]
    ]
    ci, dropped = _percentile_finite(pooled(resampled))
    note = f"{dropped} of {RESAMPLES} resamples {zero_note} and were dropped" if dropped else None
    return {"iqm": point, "ci95": ci, "tasks": len(arrays), "note": note}


def _score_per_seed(p: np.ndarray, z: np.ndarray, o: np.ndarray) -> np.ndarray:
    mz = z.mean(axis=-1, keepdims=True)
    return (p - mz) / (o.mean(axis=-1, keepdims=True) - mz)


def _relative_per_seed(p: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (p - b) / b.mean(axis=-1, keepdims=True)


def iqm_normalised_scores(
    tasks: Sequence[tuple[Sequence[float], Sequence[float], Sequence[float]]],
) -> dict[str, Any]:
    """IQM across tasks of the per-seed normalised scores of one policy.

    ``tasks``: per task (policy, zero, one) values on that task's seeds. Per seed the score is
    ``(x_s - mean(zero)) / (mean(one) - mean(zero))`` with the task's means (so a task's mean
    score is its normalised score); the IQM pools every (task, seed) score. The interval is a
    stratified bootstrap: seeds resampled within each task, jointly for the policy and the
    references, the task's means re-estimated in each resample.
    """
    return _stratified_iqm(tasks, _score_per_seed, "had a zero reference gap")


def iqm_relative_differences(
    tasks: Sequence[tuple[Sequence[float], Sequence[float]]],
) -> dict[str, Any]:
    """IQM across tasks of the per-seed paired differences relative to the baseline's task mean,
    ``(x_s - b_s) / mean(b)`` (a task's mean of them is its relative change, a ratio of means);
    ``tasks``: per task (policy, baseline) on the same seeds. Stratified bootstrap as above."""
    return _stratified_iqm(tasks, _relative_per_seed, "had a zero baseline mean")


def fmt_interval(ci: Sequence[float] | None, digits: int, signed: bool = False) -> str:
    if ci is None:
        return "n/a"
    sign = "+" if signed else ""
    return f"[{ci[0]:{sign}.{digits}f}, {ci[1]:{sign}.{digits}f}]"


def fmt_value(x: float | None, digits: int, signed: bool = False) -> str:
    if x is None:
        return "n/a"
    return f"{x:+.{digits}f}" if signed else f"{x:.{digits}f}"
