"""State snapshots: ``state_dict()`` / ``load_state_dict()`` restore the whole simulation, and a
restored env replays exactly the same future given the same actions, on every shipped scenario."""

from __future__ import annotations

import dataclasses
import gzip
import pickle
from pathlib import Path

import numpy as np
import pytest
from conftest import random_masked_actions, shrunk

import carshare_env
from carshare_env.config import scenario_names
from carshare_env.core import snapshot
from carshare_env.core.simulator import Simulator
from carshare_env.envs.single_agent import CarShareSingleAgentEnv

# an env snapshot of format 2, pickled by carshare-env at that format
FORMAT_2 = Path(__file__).parent / "data" / "paper_campus_format2.pkl.gz"

# shrunk horizons; paper_campus and campus_on_demand keep the incident (5-9 min) inside the
# replayed part, so the snapshot holds a standing queue
HORIZON = {
    "paper_campus": 420,
    "campus_on_demand": 420,
    "poc_cooperative": 300,
    "grid_small": 420,
    "city_large": 120,
}
CASES = [(name, {}) for name in scenario_names()] + [
    (
        "paper_campus",
        {"sensing": {"delay_s": 3.0, "miss_prob": 0.2}},
    ),  # delayed data in flight, the sensing rng
    ("campus_on_demand", {"demand": {"allow_reassign": True, "idle_policy": "aoi_patrol"}}),
    ("grid_small", {"observation": {"mode": "graph"}, "env": {"transport_control": "policy"}}),
    # disruptions drawn per episode: the snapshot carries the drawn schedule, surge batches
    # and RSU outages (seed 5 draws into the replayed part; the fresh env drew seed 0's)
    (
        "paper_campus",
        {
            "disruptions": {
                "incidents": {"count": [2, 3]},
                "surges": {"count": [1, 2]},
                "rsu_outages": {"count": [1, 2], "phase": None, "start_s": [150, 250]},
            },
            "observation": {"mode": "graph"},
        },
    ),
    (
        "grid_small",
        {
            "disruptions": {
                "incidents": {"count": [1, 3], "placement": "uniform", "speed_factor": [0.5, 1.0]},
                "surges": {"count": [1, 1], "phase": None},
                "rsu_outages": {"count": [1, 2]},
            }
        },
    ),
]


def make(name: str, **extra) -> carshare_env.envs.CarShareParallelEnv:
    kw = shrunk(name, extra)  # city_large shrunk
    kw.setdefault("horizon_s", HORIZON.get(name, 300))
    return carshare_env.parallel_env(name, **kw)


def canon(x):
    if isinstance(x, dict):
        return {k: canon(v) for k, v in sorted(x.items())}
    if isinstance(x, (list, tuple)):
        return [canon(v) for v in x]
    if isinstance(x, np.ndarray):
        if x.dtype.hasobject:
            return (x.shape, [canon(v) for v in x.tolist()])
        return (x.dtype.str, x.shape, x.tobytes())  # bit-exact, NaNs included
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    if isinstance(x, float):
        return x.hex()
    return x


def replay(env, actions: list[dict]) -> list:
    out = []
    for act in actions:
        out.append(canon(env.step(act)))
        if not env.agents:
            break
    return out


def play(env, obs, rng, steps: int | None = None) -> tuple[list[dict], list]:
    """Random masked actions until the episode ends (or ``steps``); the actions and every output."""
    actions, outs = [], []
    while env.agents and (steps is None or len(actions) < steps):
        act = random_masked_actions(obs, rng)
        actions.append(act)
        res = env.step(act)
        obs = res[0]
        outs.append(canon(res))
    return actions, outs


def sim_summary(env) -> tuple:
    return (
        canon(env.sim.summary()),
        canon(env.sim.metrics.as_dict()),
        canon(env.sim.task_log.table()),
    )


@pytest.mark.parametrize(
    ("name", "extra"), CASES, ids=[f"{n}{'-' + '-'.join(e) if e else ''}" for n, e in CASES]
)
def test_restored_env_replays_exactly(name, extra):
    env = make(name, **extra)
    rng = np.random.default_rng(1)
    obs, _ = env.reset(seed=5)
    # warm up to past half the horizon (in the incident on the campus), then snapshot
    while env.sim.t < 0.55 * env.config.horizon_s:
        act = random_masked_actions(obs, rng)
        obs = env.step(act)[0]
    snap = env.state_dict()
    obs_at_snap = canon(obs)
    actions, first = play(env, obs, rng)
    assert len(first) >= 3 and not env.agents  # the whole rest of the episode, to truncation
    end = sim_summary(env)

    # into the same env, after it finished the episode
    obs2, infos2 = env.load_state_dict(snap)
    assert canon(obs2) == obs_at_snap
    assert replay(env, actions) == first
    assert sim_summary(env) == end

    # into a fresh env built from the same config, through pickle
    fresh = carshare_env.parallel_env(config=env.config)
    obs3, _ = fresh.load_state_dict(pickle.loads(pickle.dumps(snap)))
    assert canon(obs3) == obs_at_snap
    # computed afresh from the restored simulator (its route cache emptied): the same
    fresh._observe()
    assert canon(fresh._obs_dict()) == obs_at_snap
    assert replay(fresh, actions) == first
    assert sim_summary(fresh) == end


def test_snapshot_is_a_copy_and_loads_twice():
    env = make("campus_on_demand")
    obs, _ = env.reset(seed=2)
    rng = np.random.default_rng(0)
    play(env, obs, rng, steps=15)
    env.book("W11", "E12", earliest_s=env.sim.t + 30.0)  # a booked ride in the request book
    snap = env.state_dict()
    frozen = pickle.dumps(snap)
    obs, _ = env.load_state_dict(snap)
    actions, first = play(env, obs, np.random.default_rng(9))
    assert pickle.dumps(snap) == frozen  # running on did not touch the snapshot
    env.load_state_dict(snap)
    assert replay(env, actions) == first
    assert pickle.dumps(snap) == frozen  # neither did loading it
    table = env.requests_table()
    assert len(table["request_id"]) > 0


def test_restore_keeps_shared_generators_shared():
    for name in ("paper_campus", "campus_on_demand"):
        sim = Simulator(name)
        sim.reset(4)
        sim.run(60.0)
        snap = pickle.loads(pickle.dumps(sim.state_dict()))
        other = Simulator(name)
        other.load_state_dict(snap)
        assert (
            other.rngs["traffic"] is other.traffic.rng and other.rngs["sensing"] is other.twin.rng
        )
        if other.service is not None:
            assert other.service.poisson.rng is other.rngs["demand"]
        else:
            assert other.tasks_source.rng is other.rngs["demand"]
        other.run(400.0)
        sim.run(400.0)
        assert canon(sim.summary()) == canon(other.summary())


def test_core_simulator_snapshot_without_env():
    sim = Simulator("paper_campus")
    sim.reset(0)
    sim.run(330.0)  # in the incident: the queue's stalled vehicles are on the road
    assert sim.traffic.veh.active[sim.traffic._stalled].any()
    snap = sim.state_dict()
    sim.run()
    end = canon(sim.summary())
    sim.load_state_dict(snap)
    assert sim.t == pytest.approx(330.0)
    sim.run()
    assert canon(sim.summary()) == end


def test_a_snapshot_copies_the_declared_fields_and_names_undeclared_ones():
    """Each class declares its state: static tables stay out, a new attribute is refused by
    name until its class declares it, and a declared one is captured (views stay views)."""
    sim = Simulator("paper_campus")
    sim.reset(1)
    snap = sim.state_dict()
    objs = snap["objects"]
    assert {"net", "cfg", "router", "controlled_cavs", "traffic"}.isdisjoint(objs[""]["state"])
    assert {"net", "cfg", "schedule", "turns", "veh"}.isdisjoint(objs["traffic"]["state"])
    assert {"candidates", "rsu_table", "net", "cfg"}.isdisjoint(objs["twin"]["state"])
    assert objs["planner"]["state"] == {}  # build-time tables and the route cache only
    assert set(objs["fleet"]["state"]) == {f.name for f in dataclasses.fields(sim.fleet)}
    tr = sim.traffic
    # what a faster tick loop might add: a pre-drawn random buffer with its cursor, a view into
    # the vehicle arrays, and a compiled kernel (static)
    tr._uniforms = tr.rng.random(64)
    tr._cursor = 5
    tr._cav_pos = tr.veh.pos_m[: sim.n_cavs]
    tr._kernel = lambda x: x
    with pytest.raises(
        TypeError,
        match=r"traffic \(Traffic\) has attribute\(s\) \['_cav_pos', '_cursor', '_kernel',"
        r" '_uniforms'\] that its class declares in none of state_fields",
    ):
        sim.state_dict()

    class Declared(type(tr)):
        state_fields = (*type(tr).state_fields, "_uniforms", "_cursor", "_cav_pos")
        static_fields = (*type(tr).static_fields, "_kernel")

    tr.__class__ = Declared
    snap = sim.state_dict()
    assert {"_uniforms", "_cursor", "_cav_pos"} <= set(snap["objects"]["traffic"]["state"])
    assert "_kernel" not in snap["objects"]["traffic"]["state"]
    saved = tr._uniforms.copy()
    kernel = tr._kernel
    tr._uniforms[:] = 0.0
    tr._cursor = 60
    sim.run(50.0)
    sim.load_state_dict(pickle.loads(pickle.dumps(snap)))
    np.testing.assert_array_equal(tr._uniforms, saved)
    assert tr._cursor == 5 and tr._kernel is kernel
    assert np.shares_memory(tr._cav_pos, tr.veh.pos_m)  # still a view of the restored array
    tr.veh.pos_m[0] = 1.5
    assert tr._cav_pos[0] == 1.5
    assert sim.net is sim.traffic.net is sim.twin.net  # statics untouched
    del tr._cursor
    with pytest.raises(
        TypeError, match=r"traffic \(Declared\) lacks the declared field\(s\) \['_cursor'\]"
    ):
        sim.state_dict()


def test_every_subsystem_declares_every_attribute():
    """On every shipped scenario and option case, after a reset and some steps, each
    subsystem's attributes are exactly what its class declares (so none is silently left out
    of a snapshot), and no name is declared twice."""
    for name, extra in CASES:
        env = make(name, **extra)
        obs, _ = env.reset(seed=2)
        play(env, obs, np.random.default_rng(0), steps=20)
        for path, obj in snapshot.parts(env.sim):
            f = snapshot.fields_of(type(obj))
            declared = {*f.state, *f.parts, *f.static, *f.cache}
            assert set(vars(obj)) == declared, (name, path, set(vars(obj)) ^ declared)


def test_unseeded_reset_after_restore_repeats():
    a = make("grid_small")
    a.reset(seed=3)
    a.step({})
    snap = a.state_dict()
    first = canon(a.reset()[0])
    b = make("grid_small")
    b.load_state_dict(snap)
    assert canon(b.reset()[0]) == first


def test_single_agent_view_snapshot():
    env = CarShareSingleAgentEnv("grid_small", horizon_s=300)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(10):
        obs = env.step(int(rng.choice(np.flatnonzero(obs["action_mask"]))))[0]
    snap = pickle.loads(pickle.dumps(env.state_dict()))
    actions, first = [], []
    while not first or not first[-1][3]:  # until truncation (masked actions count as no-ops)
        actions.append(int(rng.integers(0, 7)))
        first.append(canon(env.step(actions[-1])))
    fresh = CarShareSingleAgentEnv("grid_small", horizon_s=300)
    o, info = fresh.load_state_dict(snap)
    assert canon(o) == canon(obs) and "invalid_actions" in info
    assert [canon(fresh.step(a)) for a in actions] == first
    with pytest.raises(ValueError, match="another controller setting"):
        make("grid_small", horizon_s=300).load_state_dict(
            snap["par"]
        )  # every CAV controlled there, only cav_0 here


def test_load_rejects_snapshots_that_do_not_fit():
    env = make("paper_campus")
    env.reset(seed=0)
    snap = env.state_dict()
    with pytest.raises(
        ValueError, match=r"differing fields .*routing\.beta \(0\.05 in the snapshot, 0\.2 here\)"
    ):
        make("paper_campus", routing={"beta": 0.2}).load_state_dict(snap)
    with pytest.raises(ValueError, match="config 'paper_campus' does not fit .* 'grid_small'"):
        make("grid_small").load_state_dict(snap)
    with pytest.raises(ValueError, match=r"observation\.mode"):
        make("paper_campus", observation={"mode": "graph"}).load_state_dict(snap)
    with pytest.raises(
        ValueError,
        match=r"^not a carshare-env snapshot \(got a dict with format None\); make one with"
        r" CarShareParallelEnv.state_dict\(\)$",
    ):
        env.load_state_dict({"foo": 1})
    with pytest.raises(ValueError, match=r"^not a carshare-env snapshot \(got a list\)"):
        env.load_state_dict([])
    with pytest.raises(ValueError, match=r"^this is a simulator snapshot"):
        env.load_state_dict(snap["sim"])
    with pytest.raises(ValueError, match=r"^this is a parallel env snapshot"):
        env.sim.load_state_dict(snap)
    with pytest.raises(ValueError, match="version"):
        env.sim.load_state_dict({**snap["sim"], "version": 99})
    # the env is unchanged by the refused loads
    assert env.load_state_dict(snap)[0].keys() == set(env.possible_agents)


def test_the_format_version_guards_old_files():
    """Every snapshot kind carries snapshot.VERSION; another version, or none, is one clear
    error naming both versions, raised before anything is written."""
    from carshare_env.core import snapshot

    env = carshare_env.parallel_env("grid_small", horizon_s=120)
    env.reset(seed=0)
    snap = env.state_dict()
    view = CarShareSingleAgentEnv("grid_small", horizon_s=120)
    view.reset(seed=0)
    single = view.state_dict()
    assert snap["version"] == snap["sim"]["version"] == single["version"] == snapshot.VERSION
    old = snapshot.VERSION - 1
    for load, doc, kind in (
        (env.sim.load_state_dict, snap["sim"], "simulator"),
        (env.load_state_dict, snap, "env"),
        (view.load_state_dict, single, "single-agent"),
    ):
        for got, shown in ((old, str(old)), (None, "none"), ("1", "'1'")):
            bad = {k: v for k, v in doc.items() if k != "version"}
            if got is not None:
                bad["version"] = got
            with pytest.raises(ValueError) as exc:
                load(bad)
            assert str(exc.value) == (
                f"{kind} snapshot format version {shown} does not match the version this"
                f" carshare-env reads ({snapshot.VERSION}): take the snapshot again with this"
                " version"
            )
    # an env snapshot whose inner simulator snapshot is old is refused as well
    with pytest.raises(ValueError, match=f"simulator snapshot format version {old} "):
        env.load_state_dict({**snap, "sim": {**snap["sim"], "version": old}})
    assert env.load_state_dict(snap)[0].keys() == set(env.possible_agents)


def test_a_snapshot_saved_to_a_file_loads_in_a_fresh_process(tmp_path):
    """'Another process, another day': pickle to a file, load it in a new interpreter and
    replay; the same actions give the same rewards as in this process."""
    import subprocess
    import sys

    env = carshare_env.parallel_env("grid_small", horizon_s=300)
    env.reset(seed=4)
    for _ in range(5):
        env.step({})
    path = tmp_path / "warm.pkl"
    path.write_bytes(pickle.dumps(env.state_dict()))
    here = [sorted(env.step({})[1].items()) for _ in range(5)]
    code = (
        "import pickle, sys, carshare_env\n"
        "env = carshare_env.parallel_env('grid_small', horizon_s=300)\n"
        "env.load_state_dict(pickle.load(open(sys.argv[1], 'rb')))\n"
        "print(repr([sorted(env.step({})[1].items()) for _ in range(5)]))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == repr(here)


def test_a_pickle_of_format_2_loads_and_is_refused_by_its_version():
    """A paper_campus env snapshot pickled by carshare-env at format 2 (with that format's
    token classes, which format 3 no longer has) unpickles, and load_state_dict refuses it with
    the one version line, not a pickle error about a missing class."""
    old = pickle.loads(gzip.decompress(FORMAT_2.read_bytes()))
    assert old["version"] == 2
    env = make("paper_campus")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"^env snapshot format version 2 does not match"):
        env.load_state_dict(old)


def test_a_snapshot_keeps_its_episode_length():
    """max_cycles is part of the experiment: an env snapshot loads only into an env with the
    same max_cycles (it would otherwise run on for another number of steps)."""
    src = carshare_env.parallel_env("paper_campus", max_cycles=12)
    src.reset(seed=0)
    for _ in range(10):
        src.step({})
    snap = src.state_dict()
    other = carshare_env.parallel_env("paper_campus")
    other.reset(seed=1)
    with pytest.raises(ValueError, match=r"^env snapshot was taken with max_cycles=12, this env"):
        other.load_state_dict(snap)
    same = carshare_env.parallel_env("paper_campus", max_cycles=12)
    same.load_state_dict(snap)
    steps = 0
    while same.agents:
        same.step({})
        steps += 1
    assert steps == 2


def test_a_snapshot_of_another_kind_names_its_kind():
    """A snapshot loaded into an env (or simulator) of another kind says what it is and what
    loads it, instead of that it is not a snapshot."""
    env = make("grid_small", horizon_s=120)
    env.reset(seed=0)
    view = CarShareSingleAgentEnv("grid_small", horizon_s=120)
    view.reset(seed=0)
    par, single, sim = env.state_dict(), view.state_dict(), env.sim.state_dict()
    for load, state, words in (
        (
            env.load_state_dict,
            single,
            "this is a single-agent view snapshot (CarShareSingleAgentEnv.state_dict()); load it"
            " with CarShareSingleAgentEnv.load_state_dict()",
        ),
        (
            view.load_state_dict,
            par,
            "this is a parallel env snapshot (CarShareParallelEnv.state_dict()); load it with"
            " CarShareParallelEnv.load_state_dict()",
        ),
        (
            view.load_state_dict,
            sim,
            "this is a simulator snapshot (Simulator.state_dict(), or env.sim.state_dict()); load"
            " it with Simulator.load_state_dict(), or env.sim.load_state_dict()",
        ),
        (
            env.sim.load_state_dict,
            single,
            "this is a single-agent view snapshot (CarShareSingleAgentEnv.state_dict()); load it"
            " with CarShareSingleAgentEnv.load_state_dict()",
        ),
        (
            view.load_state_dict,
            {"format": "x"},
            "not a carshare-env snapshot (got a dict with format 'x'); make one with"
            " CarShareSingleAgentEnv.state_dict()",
        ),
        (
            env.sim.load_state_dict,
            None,
            "not a carshare-env snapshot (got a NoneType); make one with Simulator.state_dict(),"
            " or env.sim.state_dict()",
        ),
    ):
        with pytest.raises(ValueError) as err:
            load(state)
        assert str(err.value) == words
    assert env.load_state_dict(par)[0].keys() == set(env.possible_agents)


def _names(folder):
    return sorted(p.name for p in folder.iterdir())


def test_save_and_load_a_snapshot_file(tmp_path):
    """save_snapshot writes a snapshot of an env, the single-agent view (also behind
    gymnasium.make's wrappers) or a simulator; load_snapshot reads it back, and the restored
    env replays. The file is a plain pickle of the dict, and a plain pickle loads too."""
    import gymnasium

    env = make("grid_small", horizon_s=300)
    env.reset(seed=4)
    for _ in range(5):
        env.step({})
    path = carshare_env.save_snapshot(env, tmp_path / "warm.pkl")
    assert path == tmp_path / "warm.pkl" and _names(tmp_path) == ["warm.pkl"]
    here = [sorted(env.step({})[1].items()) for _ in range(3)]
    fresh = make("grid_small", horizon_s=300)
    fresh.load_state_dict(carshare_env.load_snapshot(str(path)))
    assert [sorted(fresh.step({})[1].items()) for _ in range(3)] == here
    with open(path, "rb") as f:  # the documented pickle route reads the helper's file
        assert pickle.load(f)["format"] == "carshare_env.env_snapshot"
    (tmp_path / "plain.pkl").write_bytes(pickle.dumps(env.state_dict()))
    assert carshare_env.load_snapshot(tmp_path / "plain.pkl")["steps"] == env._steps
    carshare_env.save_snapshot(env.state_dict(), path)  # a dict, over the old file
    assert carshare_env.load_snapshot(path)["steps"] == env._steps

    wrapped = gymnasium.make("carshare_env/CarShare-v1", scenario="grid_small", horizon_s=120)
    wrapped.reset(seed=0)
    carshare_env.save_snapshot(wrapped, tmp_path / "single.pkl")
    state = carshare_env.load_snapshot(tmp_path / "single.pkl")
    assert state["format"] == "carshare_env.single_agent_snapshot"
    CarShareSingleAgentEnv("grid_small", horizon_s=120).load_state_dict(state)

    carshare_env.save_snapshot(env.sim, tmp_path / "sim.pkl")
    env.sim.load_state_dict(carshare_env.load_snapshot(tmp_path / "sim.pkl"))
    assert _names(tmp_path) == ["plain.pkl", "sim.pkl", "single.pkl", "warm.pkl"]


def test_a_snapshot_file_is_replaced_whole_or_not_at_all(tmp_path, monkeypatch):
    """The file is written into a temporary file and renamed over the old one: a write that
    fails leaves the old file as it was, and no temporary file behind."""
    import os

    env = make("grid_small", horizon_s=300)
    env.reset(seed=0)
    path = carshare_env.save_snapshot(env, tmp_path / "warm.pkl")
    before = path.read_bytes()
    env.step({})

    def full_disk(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", full_disk)
    with pytest.raises(ValueError) as err:
        carshare_env.save_snapshot(env, path)
    assert str(err.value) == f"cannot write snapshot file '{path}': No space left on device"
    assert path.read_bytes() == before and _names(tmp_path) == ["warm.pkl"]


def test_saving_what_is_not_a_snapshot_is_one_line(tmp_path):
    env = make("grid_small", horizon_s=120)
    env.reset(seed=0)
    for source, words in (
        ([], "cannot save a list as a snapshot: save an env, a Simulator or what their"),
        ({"a": 1}, "cannot save a dict with format None as a snapshot"),
        (carshare_env.env("grid_small"), "the AEC view (carshare_env.env()) has no snapshot"),
    ):
        with pytest.raises(ValueError) as err:
            carshare_env.save_snapshot(source, tmp_path / "x.pkl")
        assert str(err.value).startswith(words), str(err.value)
    with pytest.raises(ValueError, match=r"^cannot write snapshot file '.*': no folder '.*nope'$"):
        carshare_env.save_snapshot(env, tmp_path / "nope" / "x.pkl")
    with pytest.raises(ValueError, match=r"^cannot write snapshot file '.*': it is a folder$"):
        carshare_env.save_snapshot(env, tmp_path)
    assert _names(tmp_path) == []


def test_a_bad_snapshot_file_is_one_line(tmp_path):
    """A missing, empty, truncated, damaged or foreign file, or a snapshot of another format
    version, is a ValueError of one line naming the file (the standard library's
    UnpicklingError or EOFError never reaches the caller)."""
    env = make("grid_small", horizon_s=120)
    env.reset(seed=0)
    state = env.state_dict()
    good = carshare_env.save_snapshot(state, tmp_path / "good.pkl").read_bytes()
    plain = pickle.dumps(state)
    flipped = bytearray(good)
    flipped[len(good) // 2] ^= 0xFF
    old = gzip.decompress(
        (Path(__file__).parent / "data" / "paper_campus_format2.pkl.gz").read_bytes()
    )
    version = (
        "env snapshot format version 2 does not match the version this carshare-env reads"
        f" ({snapshot.VERSION}): take the snapshot again with this version"
    )
    cases = {
        "empty.pkl": (b"", "is empty"),
        "text.pkl": (b"routing: {beta: 0.05}\n", "is not a carshare-env snapshot (not a pickle)"),
        "half.pkl": (good[: len(good) // 2], "does not unpickle ("),
        "cut.pkl": (plain[:-7], "does not unpickle ("),
        "flipped.pkl": (
            bytes(flipped),
            "is damaged: its contents do not match the checksum it was saved with",
        ),
        "list.pkl": (pickle.dumps([1, 2]), "is not a carshare-env snapshot (it holds a list)"),
        "dict.pkl": (
            pickle.dumps({"a": 1}),
            "is not a carshare-env snapshot (it holds a dict with format None)",
        ),
        "v2.pkl": (pickle.dumps({**state, "version": 2}), version),
        "format2.pkl": (old, version),
    }
    for name, (data, _) in cases.items():
        (tmp_path / name).write_bytes(data)
    for name, (_, words) in {**cases, "missing.pkl": (b"", "does not exist")}.items():
        with pytest.raises(ValueError) as err:
            carshare_env.load_snapshot(tmp_path / name)
        msg = str(err.value)
        assert msg.startswith(f"snapshot file '{tmp_path / name}'") and words in msg, msg
        assert "\n" not in msg and err.value.__cause__ is None
        assert err.value.__suppress_context__ or err.value.__context__ is None
    assert "truncated or damaged, or not a snapshot" in str(
        pytest.raises(ValueError, carshare_env.load_snapshot, tmp_path / "cut.pkl").value
    )
    with pytest.raises(ValueError, match=r"is a folder, not a file$"):
        carshare_env.load_snapshot(tmp_path)
