"""Bad input: one clear error naming the field and the value, never a silently different run.

One test per kind of malformed input (config values, config objects, seeds, sizes)."""

from __future__ import annotations

import re

import numpy as np
import pytest

import carshare_env
from carshare_env.config import ConfigError, check_seed, load_config
from carshare_env.core.simulator import Simulator


@pytest.mark.parametrize(
    "override, field",
    [
        ({"fleet": {"n_cavs": True}}, "fleet.n_cavs"),
        ({"routing": {"beta": True}}, "routing.beta"),
        ({"traffic": {"n_vehicles": "yes"}}, "traffic.n_vehicles"),
        ({"routing": {"beta": "0.1"}}, "routing.beta"),
        ({"demand": {"pickup_weights": [1, True]}}, "demand.pickup_weights[1]"),
    ],
)
def test_booleans_and_strings_are_not_numbers(override, field):
    with pytest.raises(ConfigError, match=re.escape(f"field '{field}': expected a number, not a")):
        load_config("paper_campus", override)


def test_ints_and_numpy_scalars_are_numbers():
    cfg = load_config(
        "paper_campus",
        {
            "routing": {"beta": 1},
            "fleet": {"n_cavs": np.int64(2)},
            "traffic": {"dt_s": np.float64(0.5)},
        },
    )
    assert (cfg.routing.beta, cfg.fleet.n_cavs, cfg.traffic.dt_s) == (1.0, 2, 0.5)
    assert type(cfg.fleet.n_cavs) is int


def test_non_finite_numbers_are_refused():
    with pytest.raises(ConfigError, match="fleet.dwell_s"):
        load_config("paper_campus", {"fleet": {"dwell_s": float("nan")}})


@pytest.mark.parametrize(
    "key, expect",
    [
        ({"routing": {"bta": 0.1}}, "unknown key 'routing.bta'; did you mean 'routing.beta'?"),
        ({"horizon": 10}, "unknown key 'horizon'; did you mean 'horizon_s'?"),
        (
            {"traffic": {"phases": [{"name": "a", "strt_s": 0}]}},
            "unknown key 'traffic.phases[0].strt_s'; did you mean 'traffic.phases[0].start_s'?",
        ),
    ],
)
def test_unknown_key_suggests_the_nearest(key, expect):
    with pytest.raises(ConfigError) as err:
        load_config("paper_campus", key)
    assert expect in str(err.value)


def test_unknown_key_far_from_any_has_no_suggestion():
    with pytest.raises(ConfigError) as err:
        load_config("paper_campus", {"routing": {"zzzzzz": 1}})
    assert "unknown key 'routing.zzzzzz'" in str(err.value) and "did you mean" not in str(err.value)


@pytest.mark.parametrize("bad", [123, [1, 2], 1.5])
def test_a_scenario_of_the_wrong_type_is_one_clear_error(bad):
    with pytest.raises(
        ConfigError,
        match="a scenario must be a shipped name, a YAML path, a mapping or a CarShareConfig",
    ):
        Simulator(bad)
    with pytest.raises(ConfigError, match="got list" if isinstance(bad, list) else "got"):
        carshare_env.parallel_env(config=bad)


def test_a_config_changed_after_validation_is_validated_again():
    cfg = load_config("paper_campus")
    bad = cfg.model_copy(update={"routing": cfg.routing.model_copy(update={"beta": -1.0})})
    with pytest.raises(ConfigError, match="routing.beta"):
        Simulator(bad)
    with pytest.raises(ConfigError, match="fleet.start_nodes has 3 entries for 2 CAVs"):
        Simulator(
            cfg.model_copy(
                update={
                    "fleet": cfg.fleet.model_copy(update={"n_cavs": 2, "start_nodes": ("W00",) * 3})
                }
            )
        )
    ok = cfg.model_copy(update={"routing": cfg.routing.model_copy(update={"beta": 0.05})})
    assert Simulator(ok).cfg.routing.beta == 0.05


@pytest.mark.parametrize("seed", [True, False, -1, 1.5, "3", np.bool_(True)])
def test_bad_seeds_are_refused(seed):
    with pytest.raises(ValueError, match="seed must be a non-negative int"):
        check_seed(seed)


def test_numpy_seeds_are_seeds():
    env = carshare_env.parallel_env("grid_small")
    a, _ = env.reset(seed=np.int64(3))
    b, _ = env.reset(seed=3)
    assert all(np.array_equal(a[k]["observation"], b[k]["observation"]) for k in a)
    with pytest.raises(ValueError, match="got bool True"):
        env.reset(seed=True)


def test_single_agent_view_takes_numpy_seeds_and_refuses_booleans():
    import gymnasium

    env = gymnasium.make("carshare_env/CarShare-v0", scenario="grid_small")
    env.reset(seed=np.int64(3))
    with pytest.raises(ValueError, match="got bool True"):
        env.reset(seed=True)


@pytest.mark.parametrize(
    "override, words",
    [
        ({"traffic": {"dt_s": 1e-6}}, ["traffic.dt_s", "ticks", "GiB"]),
        (
            {"demand": {"mode": "on_demand", "rate_per_min": 1e6}},
            ["demand.rate_per_min", "requests", "GiB"],
        ),
    ],
)
def test_sizes_over_the_memory_budget_are_refused(override, words):
    with pytest.raises(ConfigError) as err:
        Simulator(load_config("paper_campus", override))
    assert all(w in str(err.value) for w in words), str(err.value)


@pytest.mark.parametrize(
    "drawn, words",
    [
        # the case: 64 surges x 100,000 vehicles reserve 6.4 million vehicle rows
        (
            {"surges": {"count": [64, 64], "vehicles": [100_000, 100_000]}},
            ["disruptions.surges.count x vehicles (64 x 100,000 = 6,400,000 rows)", "vehicle rows"],
        ),
        (
            {"incidents": {"count": [64, 64], "edges": [32, 32], "jam_fraction": [0.99, 0.99]}},
            ["disruptions.incidents.count x edges x jam_fraction", "vehicle rows"],
        ),
        (
            {"surges": {"count": [64, 64], "duration_s": [1, 100_000], "respawn_s": 1}},
            ["disruptions.surges.count x duration_s / respawn_s", "schedule breakpoints"],
        ),
    ],
)
def test_drawn_disruptions_count_in_the_memory_budget(monkeypatch, drawn, words):
    """What the ranges' maxima can draw is reserved at build, so it counts in the budget (here
    1 MiB, which the campus alone stays far below)."""
    monkeypatch.setenv("CARSHARE_ENV_MEMORY_BUDGET_GIB", str(1 / 1024))
    Simulator(load_config("paper_campus"))
    with pytest.raises(ConfigError) as err:
        Simulator(load_config("paper_campus", {"disruptions": {**drawn}}))
    assert all(w in str(err.value) for w in [*words, "over the memory budget"]), str(err.value)


def test_the_budget_counts_the_rows_the_simulator_reserves():
    from carshare_env.core.limits import episode_sizes

    over = {
        "disruptions": {
            "incidents": {"count": [2, 5], "edges": [2, 4]},
            "surges": {"count": [3, 4], "vehicles": [5, 30]},
        }
    }
    sim = Simulator(load_config("paper_campus", over))
    sizes = episode_sizes(sim.cfg, sim.net)
    assert sizes["surge_rows"] == sim.traffic.schedule.max_surge == 4 * 30
    assert sizes["queue_rows"] >= sim.traffic.schedule.max_stalled
    assert sizes["vehicles"] >= len(sim.traffic.veh.edge)
    assert sizes["breakpoints"] >= len(sim.traffic.schedule.breakpoints)


def test_the_memory_budget_is_set_by_the_environment(monkeypatch):
    monkeypatch.setenv("CARSHARE_ENV_MEMORY_BUDGET_GIB", "0.00001")
    with pytest.raises(
        ConfigError,
        match="ticks, whose per-tick records need .* over the memory budget of 1e-05 GiB",
    ):
        Simulator("paper_campus")
    monkeypatch.setenv("CARSHARE_ENV_MEMORY_BUDGET_GIB", "lots")
    with pytest.raises(ConfigError, match="CARSHARE_ENV_MEMORY_BUDGET_GIB must be a number"):
        Simulator("paper_campus")


def test_more_cavs_than_the_start_roads_hold_are_refused():
    with pytest.raises(ConfigError, match=r"fleet.n_cavs = 300: the edges into the 6 start nodes"):
        Simulator(load_config("paper_campus", {"fleet": {"n_cavs": 300}}))
    with pytest.raises(ConfigError, match=r"fleet.start_nodes puts 40 CAVs at node 'W00'"):
        Simulator(
            load_config("paper_campus", {"fleet": {"n_cavs": 40, "start_nodes": ["W00"] * 40}})
        )


def test_drawn_starts_never_overfill_an_edge():
    sim = Simulator(load_config("paper_campus", {"fleet": {"n_cavs": 60}}))
    edges = sim.cav_edge
    per_edge = np.bincount(edges, minlength=sim.net.num_edges)
    assert (per_edge <= sim.traffic.capacity).all()


# --------------------------------------------------------------------------- booking API


def _on_demand(**overrides):
    return carshare_env.parallel_env("campus_on_demand", demand={"rate_per_min": 0.0}, **overrides)


def test_booking_before_reset_is_refused():
    from carshare_env.core.requests import BookingError

    env = _on_demand()
    with pytest.raises(
        BookingError, match=r"book\(\) needs a running episode: call reset\(\) first"
    ):
        env.book("W11", "E11")


def test_booking_after_the_episode_ended_is_refused():
    from carshare_env.core.requests import BookingError

    env = _on_demand(horizon_s=60.0)
    env.reset(seed=0)
    while env.agents:
        env.step({})
    with pytest.raises(BookingError, match="needs a running episode"):
        env.book("W11", "E11")
    with pytest.raises(BookingError, match="the episode has ended"):
        env.sim.service.book_ride("W11", "E11")


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"earliest_s": 1e9}, "is at or after the episode's end (horizon_s = 1500 s)"),
        ({"earliest_s": 1500.0}, "at or after the episode's end"),
        ({"earliest_s": "soon"}, "earliest_s must be a number of seconds, got str 'soon'"),
        ({"earliest_s": True}, "earliest_s must be a number of seconds, got bool True"),
        ({"earliest_s": float("nan")}, "earliest_s must be finite"),
        ({"max_wait_s": "long"}, "max_wait_s must be a number of seconds"),
        ({"max_wait_s": 0}, "max_wait_s must be > 0"),
    ],
)
def test_bad_booking_times_are_refused(kwargs, words):
    from carshare_env.core.requests import BookingError

    env = _on_demand()
    env.reset(seed=0)
    with pytest.raises(BookingError) as err:
        env.book("W11", "E11", **kwargs)
    assert words in str(err.value)
    assert len(env.requests_table()["request_id"]) == 0


def test_requests_table_shows_node_names():
    env = _on_demand()
    env.reset(seed=0)
    rid = env.book("W11", "E12", earliest_s=np.float64(30.0))
    table = env.requests_table()
    assert (table["pickup_node"][rid], table["dropoff_node"][rid]) == ("W11", "E12")
    names = env.sim.net.node_ids
    assert (names[table["pickup_index"][rid]], names[table["dropoff_index"][rid]]) == ("W11", "E12")


# --------------------------------------------------------------------------- GraphML attributes


def _messy_graphml(tmp_path, **edge_attrs):
    import networkx as nx

    g = nx.MultiDiGraph(crs="+proj=utm +zone=33 +datum=WGS84 +units=m")
    for n, (x, y) in {"1": (0, 0), "2": (100, 0), "3": (100, 100)}.items():
        g.add_node(n, x=str(float(x)), y=str(float(y)))
    g.add_edge("1", "2", length="100.0", **edge_attrs)
    for u, v in (("2", "1"), ("2", "3"), ("3", "2"), ("3", "1"), ("1", "3")):
        g.add_edge(u, v, length="100.0", speed_kph="36", lanes="1")
    path = tmp_path / "messy.graphml"
    nx.write_graphml(g, path)
    return path


@pytest.mark.parametrize(
    "attrs, words, speed, lanes",
    [
        (
            {"speed_kph": "fast", "lanes": "1"},
            "edge ('1', '2') has an unusable 'speed_kph' 'fast'",
            13.9,
            1.0,
        ),
        (
            {"speed_kph": "36", "lanes": "many"},
            "edge ('1', '2') has an unusable 'lanes' 'many'",
            10.0,
            2.0,
        ),
        (
            {"speed_kph": "36", "lanes": "0"},
            "edge ('1', '2') has an unusable 'lanes' '0'",
            10.0,
            2.0,
        ),
        ({"maxspeed": "walk", "lanes": "1"}, "unusable 'maxspeed' 'walk'", 13.9, 1.0),
    ],
)
def test_unusable_graphml_attributes_warn_naming_edge_and_attribute(
    tmp_path, attrs, words, speed, lanes
):
    from carshare_env.core.graphml import load_graphml

    with pytest.warns(UserWarning, match=re.escape(words)):
        net = load_graphml(_messy_graphml(tmp_path, **attrs), default_lanes=2)
    e = net.edge_index("1", "2")
    assert (net.speed_mps[e], net.lanes[e]) == pytest.approx((speed, lanes))


def test_osmnx_list_strings_are_read_without_warning(tmp_path):
    import warnings

    from carshare_env.core.graphml import load_graphml

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        net = load_graphml(_messy_graphml(tmp_path, speed_kph="['36', '50']", lanes="['2', '3']"))
    e = net.edge_index("1", "2")
    assert (net.speed_mps[e], net.lanes[e]) == pytest.approx((10.0, 2.0))


def test_simulator_run_arguments_are_checked():
    sim = Simulator("grid_small")
    for bad, words in (
        (float("nan"), "until_s must be finite"),
        ("10", "until_s must be a number of seconds"),
    ):
        with pytest.raises(ValueError, match=words):
            sim.run(bad)
    with pytest.raises(ValueError, match="max_duration_s must be a number, not NaN"):
        sim.run_until_decision(float("nan"))
    with pytest.raises(ValueError, match=r"CAV indices must be in \[0, 4\)"):
        sim.set_next_edges([99], [0])


def test_an_unhashable_node_label_is_an_unknown_node():
    from carshare_env.core.requests import BookingError

    env = _on_demand()
    env.reset(seed=0)
    with pytest.raises(BookingError, match=r"unknown node '\['W11'\]'"):
        env.book(["W11"], "E11")


def test_every_numeric_config_field_uses_the_strict_number_types():
    """A field added later as plain ``int`` / ``float`` would take True as 1: use Int / Float."""
    import typing

    from pydantic import BaseModel, BeforeValidator

    from carshare_env import config as C

    def strict(tp, meta=()) -> bool:
        if tp in (int, float):
            return any(isinstance(m, BeforeValidator) and m.func is C._number for m in meta)
        origin = typing.get_origin(tp)
        if origin is typing.Annotated:
            base, *extra = typing.get_args(tp)
            return strict(base, (*meta, *extra))
        if origin is typing.Literal or (isinstance(tp, type) and issubclass(tp, BaseModel)):
            return True
        return all(strict(a) for a in typing.get_args(tp) if a is not Ellipsis)

    seen, todo, loose = set(), [C.CarShareConfig], []
    while todo:
        model = todo.pop()
        if model in seen:
            continue
        seen.add(model)
        for name, field in model.model_fields.items():
            if not strict(field.annotation, tuple(field.metadata)):
                loose.append(f"{model.__name__}.{name}")
            sub = C._item_model(field.annotation) or (
                field.annotation
                if isinstance(field.annotation, type) and issubclass(field.annotation, BaseModel)
                else None
            )
            if sub is not None:
                todo.append(sub)
    assert not loose, f"numeric fields without the strict types: {loose}"
    assert len(seen) > 15
