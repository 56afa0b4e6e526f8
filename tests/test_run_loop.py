"""The run loop every training engine shares, on a fake engine (no RL library): periodic work,
stop requests, signals, crash-save, the run folder's summary."""

import json
import os
import signal

import pytest
from carshare_agents.config import TrainConfig
from carshare_agents.run_loop import RunLoop, TrainingError, check_resume, new_run_folder


class FakeEngine(RunLoop):
    """Trains ``unit`` steps per unit; its 'models' are files holding the step counter."""

    def __init__(self, cfg, run_dir, unit=50, on_unit=None):
        super().__init__(cfg, None, run_dir)
        self.n, self.unit, self.on_unit = 0, unit, on_unit
        self.saved: list[int] = []
        self.closed = False

    def steps(self):
        return self.n

    def learn(self):
        while self.running():
            self.n += self.unit
            if self.on_unit is not None:
                self.on_unit(self)
            self.tick()

    def save_checkpoint(self):
        path = self.run_dir / "checkpoints" / f"step_{self.n:09d}"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(str(self.n))
        self.saved.append(self.n)
        return path

    def save_final(self):
        path = self.run_dir / "final_model"
        path.write_text(str(self.n))
        return path

    def close_loggers(self):
        self.closed = True


def _cfg(**kw):
    return TrainConfig(evaluation={"seeds": []}, **kw)


def test_checkpoints_and_progress_lines_fall_due_at_multiples_of_their_period(tmp_path, capsys):
    cfg = _cfg(total_timesteps=500, checkpoint_every_steps=120, progress_every_steps=200)
    result = FakeEngine(cfg, tmp_path).run()
    err = capsys.readouterr().err
    # due at the first step reaching 120, 240, ... ; the last checkpoint at the end
    assert result.num_timesteps == 500 and not result.interrupted
    assert [int(p.read_text()) for p in sorted((tmp_path / "checkpoints").iterdir())] == [
        150,
        250,
        400,
        500,
    ]
    lines = [line for line in err.splitlines() if line.startswith("[carshare-train] step")]
    assert [line.split()[2] for line in lines] == ["200/500", "400/500"]
    assert "[carshare-train] done: 500 steps in" in err
    assert result.final_model == tmp_path / "final_model" and result.best_model is None
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert list(summary) == [
        "num_timesteps",
        "interrupted",
        "best_metric",
        "primary_metric",
        "best_value",
        "last_session",
    ]
    assert summary["num_timesteps"] == 500 and summary["last_session"]["steps"] == 500


def test_a_stop_request_ends_training_after_the_unit_and_saves(tmp_path, capsys):
    def stop_at_200(loop):
        if loop.n == 200:
            loop.stop.signum = signal.SIGTERM

    cfg = _cfg(total_timesteps=1000, checkpoint_every_steps=100, progress_every_steps=100)
    loop = FakeEngine(cfg, tmp_path, on_unit=stop_at_200)
    result = loop.run()
    err = capsys.readouterr().err
    # no periodic work once the stop is requested (no progress line at 200), the last checkpoint
    assert loop.saved == [100, 200]
    progress = [line.split()[2] for line in err.splitlines() if "] step " in line]
    assert progress == ["100/1,000"]
    assert result.interrupted and result.signum == signal.SIGTERM
    assert result.num_timesteps == 200 and result.final_model is None
    assert "interrupted at step 200" in err
    assert json.loads((tmp_path / "summary.json").read_text())["interrupted"]


def test_sigterm_stops_cleanly_and_a_second_signal_at_once(tmp_path):
    before = signal.getsignal(signal.SIGTERM)

    def signal_at_100(loop):
        if loop.n == 100:
            os.kill(os.getpid(), signal.SIGTERM)

    loop = FakeEngine(_cfg(total_timesteps=1000, checkpoint_every_steps=0), tmp_path / "one")
    loop.on_unit = signal_at_100
    result = loop.run()
    assert result.interrupted and result.signum == signal.SIGTERM and loop.saved == [100]
    assert signal.getsignal(signal.SIGTERM) is before  # the handlers are restored

    def twice_at_100(loop):
        if loop.n == 100:
            os.kill(os.getpid(), signal.SIGTERM)
            os.kill(os.getpid(), signal.SIGTERM)  # raises KeyboardInterrupt at once
            raise AssertionError("not reached")

    loop = FakeEngine(_cfg(total_timesteps=1000, checkpoint_every_steps=0), tmp_path / "two")
    loop.on_unit = twice_at_100
    result = loop.run()
    assert result.interrupted and result.signum == signal.SIGTERM and loop.saved == [100]
    assert signal.getsignal(signal.SIGTERM) is before


def test_a_crash_saves_a_checkpoint_and_reraises(tmp_path, capsys):
    def crash_at_150(loop):
        if loop.n == 150:
            raise RuntimeError("boom")

    loop = FakeEngine(_cfg(total_timesteps=1000, checkpoint_every_steps=100), tmp_path)
    loop.on_unit = crash_at_150
    with pytest.raises(RuntimeError, match="boom"):
        loop.run()
    assert loop.saved == [100, 150] and loop.closed
    assert "training failed at step 150" in capsys.readouterr().err
    assert not (tmp_path / "summary.json").exists()


def test_run_folders_to_start_and_to_resume_are_checked(tmp_path):
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "x").write_text("")
    with pytest.raises(TrainingError, match="already exists"):
        new_run_folder(tmp_path / "used")
    assert new_run_folder(tmp_path / "new") == tmp_path / "new"
    with pytest.raises(TrainingError, match="does not exist"):
        check_resume(tmp_path / "missing", None, None)
    with pytest.raises(TrainingError, match="no config.yaml"):
        check_resume(tmp_path / "used", None, None)
    (tmp_path / "used" / "config.yaml").write_text("{}")
    with pytest.raises(TrainingError, match="another seed"):
        check_resume(tmp_path / "used", None, {"seed": 3})
    assert check_resume(tmp_path / "used", 500, None) == (
        tmp_path / "used",
        {"total_timesteps": 500},
    )
    assert check_resume(tmp_path / "used", None, {}) == (tmp_path / "used", None)
