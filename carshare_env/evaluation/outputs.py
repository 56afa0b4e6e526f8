"""Evaluation outputs: metrics.json (+ its JSON Schema), CSVs, summary.md and the figures."""

from __future__ import annotations

import csv
import importlib.resources
import json
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from carshare_env.config import CarShareConfig
from carshare_env.evaluation.policy import policy_label
from carshare_env.evaluation.runner import EpisodeResult, mean_ci95
from carshare_env.evaluation.stats import BRACKETS, fmt_interval, fmt_value

# The paper's Tables III and IV (delivery rate, peak spatial mean AoI per phase).
PAPER = {
    "proposal": {
        "throughput_tasks_per_min": [0.53, 0.33, 0.48],
        "peak_mean_aoi_s": [24.7, 49.4, 49.8],
    },
    "conventional": {
        "throughput_tasks_per_min": [0.53, 0.30, 0.32],
        "peak_mean_aoi_s": [24.4, 64.2, 50.9],
    },
}


def schema() -> dict:
    """The JSON Schema of ``metrics.json``."""
    text = (
        importlib.resources.files("carshare_env") / "evaluation" / "metrics.schema.json"
    ).read_text()
    return json.loads(text)


def _fmt(stat: dict, digits: int) -> str:
    if stat["mean"] is None:
        return "n/a"
    lo, hi = stat["ci95"]
    if lo is None:
        return f"{stat['mean']:.{digits}f} [n/a]"
    return f"{stat['mean']:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


# (metric, label, digits) of the paired tables, phase metrics first
PAIRED_ROWS = (
    ("throughput_tasks_per_min", "tasks/min", 2),
    ("peak_mean_aoi_s", "peak mean AoI [s]", 1),
    ("mean_aoi_s", "mean AoI [s]", 1),
)
PAIRED_TOTALS = (
    ("total_tasks", "total tasks", 1),
    ("mean_task_time_s", "mean task time [s]", 1),
    ("mean_travel_time_s", "mean travel time [s]", 1),
    ("empty_km", "empty km", 2),
)


def _paired_row(label: str, st: dict, digits: int) -> str:
    diff = (
        f"{fmt_value(st['mean_diff'], digits, signed=True)}"
        f" {fmt_interval(st['ci95'], digits, signed=True)}"
    )
    rel = st["relative_change"]
    rel_ci = st["relative_ci95"]
    rel_txt = (
        "n/a"
        if rel is None
        else f"{100 * rel:+.1f} % "
        + ("[n/a]" if rel_ci is None else f"[{100 * rel_ci[0]:+.1f}, {100 * rel_ci[1]:+.1f}]")
    )
    wtl = "–" if st["wins"] is None else f"{st['wins']}/{st['ties']}/{st['losses']}"
    prob = "–" if st["prob_improvement"] is None else f"{st['prob_improvement']:.2f}"
    return (
        f"| {label} | {st['direction']} | {fmt_value(st['baseline_mean'], digits)} |"
        f" {fmt_value(st['policy_mean'], digits)} | {diff} | {rel_txt} | {wtl} | {prob} |"
        f" {st['note'] or ''} |"
    )


def paired_markdown(paired: dict, phases: Sequence[str]) -> list[str]:
    """The paired tables of summary.md: every policy against the baseline, seed by seed."""
    lines = [
        f"## Paired against {paired['baseline']} (policy − baseline on the same seeds)",
        "",
        BRACKETS,
        "`better`: the direction of an improvement; W/T/L: seeds won / tied / lost; P(better): the"
        " paired probability of improvement, (W + T/2) / n.",
        "",
    ]
    for name, block in paired["policies"].items():
        lines += [
            f"### {name}",
            "",
            "| metric | better | baseline | policy | difference [95 % CI] |"
            " relative change [95 % CI] | W/T/L | P(better) | note |",
            "|---" * 9 + "|",
        ]
        for ph in phases:
            for key, label, digits in PAIRED_ROWS:
                st = block.get("phases", {}).get(ph, {}).get(key)
                if st is not None:
                    lines.append(_paired_row(f"{label}: {ph}", st, digits))
        for key, label, digits in PAIRED_TOTALS:
            if key in block:
                lines.append(_paired_row(label, block[key], digits))
        for key, st in block.get("service", {}).items():
            lines.append(_paired_row(f"service: {key}", st, 1))
        lines.append("")
    return lines


def score_markdown(score: dict) -> list[str]:
    lines = [
        f"## Normalised delivery score ({score['zero']} = 0, {score['one']} = 1)",
        "",
        f"From the task-level means of {score['metric']}; brackets: the 95 % {score['interval']}"
        f" interval ({score['resamples']:,} joint resamples of the seeds); n/a where the"
        " references' gap has an interval that includes 0.",
        "",
        "| policy | score [95 % CI] | note |",
        "|---|---|---|",
    ]
    for name, st in score["policies"].items():
        lines.append(
            f"| {name} | {fmt_value(st['score'], 2)}"
            f" {fmt_interval(st['ci95'], 2) if st['score'] is not None else ''} |"
            f" {st['note'] or ''} |"
        )
    return lines + [""]


def summary_markdown(metrics: dict, paper_reference: bool = False) -> str:
    """The paper's Tables III and IV for the evaluated policies (mean [95 % CI] over seeds), then
    the paired comparison against the baseline. ``paper_reference``: add the paper's rows
    (the scenario's ``evaluation.paper_reference``)."""
    phases = [p["name"] for p in metrics["phases"]]
    lines = [
        f"# {metrics['scenario']}: seeds {metrics['seeds'][0]}..{metrics['seeds'][-1]}"
        f" ({len(metrics['seeds'])})",
        "",
        "Brackets in the per-policy tables: the 95 % t-interval of the mean over seeds (n/a with"
        " one seed).",
        "",
    ]
    for key, title, digits in (
        ("throughput_tasks_per_min", "Delivery rate [tasks/min] (Table III)", 2),
        ("peak_mean_aoi_s", "Peak spatial mean AoI [s] (Table IV)", 1),
    ):
        lines += [
            f"## {title}",
            "",
            "| policy | " + " | ".join(phases) + " |",
            "|---" * (len(phases) + 1) + "|",
        ]
        for name, entry in metrics["policies"].items():
            lines.append(
                f"| {name} | "
                + " | ".join(_fmt(entry["phases"][p][key], digits) for p in phases)
                + " |"
            )
        if paper_reference:
            for label, vals in PAPER.items():
                lines.append(
                    f"| paper: {label} | " + " | ".join(f"{v:g}" for v in vals[key]) + " |"
                )
        lines.append("")
    lines += [
        "## Totals",
        "",
        "| policy | total tasks | mean task time [s] | mean travel time [s] | empty km |",
        "|---|---|---|---|---|",
    ]
    for name, e in metrics["policies"].items():
        lines.append(
            f"| {name} | {_fmt(e['total_tasks'], 1)} | {_fmt(e['mean_task_time_s'], 1)} |"
            f" {_fmt(e['mean_travel_time_s'], 1)} | {_fmt(e['empty_km'], 2)} |"
        )
    services = {n: e["service"] for n, e in metrics["policies"].items() if "service" in e}
    if services:
        keys = list(next(iter(services.values())))
        lines += [
            "",
            "## Service (on demand)",
            "",
            "| policy | " + " | ".join(keys) + " |",
            "|---" * (len(keys) + 1) + "|",
        ]
        for name, svc in services.items():
            lines.append(f"| {name} | " + " | ".join(_fmt(svc[k], 1) for k in keys) + " |")
    if metrics.get("paired"):
        lines += [""] + paired_markdown(metrics["paired"], phases)
    if metrics.get("normalised_score"):
        lines += [""] + score_markdown(metrics["normalised_score"])
    return "\n".join(lines).rstrip("\n") + "\n"


def write_csvs(out: Path, metrics: dict, results: Sequence[EpisodeResult]) -> None:
    phases = [p["name"] for p in metrics["phases"]]
    with open(out / "metrics.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
                "policy",
                "seed",
                "phase",
                "throughput_tasks_per_min",
                "peak_mean_aoi_s",
                "mean_aoi_s",
                "tasks",
            ]
        )
        for r in results:
            for p in phases:
                s = r.summary["phases"].get(p, {})
                w.writerow(
                    [
                        r.policy,
                        r.seed,
                        p,
                        s.get("tasks_per_min"),
                        s.get("peak_mean_aoi_s"),
                        s.get("mean_aoi_s"),
                        s.get("tasks"),
                    ]
                )
    with open(out / "timeseries.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["policy", "seed", "t_s", "phase", "mean_aoi_s", "tasks_completed"])
        for r in results:
            ts = r.timeseries
            for t, ph, aoi, n in zip(
                ts["time_s"], ts["phase"], ts["mean_aoi_s"], ts["tasks_completed"]
            ):
                w.writerow(
                    [
                        r.policy,
                        r.seed,
                        f"{t:g}",
                        phases[ph] if ph < len(phases) else ph,
                        f"{aoi:.3f}",
                        n,
                    ]
                )
    with_requests = [r for r in results if r.requests is not None]
    if with_requests:
        cols = list(with_requests[0].requests)
        with open(out / "requests.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["policy", "seed", *cols])
            for r in with_requests:
                for i in range(len(r.requests["request_id"])):
                    w.writerow([r.policy, r.seed, *(r.requests[c][i] for c in cols)])
    write_disruptions_csv(out, results)
    with open(out / "tasks.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["policy", "seed", "cav", "start_s", "pickup_s", "dropoff_s", "phase"])
        for r in results:
            t = r.tasks
            for i in range(len(t["cav"])):
                w.writerow(
                    [
                        r.policy,
                        r.seed,
                        t["cav"][i],
                        t["start_s"][i],
                        t["pickup_s"][i],
                        t["dropoff_s"][i],
                        phases[t["phase"][i]],
                    ]
                )


DISRUPTION_COLUMNS = (
    "seed",
    "kind",
    "index",
    "start_s",
    "end_s",
    "edges",
    "jam_fraction",
    "speed_factor",
    "capacity_factor",
    "center",
    "radius_m",
    "vehicles",
    "rsu",
)


def write_disruptions_csv(out: Path, results: Sequence[EpisodeResult]) -> None:
    """disruptions.csv: what each seed drew (the same for every policy; edges as ``u>v`` joined
    by spaces). Written only when something was drawn."""
    seen: dict[int, list[dict]] = {}
    for r in results:
        seen.setdefault(r.seed, r.disruptions)
    if not any(seen.values()):
        return
    with open(out / "disruptions.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(DISRUPTION_COLUMNS)
        for seed in sorted(seen):
            for rec in seen[seed]:
                row = {
                    **rec,
                    "seed": seed,
                    "edges": " ".join(f"{u}>{v}" for u, v in rec.get("edges", [])),
                }
                w.writerow([row.get(c, "") for c in DISRUPTION_COLUMNS])


def _band(series: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = min(len(s) for s in series)
    arr = np.stack([s[:n] for s in series])
    return arr.mean(0), np.percentile(arr, 2.5, axis=0), np.percentile(arr, 97.5, axis=0)


def plot_timeseries(out: Path, metrics: dict, results: Sequence[EpisodeResult]) -> list[Path]:
    """tasks.png (cumulative tasks) and aoi.png (spatial mean AoI): mean and 95 % band over
    seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    for key, fname, ylabel, title in (
        ("tasks_completed", "tasks.png", "completed tasks", "Total delivery tasks"),
        ("mean_aoi_s", "aoi.png", "spatial mean AoI [s]", "Spatial average AoI"),
    ):
        fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
        for name in metrics["policies"]:
            runs = [r for r in results if r.policy == name]
            t = np.asarray(runs[0].timeseries["time_s"]) / 60.0
            mean, lo, hi = _band([np.asarray(r.timeseries[key], dtype=float) for r in runs])
            n = len(mean)
            ax.plot(t[:n], mean, label=name)
            ax.fill_between(t[:n], lo, hi, alpha=0.2)
        for ph in metrics["phases"][1:]:
            ax.axvline(ph["start_s"] / 60.0, color="grey", ls="--", lw=0.8)
        for ph in metrics["phases"]:
            ax.text(
                (ph["start_s"] + ph["end_s"]) / 120.0,
                0.98,
                ph["name"],
                ha="center",
                va="top",
                fontsize=8,
                color="grey",
                transform=ax.get_xaxis_transform(),
            )
        ax.set_xlabel("time [min]")
        ax.set_ylabel(ylabel)
        ax.set_title(
            f"{title} ({metrics['scenario']}, {len(metrics['seeds'])} seeds, mean and 95 % band)",
            fontsize=9,
        )
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / fname)
        plt.close(fig)
        files.append(out / fname)
    return files


def write_run_info(out: Path, cfg: CarShareConfig, argv: Sequence[str] | None) -> None:
    """The resolved config and the command line, so the run can be repeated."""
    (out / "config.yaml").write_text(yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False))
    (out / "command.txt").write_text(" ".join(argv if argv is not None else sys.argv) + "\n")


def write_all(
    out: Path,
    cfg: CarShareConfig,
    metrics: dict,
    results: Sequence[EpisodeResult],
    argv: Sequence[str] | None = None,
    plots: bool = True,
) -> None:
    out.mkdir(parents=True, exist_ok=True)
    write_run_info(out, cfg, argv)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    write_csvs(out, metrics, results)
    (out / "summary.md").write_text(summary_markdown(metrics, cfg.evaluation.paper_reference))
    if plots:
        plot_timeseries(out, metrics, results)


def plot_sweep(out: Path, key: str, values: Sequence[Any], entries: Sequence[dict]) -> Path:
    """sweep.png: per-phase throughput and peak mean AoI against the swept value."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), dpi=110)
    x = np.asarray(values, dtype=float)
    phases = [p["name"] for p in entries[0]["phases"]]
    for name in entries[0]["policies"]:
        for ax, metric, label in (
            (axes[0], "throughput_tasks_per_min", "tasks/min"),
            (axes[1], "peak_mean_aoi_s", "peak spatial mean AoI [s]"),
        ):
            for ph in phases:
                stats_ = [e["policies"][name]["phases"][ph][metric] for e in entries]
                y = np.array([s["mean"] if s["mean"] is not None else np.nan for s in stats_])
                lo = np.array(
                    [s["ci95"][0] if s["ci95"][0] is not None else np.nan for s in stats_]
                )
                hi = np.array(
                    [s["ci95"][1] if s["ci95"][1] is not None else np.nan for s in stats_]
                )
                ax.errorbar(
                    x, y, yerr=[y - lo, hi - y], marker="o", capsize=3, label=f"{name}: {ph}"
                )
                ax.set_xlabel(key)
                ax.set_ylabel(label)
    axes[0].legend(fontsize=7)
    fig.suptitle(
        f"{entries[0]['scenario']}: sweep of {key} ({len(entries[0]['seeds'])} seeds, mean and"
        " 95 % CI)",
        fontsize=9,
    )
    fig.tight_layout()
    path = out / "sweep.png"
    fig.savefig(path)
    plt.close(fig)
    return path


def _file_name(text: str) -> str:
    """A policy label as a file name (a checkpoint path keeps only safe characters)."""
    return re.sub(r"[^A-Za-z0-9_.=-]+", "_", text).strip("_") or "policy"


def video_stem(out: Path, policy: str, seed: int) -> Path:
    """``<out>/videos/<policy>_seed<k>`` (the writer adds .mp4, or .gif without an encoder)."""
    return Path(out) / "videos" / f"{_file_name(policy_label(policy))}_seed{int(seed)}"


def side_by_side_stem(out: Path, seed: int) -> Path:
    """``<out>/videos/side_by_side_seed<k>``."""
    return Path(out) / "videos" / f"side_by_side_seed{int(seed)}"


__all__ = [
    "mean_ci95",
    "paired_markdown",
    "plot_sweep",
    "schema",
    "side_by_side_stem",
    "summary_markdown",
    "video_stem",
    "write_all",
]
