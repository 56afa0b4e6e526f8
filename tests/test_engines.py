"""Choosing the training engine (SB3 / RLlib) and the evaluation engine (process pool / Ray) from
the CLIs, the RLlib config, and the RLlib pieces that need no Ray (the RLlib suite in
tests/rllib runs the rest in its own venv)."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import numpy as np
import pytest
from carshare_agents.cli import main as train_main
from carshare_agents.rllib.checkpoint import accepts as rllib_accepts
from carshare_agents.rllib.env import RLlibObservationKeys
from carshare_agents.rllib.training import load_rllib_config
from conftest import python_without, random_masked_actions

import carshare_env
from carshare_env.config import ConfigError
from carshare_env.evaluation.cli import main as evaluate_main
from carshare_env.evaluation.policy import _LOADERS

ROOT = Path(__file__).resolve().parent.parent
RLLIB_CONFIG = ROOT / "configs" / "train" / "rllib_ppo_paper.yaml"
SB3_CONFIG = ROOT / "configs" / "train" / "maskable_ppo_paper.yaml"
HAS_RAY = importlib.util.find_spec("ray") is not None


def test_shipped_rllib_config_is_valid_and_typed():
    cfg = load_rllib_config(RLLIB_CONFIG)
    assert (
        cfg.engine == "rllib"
        and cfg.policy_sharing == "shared"
        and cfg.hyperparameters.fcnet_hiddens == (64, 64)
    )
    kw = cfg.hyperparameters.training_kwargs()
    assert kw["train_batch_size_per_learner"] == 3072 and kw["use_kl_loss"] is False
    assert (
        load_rllib_config(RLLIB_CONFIG, {"policy_sharing": "independent"}).policy_sharing
        == "independent"
    )


@pytest.mark.parametrize(
    "override, message",
    [
        ({"hyperparameters": {"lerning_rate": 1e-3}}, "unknown key 'hyperparameters.lerning_rate'"),
        ({"num_env_runners": -1}, "field 'num_env_runners'"),
        ({"hyperparameters": {"minibatch_size": 5000}}, "minibatch_size (5000) exceeds"),
        (
            {"evaluation": {"metric": "rush.peak_mean_aoi_s"}},
            "evaluation.metric 'rush.peak_mean_aoi_s'",
        ),
        ({"env_overrides": {"routing": {"betta": 1}}}, "env_overrides.routing.betta"),
        ({"policy_sharing": "role_conditioned"}, "field 'policy_sharing'"),
    ],
)
def test_bad_rllib_config_is_named(override, message):
    with pytest.raises(ConfigError) as err:
        load_rllib_config(RLLIB_CONFIG, override)
    assert message in str(err.value)


def test_engine_must_fit_the_config(tmp_path, capsys):
    assert (
        train_main(["--engine", "rllib", "--config", str(SB3_CONFIG), "--out", str(tmp_path / "a")])
        == 2
    )
    assert "does not fit the training config" in capsys.readouterr().err
    assert (
        train_main(["--engine", "sb3", "--config", str(RLLIB_CONFIG), "--out", str(tmp_path / "b")])
        == 2
    )
    assert "is for rllib" in capsys.readouterr().err
    assert (
        train_main(
            ["--config", str(SB3_CONFIG), "--address", "127.0.0.1:1", "--out", str(tmp_path / "c")]
        )
        == 2
    )
    assert "apply to --engine rllib" in capsys.readouterr().err
    assert not any((tmp_path / n).exists() for n in "abc")


def test_rllib_config_errors_come_before_ray(tmp_path, capsys):
    argv = [
        "--config",
        str(RLLIB_CONFIG),
        "--out",
        str(tmp_path / "x"),
        "--set",
        "hyperparameters.lr=-1",
    ]
    assert train_main(argv) == 2
    assert "field 'hyperparameters.lr'" in capsys.readouterr().err


@pytest.mark.skipif(HAS_RAY, reason="ray is installed here")
def test_rllib_engines_without_ray_are_clear_errors(tmp_path, capsys):
    assert (
        train_main(
            ["--engine", "rllib", "--config", str(RLLIB_CONFIG), "--out", str(tmp_path / "r")]
        )
        == 2
    )
    assert "needs the rllib extra" in capsys.readouterr().err
    argv = [
        "--policies",
        "aoi_shortest_path",
        "--seeds",
        "1",
        "--no-plots",
        "--out",
        str(tmp_path / "e"),
        "--set",
        "horizon_s=60",
        "--set",
        "traffic.warmup_s=0",
        "--engine",
        "ray",
    ]
    assert evaluate_main(argv) == 2
    assert "needs ray" in capsys.readouterr().err


def test_ray_address_needs_the_ray_engine(tmp_path, capsys):
    argv = [
        "--policies",
        "aoi_shortest_path",
        "--seeds",
        "1",
        "--no-plots",
        "--out",
        str(tmp_path / "e"),
        "--set",
        "horizon_s=60",
        "--address",
        "127.0.0.1:6379",
    ]
    assert evaluate_main(argv) == 2
    assert "needs engine 'ray'" in capsys.readouterr().err


def test_rllib_loader_is_registered_and_ignores_other_checkpoints(tmp_path):
    assert "rllib" in [name for name, _, _ in _LOADERS]
    (tmp_path / "model.zip").write_bytes(b"PK\x05\x06" + b"\0" * 18)
    assert not rllib_accepts(tmp_path / "model.zip")
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_text("engine: rllib\n")
    assert not rllib_accepts(run)  # an RLlib run folder without any checkpoint
    (run / "config.yaml").write_text("algorithm: maskable_ppo\n")
    assert not rllib_accepts(run)


def test_rllib_observation_keys_wrapper_over_an_episode():
    env = RLlibObservationKeys(carshare_env.parallel_env("paper_campus", max_cycles=25))
    space = env.observation_space("cav_0")
    obs, _ = env.reset(seed=4)
    rng = np.random.default_rng(0)
    while env.agents:
        assert all(space.contains(o) for o in obs.values())
        obs, _, _, truncs, infos = env.step(random_masked_actions(obs, rng))
    assert all(truncs.values())
    stats = infos["cav_0"]["carshare_episode"]
    assert (
        stats["invalid_actions"] == 0
        and stats["sim_time_s"] > 0
        and "delivery" in stats["reward_components"]
    )


def test_ray_client_addresses_turn_on_token_auth_when_a_token_exists(tmp_path, monkeypatch):
    from carshare_env.evaluation.ray_engine import _client_token_auth

    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_AUTH")}
    monkeypatch.setattr(os, "environ", {**env, "HOME": str(tmp_path)})  # the helper sets os.environ
    _client_token_auth()
    assert "RAY_AUTH_MODE" not in os.environ  # no token: nothing to send
    (tmp_path / ".ray").mkdir()
    (tmp_path / ".ray" / "auth_token").write_text("t")
    _client_token_auth()
    assert os.environ["RAY_AUTH_MODE"] == "token"
    os.environ["RAY_AUTH_MODE"] = "disabled"
    _client_token_auth()
    assert os.environ["RAY_AUTH_MODE"] == "disabled"  # an explicit mode is kept


def test_rllib_pieces_need_no_stable_baselines3():
    # the rllib extra does not install SB3: the RLlib wrapper, config and loader must not import it
    code = (
        "import carshare_env, carshare_agents\n"
        "from carshare_agents.rllib.env import RLlibObservationKeys\n"
        "from carshare_agents.rllib.training import load_rllib_config\n"
        "load_rllib_config('configs/train/rllib_ppo_paper.yaml')\n"
        "env = RLlibObservationKeys(carshare_env.parallel_env('grid_small', max_cycles=3))\n"
        "obs, _ = env.reset(seed=0)\n"
        "while env.agents:\n"
        "    obs, _, _, _, infos = env.step({a: 0 for a in obs})\n"
        "assert 'carshare_episode' in infos['cav_0']\n"
    )
    proc = python_without(("stable_baselines3", "sb3_contrib"), code)
    assert proc.returncode == 0, proc.stderr
