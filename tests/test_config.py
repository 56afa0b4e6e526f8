"""Configuration: shipped scenarios, deep-merged overrides, errors naming the field, packaging."""

from __future__ import annotations

import glob
import importlib.resources
import math
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from carshare_env.config import (
    CarShareConfig,
    ConfigError,
    build_config,
    config_fields,
    deep_merge,
    load_config,
    parse_set,
    read_scenario,
    scenario_names,
)
from carshare_env.core.simulator import Simulator

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

REPO = Path(__file__).resolve().parents[1]
SHIPPED = ("paper_campus", "grid_small", "city_large")


# ---------------------------------------------------------------------- loading and merging


def test_shipped_scenarios_are_listed():
    assert set(SHIPPED) <= set(scenario_names())


@pytest.mark.parametrize("name", sorted(set(SHIPPED) | set(scenario_names())))
def test_every_shipped_scenario_loads(name):
    cfg = load_config(name)
    assert isinstance(cfg, CarShareConfig)
    assert cfg.name == name
    assert cfg.horizon_s > 0


def test_override_deep_merges():
    base = load_config("paper_campus")
    cfg = load_config("paper_campus", {"traffic": {"dt_s": 0.5}})
    assert cfg.traffic.dt_s == 0.5
    # the other traffic fields keep the scenario's values, not the model defaults
    assert cfg.traffic.phases == base.traffic.phases and len(cfg.traffic.phases) == 3
    assert cfg.traffic.incidents == base.traffic.incidents and len(cfg.traffic.incidents) == 1
    assert cfg.traffic.n_vehicles == base.traffic.n_vehicles
    assert cfg.sensing == base.sensing and cfg.demand == base.demand


def test_override_replaces_lists():
    cfg = load_config("paper_campus", {"traffic": {"phases": [{"name": "all", "start_s": 0}]}})
    assert [p.name for p in cfg.traffic.phases] == ["all"]


def test_deep_merge_does_not_touch_its_inputs():
    base = {"a": {"b": 1, "c": [1, 2]}}
    over = {"a": {"b": 2}}
    out = deep_merge(base, over)
    assert out == {"a": {"b": 2, "c": [1, 2]}}
    out["a"]["c"].append(3)
    assert base == {"a": {"b": 1, "c": [1, 2]}} and over == {"a": {"b": 2}}


def test_load_config_accepts_config_mapping_path_and_none(tmp_path):
    cfg = load_config("paper_campus")
    assert load_config(cfg) == cfg
    assert load_config(cfg, {"routing": {"beta": 0.1}}).routing.beta == 0.1
    assert load_config(None).name == "custom"
    assert load_config({"horizon_s": 60}).horizon_s == 60
    path = tmp_path / "mine.yaml"
    path.write_text("horizon_s: 90\nfleet: {n_cavs: 2}\n")
    cfg = load_config(path)
    assert (cfg.name, cfg.horizon_s, cfg.fleet.n_cavs) == ("mine", 90, 2)
    assert load_config(str(path)).name == "mine"


def test_config_is_frozen():
    cfg = load_config("paper_campus")
    with pytest.raises(ValidationError, match="frozen"):
        cfg.traffic.dt_s = 3.0  # type: ignore[misc]


def test_config_round_trips_through_a_dump():
    cfg = load_config("grid_small")
    assert build_config(cfg.model_dump(mode="python")) == cfg


# ---------------------------------------------------------------------- malformed configs

BAD = [
    # (override, text the message must contain)
    ({"traffic": {"dt_s": -1}}, "traffic.dt_s"),
    ({"traffic": {"dt_s": 0}}, "traffic.dt_s"),
    ({"traffic": {"dt_s": "fast"}}, "traffic.dt_s"),
    ({"traffic": {"dt_s": math.inf}}, "traffic.dt_s"),
    ({"horizon_s": math.nan}, "horizon_s"),
    ({"traffic": {"foo": 1}}, "unknown key 'traffic.foo'"),
    ({"bogus": 1}, "unknown key 'bogus'"),
    ({"fleet": {"n_cavs": 0}}, "fleet.n_cavs"),
    ({"fleet": {"n_cavs": 2.5}}, "fleet.n_cavs"),
    ({"routing": {"beta": -0.1}}, "routing.beta"),
    ({"traffic": {"phases": [{"name": "late", "start_s": 5}]}}, "first phase must start at 0"),
    (
        {
            "traffic": {
                "phases": [
                    {"name": "a", "start_s": 0},
                    {"name": "b", "start_s": 10},
                    {"name": "c", "start_s": 10},
                ]
            }
        },
        "start_s must increase strictly",
    ),
    (
        {"traffic": {"phases": [{"name": "a", "start_s": 0}, {"name": "a", "start_s": 10}]}},
        "names must be unique",
    ),
    ({"traffic": {"phases": []}}, "traffic.phases"),
    (
        {"traffic": {"incidents": [{"edges": [["M1", "M2"]], "start_s": 10, "end_s": 5}]}},
        "traffic.incidents[0]",
    ),
    (
        {"traffic": {"incidents": [{"edges": [], "start_s": 1, "end_s": 5}]}},
        "traffic.incidents[0].edges",
    ),
    (
        {
            "traffic": {
                "incidents": [
                    {"edges": [["M1", "M2"]], "start_s": 1, "end_s": 5, "jam_fraction": 1.0}
                ]
            }
        },
        "traffic.incidents[0].jam_fraction",
    ),
    (
        {"traffic": {"volume": [{"time_s": 5, "n_vehicles": 3}, {"time_s": 5, "n_vehicles": 4}]}},
        "volume",
    ),
    ({"sensing": {"rsus": [{"name": "x"}]}}, "sensing.rsus[0]"),
    ({"sensing": {"rsus": [{"node": "W00"}]}}, "sensing.rsus[0]"),
    ({"sensing": {"rsus": [{"node": "W00", "x_m": 1, "y_m": 2, "range_m": 4}]}}, "sensing.rsus[0]"),
    ({"sensing": {"miss_prob": 1.0}}, "sensing.miss_prob"),
    ({"sensing": {"aoi_edges": "some"}}, "sensing.aoi_edges"),
    ({"demand": {"pickup_weights": [1, 2]}}, "pickup_weights"),
    ({"demand": {"pickup_weights": [0, 0, 0, 0, 0, 0]}}, "pickup_weights"),
    ({"demand": {"pickup_weights": [1, 1, 1, 1, 1, -1]}}, "pickup_weights"),
    ({"demand": {"dropoff_weights": [math.nan] * 6}}, "dropoff_weights"),
    ({"demand": {"pickup_weights": [math.inf, 1, 1, 1, 1, 1]}}, "pickup_weights"),
    ({"demand": {"mode": "scripted"}}, "trips"),
    ({"demand": {"mode": "rideshare"}}, "demand.mode"),
    (
        {"demand": {"mode": "scripted", "trips": [{"cav": 5, "pickup": "W00", "dropoff": "E11"}]}},
        "demand.trips[0].cav",
    ),
    (
        {"demand": {"mode": "scripted", "trips": [{"cav": -1, "pickup": "W00", "dropoff": "E11"}]}},
        "demand.trips[0].cav",
    ),
    (
        {"demand": {"mode": "scripted", "trips": [{"cav": 0, "pickup": "W00"}]}},
        "demand.trips[0].dropoff",
    ),
    ({"fleet": {"start_nodes": ["W00"]}}, "fleet.start_nodes"),
    ({"traffic": 5}, "traffic"),
    ({"traffic": None}, "traffic"),
    ({"sensing": {"rsus": 3}}, "sensing.rsus"),
    ({"network": {"source": "osm"}}, "network.source"),
    ({"network": {"grid": {"rows": 1}}}, "network.grid.rows"),
    ({"name": None}, "name"),
    ({"sensing": {"rsus": [{"x_m": math.nan, "y_m": 0.0, "range_m": 50}]}}, "sensing.rsus[0].x_m"),
]


@pytest.mark.parametrize("override, needle", BAD, ids=[n for _, n in BAD])
def test_malformed_config_names_the_field(override, needle):
    with pytest.raises(ConfigError) as info:
        load_config("paper_campus", override)
    assert needle in str(info.value)


def test_many_errors_are_reported_together():
    with pytest.raises(ConfigError) as info:
        load_config(
            "paper_campus", {"traffic": {"dt_s": -1, "warmup_s": -5}, "fleet": {"n_cavs": 0}}
        )
    msg = str(info.value)
    assert "traffic.dt_s" in msg and "traffic.warmup_s" in msg and "fleet.n_cavs" in msg


@pytest.mark.parametrize("key", ["int", "str", "float", "bool", "literal_x", "a[b]"])
def test_unknown_key_that_looks_like_a_type_name_is_reported_verbatim(key):
    with pytest.raises(
        ConfigError, match=f"unknown key 'traffic.{key}'".replace("[", r"\[").replace("]", r"\]")
    ):
        load_config("paper_campus", {"traffic": {key: 1}})
    with pytest.raises(ConfigError) as info:
        load_config("paper_campus", {key: 1})
    assert f"unknown key '{key}'" in str(info.value)


def test_non_string_keys():
    with pytest.raises(ConfigError, match="override keys must be strings"):
        load_config("paper_campus", {5: 1})
    with pytest.raises(ConfigError, match="traffic"):
        load_config("paper_campus", {"traffic": {5: 1}})
    with pytest.raises(ConfigError, match="config keys must be strings"):
        build_config({1: 2})
    with pytest.raises(ConfigError, match="must be a mapping"):
        build_config([1, 2])
    with pytest.raises(ConfigError, match="nested mappings"):
        load_config("paper_campus", [("traffic", 1)])  # type: ignore[arg-type]


def test_unknown_scenario_name():
    with pytest.raises(ConfigError, match="unknown scenario 'atlantis'") as info:
        load_config("atlantis")
    assert "paper_campus" in str(info.value)  # the shipped names are listed


def test_missing_scenario_file(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "nope.yaml")


@pytest.mark.parametrize(
    "text, kind", [("- 1\n- 2\n", "list"), ("42\n", "int"), ("just a string\n", "str")]
)
def test_yaml_that_is_not_a_mapping(tmp_path, text, kind):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=f"must be a YAML mapping, got {kind}"):
        load_config(path)


def test_invalid_yaml(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("traffic: {dt_s: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        read_scenario(path)


def test_empty_yaml_is_all_defaults(tmp_path):
    path = tmp_path / "empty.yaml"
    path.write_text("")
    assert load_config(path).traffic.dt_s == 1.0


# errors that need the network: raised when the simulator is built


@pytest.mark.parametrize(
    "override, needle",
    [
        (
            {"traffic": {"incidents": [{"edges": [["M1", "E22"]], "start_s": 1, "end_s": 5}]}},
            "traffic.incidents[0]",
        ),
        (
            {"traffic": {"incidents": [{"edges": [["M1", "ZZ"]], "start_s": 1, "end_s": 5}]}},
            "traffic.incidents[0]",
        ),
        ({"sensing": {"rsus": [{"node": "Q9", "range_m": 50}]}}, "sensing.rsus[0]"),
        ({"sensing": {"rsus": [{"edges": [["W00", "E22"]]}]}}, "sensing.rsus[0]"),
        ({"sensing": {"aoi_edges": [["W00", "E22"]]}}, "sensing.aoi_edges"),
        ({"demand": {"pickup_nodes": ["W00", "NOPE"]}}, "demand.pickup_nodes"),
        ({"demand": {"dropoff_nodes": ["NOPE"]}}, "demand.dropoff_nodes"),
        (
            {
                "demand": {
                    "mode": "scripted",
                    "trips": [{"cav": 0, "pickup": "W00", "dropoff": "X"}],
                }
            },
            "demand.trips[0]",
        ),
        (
            {
                "demand": {
                    "mode": "scripted",
                    "trips": [{"cav": 0, "pickup": "W00", "dropoff": "W00"}],
                }
            },
            "demand.trips[0]",
        ),
        ({"fleet": {"n_cavs": 1, "start_nodes": ["nowhere"]}}, "fleet.start_nodes"),
    ],
)
def test_network_dependent_errors_at_simulator_build(override, needle):
    cfg = load_config("paper_campus", override)  # valid on its own
    with pytest.raises(ConfigError) as info:
        Simulator(cfg)
    assert needle in str(info.value)


def test_incident_error_names_the_missing_edge():
    cfg = load_config(
        "paper_campus",
        {"traffic": {"incidents": [{"edges": [["M1", "E22"]], "start_s": 1, "end_s": 5}]}},
    )
    with pytest.raises(ConfigError, match=r"traffic\.incidents\[0\].*'M1'.*'E22'"):
        Simulator(cfg)


# ---------------------------------------------------------------------- --set


def test_parse_set_nests():
    out = parse_set(
        [
            "routing.beta=0.05",
            "fleet.n_cavs=5",
            "fleet.dwell_s=3",
            "name=x",
            "demand.pickup_nodes=[W00, W01]",
        ]
    )
    assert out == {
        "routing": {"beta": 0.05},
        "fleet": {"n_cavs": 5, "dwell_s": 3},
        "name": "x",
        "demand": {"pickup_nodes": ["W00", "W01"]},
    }
    cfg = load_config("paper_campus", out)
    assert (
        cfg.routing.beta == 0.05
        and cfg.fleet.n_cavs == 5
        and cfg.demand.pickup_nodes == ("W00", "W01")
    )


def test_parse_set_values_are_yaml_not_code():
    out = parse_set(["a=true", "b=null", "c=__import__('os')", "d=1e3", "e=x=y"])
    assert out == {"a": True, "b": None, "c": "__import__('os')", "d": "1e3", "e": "x=y"}


@pytest.mark.parametrize(
    "bad, needle",
    [
        (["routing.beta"], "dotted.key=value"),
        (["routing..beta=1"], "empty key part"),
        ([".beta=1"], "empty key part"),
        (["routing.beta=[1, 2"], "not a YAML value"),
        (["fleet=3", "fleet.n_cavs=2"], "conflicts"),
    ],
)
def test_parse_set_malformed(bad, needle):
    with pytest.raises(ConfigError, match=needle):
        parse_set(bad)


def test_parse_set_then_load_reports_the_key():
    with pytest.raises(ConfigError, match="unknown key 'routing.gamma'"):
        load_config("paper_campus", parse_set(["routing.gamma=1"]))


# ---------------------------------------------------------------------- property: only ConfigError


def _field_names() -> list[str]:
    names = set()
    for path, *_ in config_fields():
        names.update(p.replace("[]", "") for p in path.split("."))
    return sorted(names)


FIELD_NAMES = _field_names()
FIELD_PATHS = [p for p, *_ in config_fields() if "[]" not in p]
ITEM_PATHS = [
    p for p, *_ in config_fields() if "[]." in p
]  # fields of list items, e.g. incidents[].end_s

keys = st.one_of(st.sampled_from(FIELD_NAMES), st.text(max_size=8))
scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**12), 10**12),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=10),
    # plausible values, to get past type checks into the cross-field validators
    st.integers(0, 2000),
    st.floats(0.0, 2000.0),
    st.sampled_from(["W00", "E11", "M1", "M2", "all", "uncovered", "scripted", "grid", "normal"]),
    st.just([["M1", "M2"]]),
    st.just(["W00", "W01"]),
)
values = st.recursive(
    scalars,
    lambda children: st.one_of(
        st.lists(children, max_size=3), st.dictionaries(keys, children, max_size=3)
    ),
    max_leaves=8,
)
random_overrides = st.dictionaries(keys, values, min_size=1, max_size=4)


def _set_path(out: dict, parts: list[str], value) -> None:
    node = out
    for part in parts[:-1]:
        nxt = node.get(part)
        if not isinstance(nxt, dict):
            nxt = node[part] = {}
        node = nxt
    node[parts[-1]] = value


@st.composite
def path_overrides(draw):
    """Assign random values to real dotted field paths, and to fields of list items (reaches the
    per-item and cross-field validators)."""
    out: dict = {}
    for _ in range(draw(st.integers(1, 3))):
        if draw(st.booleans()):
            _set_path(out, draw(st.sampled_from(FIELD_PATHS)).split("."), draw(values))
        else:
            head = draw(st.sampled_from(ITEM_PATHS)).split("[].")[0]
            item_fields = sorted(
                {p.split("[].")[1] for p in ITEM_PATHS if p.startswith(head + "[].")}
            )
            items = draw(
                st.lists(
                    st.dictionaries(
                        st.sampled_from(item_fields), values, min_size=1, max_size=len(item_fields)
                    ),
                    min_size=1,
                    max_size=2,
                )
            )
            _set_path(out, head.split("."), items)
    return out


def _all_keys(obj) -> set[str]:
    out: set[str] = set()
    if isinstance(obj, dict):
        for k, v in obj.items():
            out.add(str(k))
            out |= _all_keys(v)
    elif isinstance(obj, list):
        for v in obj:
            out |= _all_keys(v)
    return out


@settings(deadline=None, max_examples=300, suppress_health_check=[HealthCheck.too_slow])
@given(override=st.one_of(random_overrides, path_overrides()))
def test_property_only_config_error(override):
    try:
        cfg = load_config("paper_campus", override)
    except ConfigError as exc:
        msg = str(exc)
        names = _all_keys(override)
        named = any(k in msg for k in names if k) or any(p in msg for p in FIELD_PATHS)
        empty_key = "" in names and ("unknown key ''" in msg or ".'" in msg)
        assert named or empty_key, msg
    else:
        assert isinstance(cfg, CarShareConfig)


# ---------------------------------------------------------------------- package data


def test_scenarios_are_package_resources():
    root = importlib.resources.files("carshare_env") / "scenarios"
    names = {p.name for p in root.iterdir()}
    assert {f"{n}.yaml" for n in SHIPPED} <= names
    assert (importlib.resources.files("carshare_env") / "py.typed").is_file()


def test_pyproject_ships_the_scenarios():
    data = tomllib.loads((REPO / "pyproject.toml").read_text())
    pkg_data = data["tool"]["setuptools"]["package-data"]
    assert "py.typed" in pkg_data["carshare_env"] and "*.yaml" in pkg_data["carshare_env.scenarios"]
    # data folders are packages of their own (setuptools warns about data in unlisted packages)
    assert {"carshare_env.scenarios", "carshare_agents.pretrained"} <= set(
        data["tool"]["setuptools"]["packages"]
    )
    assert data["project"]["license"] == "MIT"  # an SPDX string, which needs setuptools >= 77
    assert any(r.startswith("setuptools>=77") for r in data["build-system"]["requires"])


def test_wheel_contains_scenarios_and_no_tests(tmp_path):
    # build from a copy so that build/ and *.egg-info never land in the working tree
    src = tmp_path / "src"
    shutil.copytree(
        REPO,
        src,
        ignore=shutil.ignore_patterns(
            ".git",
            "build",
            "dist",
            "*.egg-info",
            "__pycache__",
            ".hypothesis",
            ".pytest_cache",
            ".ruff_cache",
            ".venv*",
            "site",  # the docs site, built by scripts/test.sh's docs suite
        ),
    )
    out = tmp_path / "wheel"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            ".",
            "--no-deps",
            "--no-build-isolation",
            "-v",
            "-w",
            str(out),
        ],
        cwd=src,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    log = proc.stdout + proc.stderr
    assert "SetuptoolsDeprecationWarning" not in log and "Package would be ignored" not in log, log[
        -3000:
    ]
    (wheel,) = glob.glob(str(out / "carshare_env-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    for n in SHIPPED:
        assert f"carshare_env/scenarios/{n}.yaml" in names
    assert "carshare_env/py.typed" in names
    assert "carshare_env/core/simulator.py" in names
    assert "carshare_env/evaluation/metrics.schema.json" in names
    assert (
        "carshare_baselines/aoi_shortest_path.py" in names
    )  # baselines/ installs as carshare_baselines
    assert not [n for n in names if n.startswith("tests/")]
    tops = {n.split("/")[0] for n in names}
    # no top-level `baselines` or `agents`: those names collide with other PyPI distributions
    assert tops <= {"carshare_env", "carshare_baselines", "carshare_agents"} | {
        t for t in tops if t.endswith(".dist-info")
    }


def test_task_section_seed_ranges_are_disjoint_and_id_carries_the_version():
    from carshare_env.config import load_config

    base = {"id": "carshare_env/T-v0", "version": 0}
    cfg = load_config("paper_campus", {"task": base})
    assert cfg.task.seeds.train.start == 1000 and list(cfg.task.seeds.test.seeds(3)) == [0, 1, 2]
    with pytest.raises(ConfigError, match="overlaps"):
        load_config(
            "paper_campus", {"task": {**base, "seeds": {"validation": {"start": 50, "stop": 150}}}}
        )
    with pytest.raises(ConfigError, match="-v1"):
        load_config("paper_campus", {"task": {**base, "version": 1}})
    with pytest.raises(ValueError, match="holds 100"):
        cfg.task.seeds.test.seeds(101)
