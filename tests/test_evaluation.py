"""The evaluator end to end: outputs, schema, policy registry and map, sweep, PoC 2."""

import json
import shutil
import subprocess
import sys

import carshare_baselines  # noqa: F401  fills the registry
import jsonschema
import numpy as np
import pytest

from carshare_env.config import load_config
from carshare_env.evaluation.cli import main
from carshare_env.evaluation.outputs import schema
from carshare_env.evaluation.policy import (
    PolicyError,
    make_policy,
    policy_label,
    register_checkpoint_loader,
)
from carshare_env.evaluation.runner import mean_ci95, policy_assignment, run_jobs

TINY = [
    "--set",
    "horizon_s=240",
    "--set",
    "traffic.phases=[{name: normal, start_s: 0}, {name: congestion, start_s: 120}]",
    "--set",
    "traffic.warmup_s=0",
    "--set",
    "traffic.volume=[]",
    "--set",
    "traffic.incidents=[]",
]


def test_evaluator_end_to_end_writes_every_output(tmp_path):
    out = tmp_path / "eval"
    rc = main(
        [
            "--scenario",
            "paper_campus",
            "--policies",
            "aoi_shortest_path,shortest_path",
            "--seeds",
            "2",
            "--seed-offset",
            "3",
            "--out",
            str(out),
            "--workers",
            "2",
            *TINY,
        ]
    )
    assert rc == 0
    for name in (
        "metrics.json",
        "metrics.csv",
        "timeseries.csv",
        "tasks.csv",
        "summary.md",
        "tasks.png",
        "aoi.png",
        "config.yaml",
        "command.txt",
    ):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    metrics = json.loads((out / "metrics.json").read_text())
    jsonschema.validate(metrics, schema())
    assert metrics["seeds"] == [3, 4]
    assert [p["name"] for p in metrics["phases"]] == ["normal", "congestion"]
    assert set(metrics["policies"]) == {"aoi_shortest_path", "shortest_path"}
    entry = metrics["policies"]["shortest_path"]
    assert len(entry["per_seed"]) == 2 and isinstance(entry["per_seed"][0]["total_tasks"], int)
    lo, hi = entry["total_tasks"]["ci95"]
    assert lo <= entry["total_tasks"]["mean"] <= hi
    assert "Table III" in (out / "summary.md").read_text()
    assert "carshare-evaluate" in (out / "command.txt").read_text()
    rows = (out / "metrics.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * 2 * 2  # header + policies x seeds x phases


def test_in_process_and_worker_pool_agree():
    cfg = load_config("paper_campus", {"horizon_s": 120, "traffic": {"warmup_s": 0}})
    a = run_jobs(cfg, ["shortest_path"], [0, 1], workers=1)
    b = run_jobs(cfg, ["shortest_path"], [0, 1], workers=2)
    assert [r.summary for r in a] == [r.summary for r in b]


def test_mean_ci95_is_a_t_interval():
    assert mean_ci95([2.0]) == {"mean": 2.0, "ci95": [None, None]}  # one seed: no interval
    stat = mean_ci95([1.0, 2.0, 3.0])
    half = 4.302652729911275 * 1.0 / np.sqrt(3)  # t(0.975, 2) * s / sqrt(n)
    assert stat["mean"] == 2.0 and np.allclose(stat["ci95"], [2.0 - half, 2.0 + half])
    assert mean_ci95([float("nan")]) == {"mean": None, "ci95": [None, None]}


def test_duplicate_and_unknown_policies_are_rejected(tmp_path, capsys):
    out = ["--out", str(tmp_path / "out"), "--seeds", "1", "--no-plots", *TINY]
    assert main(["--policies", "random,random", *out]) == 2
    assert "duplicate" in capsys.readouterr().err
    assert main(["--policies", "no_such_policy", *out]) == 2
    assert "no_such_policy" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()  # refused before the folder is made


def test_policy_map_pins_agents():
    cfg = load_config("poc_cooperative")
    assert policy_assignment(cfg, "shortest_path") == {
        "cav_0": "free_flow_shortest_path",
        "cav_1": "shortest_path",
    }
    cfg = load_config("paper_campus", {"evaluation": {"policy_map": {"cav_2": "random"}}})
    assert policy_assignment(cfg, "shortest_path")["cav_2"] == "random"
    from carshare_env.config import ConfigError

    with pytest.raises(ConfigError, match="cav_9"):
        load_config("paper_campus", {"evaluation": {"policy_map": {"cav_9": "random"}}})


def test_policy_map_from_the_command_line(tmp_path):
    out = tmp_path / "pm"
    assert (
        main(
            [
                "--policies",
                "shortest_path",
                "--policy-map",
                "cav_0=random",
                "--seeds",
                "1",
                "--no-plots",
                "--out",
                str(out),
                *TINY,
            ]
        )
        == 0
    )
    assert "cav_0: random" in (out / "config.yaml").read_text()


def test_checkpoint_loader_hook_and_label(tmp_path):
    ckpt = tmp_path / "run_7" / "best_model.fake"
    ckpt.parent.mkdir()
    ckpt.write_text("x")
    with pytest.raises(PolicyError, match="no checkpoint loader"):
        make_policy(str(ckpt))
    register_checkpoint_loader(
        "fake", lambda p: p.suffix == ".fake", lambda p: make_policy("random")
    )
    assert make_policy(str(ckpt)).predict is not None
    assert policy_label(str(ckpt)) == "run_7/best_model"


def test_sweep_writes_json_and_plot(tmp_path):
    out = tmp_path / "sweep"
    assert (
        main(
            [
                "--policies",
                "aoi_shortest_path",
                "--sweep",
                "routing.beta=0,0.05",
                "--seeds",
                "1",
                "--out",
                str(out),
                "--workers",
                "1",
                *TINY,
            ]
        )
        == 0
    )
    data = json.loads((out / "sweep.json").read_text())
    assert data["key"] == "routing.beta" and data["values"] == [0, 0.05]
    for entry in data["entries"]:
        jsonschema.validate({k: v for k, v in entry.items() if k != "value"}, schema())
    assert (out / "sweep.png").stat().st_size > 0


def test_poc2_cooperative_beats_ego():
    cfg = load_config("poc_cooperative")
    res = run_jobs(cfg, ["free_flow_shortest_path", "shortest_path"], [0, 1], workers=1)
    tt = {r.policy: [] for r in res}
    for r in res:
        assert len(r.travel_times_s) == 1  # the rear CAV's one trip
        tt[r.policy] += r.travel_times_s
    assert np.mean(tt["shortest_path"]) < 0.9 * np.mean(tt["free_flow_shortest_path"])


def test_on_demand_evaluation_reports_service(tmp_path):
    out = tmp_path / "od"
    assert (
        main(
            [
                "--scenario",
                "campus_on_demand",
                "--policies",
                "shortest_path",
                "--seeds",
                "1",
                "--no-plots",
                "--out",
                str(out),
                "--set",
                "horizon_s=300",
            ]
        )
        == 0
    )
    metrics = json.loads((out / "metrics.json").read_text())
    jsonschema.validate(metrics, schema())
    assert {"served", "dropped", "waiting", "pickup_wait_mean_s"} <= set(
        metrics["policies"]["shortest_path"]["service"]
    )
    header, *rows = (out / "requests.csv").read_text().splitlines()
    assert header.startswith("policy,seed,request_id,pickup_node,dropoff_node,request_s")
    assert len(rows) == metrics["policies"]["shortest_path"]["service"]["requests"]["mean"]


def test_console_script_lists_policies():
    exe = shutil.which("carshare-evaluate")
    cmd = [exe] if exe else [sys.executable, "-m", "carshare_env.evaluation.cli"]
    out = subprocess.run([*cmd, "--list-policies"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0
    assert "aoi_shortest_path" in out.stdout.split()


def test_baseline_flag_pairs_the_others_with_it(tmp_path, capsys):
    out = tmp_path / "eval"
    rc = main(
        [
            "--scenario",
            "paper_campus",
            "--policies",
            "aoi_shortest_path,shortest_path",
            "--seeds",
            "2",
            "--baseline",
            "shortest_path",
            "--out",
            str(out),
            "--workers",
            "1",
            "--no-plots",
            *TINY,
        ]
    )
    assert rc == 0
    metrics = json.loads((out / "metrics.json").read_text())
    jsonschema.validate(metrics, schema())
    assert metrics["schema_version"] == 2 and metrics["paired"]["baseline"] == "shortest_path"
    assert list(metrics["paired"]["policies"]) == ["aoi_shortest_path"]
    assert "## Paired against shortest_path" in (out / "summary.md").read_text()
    assert (
        main(
            [
                "--scenario",
                "paper_campus",
                "--policies",
                "shortest_path",
                "--baseline",
                "random",
                "--out",
                str(tmp_path / "bad"),
                *TINY,
            ]
        )
        == 2
    )
    assert "--baseline 'random' is not one of the evaluated policies" in capsys.readouterr().err
