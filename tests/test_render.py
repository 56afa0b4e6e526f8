"""Rendering: rgb_array frames, human mode without a display, and the evaluator's videos."""

import copy
import sys
import warnings

import carshare_baselines  # noqa: F401  fills the policy registry
import gymnasium
import numpy as np
import pytest
from pettingzoo.test import render_test

import carshare_env
from carshare_env.config import ConfigError
from carshare_env.envs import render as render_mod
from carshare_env.evaluation.cli import main

pytest.importorskip("matplotlib")

TINY = ["--set", "horizon_s=60", "--set", "traffic.warmup_s=0", "--no-plots", "--workers", "1"]


@pytest.fixture
def headless(monkeypatch):
    """No display, whatever the machine has (so human mode never opens a window here)."""
    monkeypatch.setattr(render_mod, "has_display", lambda: False)


def test_pettingzoo_render_test(headless):
    def env_fn(render_mode=None):
        return carshare_env.env(render_mode=render_mode, max_cycles=20)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # human mode warns that nothing is drawn
        render_test(env_fn)


def test_rgb_array_frames_and_what_they_show():
    env = carshare_env.parallel_env("paper_campus", render_mode="rgb_array", max_cycles=10)
    env.reset(seed=0)
    first = env.render()
    assert (
        isinstance(first, np.ndarray)
        and first.dtype == np.uint8
        and first.ndim == 3
        and first.shape[2] == 3
    )
    assert first.shape == (720, 960, 3)
    assert first.std() > 10  # not blank
    for _ in range(5):
        env.step({})
    later = env.render()
    assert later.shape == first.shape and not np.array_equal(later, first)
    # all edges very stale: the same state is drawn differently (redder)
    same = env.render()
    assert np.array_equal(same, later)  # a frame is a pure function of the state
    env.sim.twin.u_prime[:] = -1000.0
    stale = env.render()
    assert not np.array_equal(stale, same)
    red = lambda f: ((f[..., 0] > 100) & (f[..., 1] < 60) & (f[..., 2] < 60)).sum()  # noqa: E731
    assert red(stale) > red(same) + 1000
    env.close()


@pytest.mark.parametrize("color", ["density", "speed"])
def test_render_color_switch(color):
    env = carshare_env.parallel_env(
        "grid_small", render_mode="rgb_array", max_cycles=3, env={"render_color": color}
    )
    env.reset(seed=1)
    env.step({})
    frame = env.render()
    assert frame.shape == (720, 960, 3) and frame.dtype == np.uint8
    aoi = carshare_env.parallel_env("grid_small", render_mode="rgb_array", max_cycles=3)
    aoi.reset(seed=1)
    aoi.step({})
    assert not np.array_equal(frame, aoi.render())


def test_bad_render_options_are_rejected():
    with pytest.raises(ConfigError, match="render_color"):
        carshare_env.parallel_env("grid_small", env={"render_color": "rainbow"})
    with pytest.raises(ValueError, match="ansi"):
        carshare_env.parallel_env("grid_small", render_mode="ansi")


def test_rendering_does_not_change_the_episode():
    plain = carshare_env.parallel_env("paper_campus", max_cycles=30)
    drawn = carshare_env.parallel_env("paper_campus", render_mode="rgb_array", max_cycles=30)
    plain.reset(seed=4)
    drawn.reset(seed=4)
    drawn.render()
    while plain.agents:
        o1, r1, *_ = plain.step({})
        drawn.render()  # computes routes on the twin's cache at the current time
        o2, r2, *_ = drawn.step({})
        assert r1 == r2
        for a in o1:
            np.testing.assert_array_equal(o1[a]["observation"], o2[a]["observation"])
    assert plain.sim.t == drawn.sim.t and len(plain.sim.task_log) == len(drawn.sim.task_log)
    np.testing.assert_array_equal(plain.sim.twin.u_prime, drawn.sim.twin.u_prime)


def test_human_without_display_warns_once_and_draws_nothing(headless):
    env = carshare_env.parallel_env("grid_small", render_mode="human", max_cycles=3)
    env.reset(seed=0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        results = [env.render(), env.render()]
        env.step({})
        results.append(env.render())
    assert results == [None, None, None]
    msgs = [str(w.message) for w in caught if "human" in str(w.message)]
    assert len(msgs) == 1 and "no display" in msgs[0]
    assert env._renderer is None  # nothing was drawn
    env.close()


def test_render_accepts_and_ignores_extra_arguments():
    env = carshare_env.parallel_env("grid_small", render_mode="rgb_array", max_cycles=3)
    env.reset(seed=0)
    assert env.render("rgb_array").shape == (
        720,
        960,
        3,
    )  # RLlib's ParallelPettingZooEnv.render(mode)
    assert env.render(mode="human").shape == (720, 960, 3)  # the env's own mode wins
    plain = carshare_env.parallel_env("grid_small", max_cycles=3)
    plain.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert plain.render() is None


def test_single_agent_view_renders():
    env = gymnasium.make(
        carshare_env.ENV_ID, scenario="grid_small", max_cycles=3, render_mode="rgb_array"
    )
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (720, 960, 3) and frame.dtype == np.uint8
    assert env.unwrapped.metadata["render_fps"] > 0
    env.close()


def test_env_with_a_renderer_can_be_copied():
    env = carshare_env.parallel_env("grid_small", render_mode="rgb_array", max_cycles=5)
    env.reset(seed=0)
    env.render()
    twin = copy.deepcopy(env)
    assert twin._renderer is None
    np.testing.assert_array_equal(twin.render(), env.render())


def test_planned_route_starts_with_the_autopilot_hop_and_reaches_the_target():
    env = carshare_env.parallel_env("paper_campus", max_cycles=50)
    env.reset(seed=2)
    sim = env.sim
    for _ in range(50):
        deciding = sim.pending_decisions()
        if len(deciding):
            break
        env.step({})
    i = int(deciding[0])
    target = int(sim.fleet.target()[i])
    route = render_mod.planned_route(sim, i, sim.cfg.routing.beta, target)
    assert route[0] == int(sim.autopilot(np.array([i]))[0])
    assert int(sim.net.edge_dst[route[-1]]) == target
    assert all(sim.net.edge_dst[a] == sim.net.edge_src[b] for a, b in zip(route, route[1:]))
    # every CAV's drawn route reaches its target, along an episode on a grid
    grid = carshare_env.parallel_env("grid_small", max_cycles=40)
    grid.reset(seed=0)
    while grid.agents:
        g = grid.sim
        for c in range(g.n_cavs):
            tgt = int(g.fleet.target()[c])
            if tgt >= 0 and tgt != int(g.net.edge_dst[g.cav_edge[c]]):
                r = render_mod.planned_route(g, c, g.cfg.routing.beta, tgt)
                assert r and int(g.net.edge_dst[r[-1]]) == tgt
        grid.step({})


def test_missing_matplotlib_gives_the_install_hint(monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib.backends.backend_agg", None)
    env = carshare_env.parallel_env("grid_small", render_mode="rgb_array", max_cycles=3)
    env.reset(seed=0)
    with pytest.raises(ImportError, match=r"pip install carshare-env\[render\]"):
        env.render()


def test_evaluator_records_videos(tmp_path):
    pytest.importorskip("imageio")
    out = tmp_path / "eval"
    rc = main(
        [
            "--scenario",
            "paper_campus",
            "--policies",
            "aoi_shortest_path,shortest_path",
            "--seeds",
            "2",
            "--video",
            "1",
            "--side-by-side",
            "--out",
            str(out),
            *TINY,
        ]
    )
    assert rc == 0
    suffix = ".mp4" if render_mod.ffmpeg_available() else ".gif"
    names = sorted(p.name for p in (out / "videos").iterdir())
    assert names == [
        f"aoi_shortest_path_seed0{suffix}",
        f"shortest_path_seed0{suffix}",
        f"side_by_side_seed0{suffix}",
    ]
    if suffix == ".mp4":
        import imageio.v2 as iio

        reader = iio.get_reader(out / "videos" / "side_by_side_seed0.mp4")
        assert reader.get_meta_data()["size"] == (1920, 720)
        assert 2 <= reader.count_frames() <= 301
        reader.close()
        single = iio.get_reader(out / "videos" / "shortest_path_seed0.mp4")
        assert single.get_meta_data()["size"] == (960, 720)
        single.close()


def test_video_falls_back_to_gif_without_an_encoder(tmp_path, monkeypatch):
    monkeypatch.setattr(render_mod, "ffmpeg_available", lambda: False)
    out = tmp_path / "gif"
    with pytest.warns(UserWarning, match="GIF"):
        rc = main(
            [
                "--scenario",
                "grid_small",
                "--policies",
                "shortest_path",
                "--seeds",
                "1",
                "--video",
                "1",
                "--out",
                str(out),
                *TINY,
            ]
        )
    assert rc == 0
    gif = out / "videos" / "shortest_path_seed0.gif"
    from PIL import Image

    with Image.open(gif) as im:
        assert im.size == (960, 720) and im.n_frames >= 2


def test_side_by_side_needs_two_policies_and_video(tmp_path, capsys):
    out = ["--out", str(tmp_path / "out"), "--seeds", "1", *TINY]
    assert main(["--policies", "shortest_path", "--video", "1", "--side-by-side", *out]) == 2
    assert "--side-by-side" in capsys.readouterr().err
    assert main(["--policies", "aoi_shortest_path,shortest_path", "--side-by-side", *out]) == 2
    assert "--side-by-side" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()  # refused before the folder is made
