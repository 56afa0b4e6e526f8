"""The suite command on a tiny test suite: layout, leaderboard, resume, the policy file, the CLI."""

import json

import carshare_baselines  # noqa: F401  fills the registry
import jsonschema
import pytest
import yaml

from carshare_env import benchmark
from carshare_env.config import ConfigError, load_config
from carshare_env.evaluation import suite
from carshare_env.evaluation.cli import main
from carshare_env.evaluation.outputs import schema

REFS = (
    "random",
    "aoi_shortest_path",
)  # stand-ins for the tuned rule and the perfect-information rule


def _task_yaml(path, name, task_id, extra=None):
    cfg = load_config(
        "paper_campus",
        {
            "horizon_s": 240,
            "traffic": {
                "warmup_s": 0,
                "volume": [],
                "incidents": [],
                "phases": [
                    {"name": "normal", "start_s": 0},
                    {"name": "congestion", "start_s": 120},
                ],
            },
            "task": {
                "id": task_id,
                "version": 0,
                "test_episodes": 3,
                "seeds": {
                    "train": {"start": 1000, "stop": 2000},
                    "validation": {"start": 500, "stop": 600},
                    "test": {"start": 0, "stop": 10},
                },
            },
            **(extra or {}),
        },
    )
    doc = cfg.model_dump(mode="json")
    doc["name"] = name
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return str(path)


@pytest.fixture
def tiny_suite(tmp_path, monkeypatch):
    a = _task_yaml(tmp_path / "tiny_a.yaml", "tiny_a", "test/TinyA-v0")
    b = _task_yaml(tmp_path / "tiny_b.yaml", "tiny_b", "test/TinyB-v0", {"fleet": {"n_cavs": 2}})
    monkeypatch.setitem(benchmark.SUITES, "tiny-v0", (a, b))
    return "tiny-v0"


def _counting(monkeypatch):
    calls = []
    real = suite._run_one

    def counted(job):
        calls.append(job[:2] + (job[4],))  # (scenario, policy name, seed)
        return real(job)

    monkeypatch.setattr(suite, "_run_one", counted)
    return calls


def test_suite_writes_one_file_per_task_and_policy_and_a_leaderboard(tiny_suite, tmp_path):
    out = tmp_path / "suite"
    board = suite.run_suite(
        tiny_suite, out, ["shortest_path"], workers=1, references=REFS, progress=False
    )
    files = sorted(p.relative_to(out).as_posix() for p in (out / "results").rglob("*.json"))
    assert files == [
        f"results/{t}/{p}.json"
        for t in ("TinyA-v0", "TinyB-v0")
        for p in ("aoi_shortest_path", "random", "shortest_path")
    ]
    doc = json.loads((out / "results" / "TinyA-v0" / "shortest_path.json").read_text())
    assert (
        doc["layout_version"] == 1
        and doc["task_id"] == "test/TinyA-v0"
        and doc["policy"] == "shortest_path"
    )
    assert list(doc["episodes"]) == [
        "0",
        "1",
        "2",
    ]  # the first test_episodes seeds of the test range
    assert {"summary", "tasks", "travel_times_s", "requests"} <= set(doc["episodes"]["0"])
    for t in ("TinyA-v0", "TinyB-v0"):
        metrics = json.loads((out / "tasks" / t / "metrics.json").read_text())
        jsonschema.validate(metrics, schema())
        assert (
            metrics["paired"]["baseline"] == "random"
            and metrics["normalised_score"]["zero"] == "random"
        )
    suite_doc = json.loads((out / "suite.json").read_text())
    assert [t["id"] for t in suite_doc["tasks"]] == ["test/TinyA-v0", "test/TinyB-v0"]
    text = (out / "leaderboard.md").read_text()
    assert "| test/TinyA-v0 | 3 |" in text and "**IQM**" in text and "percentile bootstrap" in text
    assert board["policies"] == ["random", "aoi_shortest_path", "shortest_path"]
    assert set(board["iqm"]) == set(board["policies"]) == set(board["iqm_relative_to_zero"])
    assert board["iqm_relative_to_zero"]["random"]["iqm"] == 0.0  # the rule against itself
    assert "IQM of the paired difference" in text


def test_resume_recomputes_nothing_finished(tiny_suite, tmp_path, monkeypatch):
    out = tmp_path / "suite"
    calls = _counting(monkeypatch)
    first = suite.run_suite(
        tiny_suite, out, ["shortest_path"], quick=True, workers=1, references=REFS, progress=False
    )
    assert len(calls) == 2 * 3 * suite.QUICK_SEEDS
    calls.clear()
    again = suite.run_suite(
        tiny_suite,
        out,
        ["shortest_path"],
        quick=True,
        resume=True,
        workers=1,
        references=REFS,
        progress=False,
    )
    assert calls == [] and again == first
    # drop one finished seed: resume runs exactly that episode, and the leaderboard is the same
    path = out / "results" / "TinyB-v0" / "random.json"
    doc = json.loads(path.read_text())
    del doc["episodes"]["1"]
    path.write_text(json.dumps(doc))
    again = suite.run_suite(
        tiny_suite,
        out,
        ["shortest_path"],
        quick=True,
        resume=True,
        workers=1,
        references=REFS,
        progress=False,
    )
    assert [c[1:] for c in calls] == [("random", 1)] and again == first
    # a full run after the quick one keeps the quick seeds (a prefix of the test seeds)
    calls.clear()
    suite.run_suite(
        tiny_suite, out, ["shortest_path"], resume=True, workers=1, references=REFS, progress=False
    )
    assert sorted({c[2] for c in calls}) == [2]


def test_out_folder_needs_resume_or_overwrite(tiny_suite, tmp_path):
    out = tmp_path / "suite"
    suite.run_suite(tiny_suite, out, [], quick=True, workers=1, references=REFS, progress=False)
    with pytest.raises(ConfigError, match="--resume"):
        suite.run_suite(tiny_suite, out, [], quick=True, workers=1, references=REFS, progress=False)
    with pytest.raises(ConfigError, match="exclude"):
        suite.run_suite(
            tiny_suite,
            out,
            [],
            quick=True,
            resume=True,
            overwrite=True,
            references=REFS,
            progress=False,
        )
    # a results file written for another policy spec is not silently reused
    path = out / "results" / "TinyA-v0" / "random.json"
    doc = json.loads(path.read_text())
    doc["spec"] = "something_else"
    path.write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match="another spec"):
        suite.run_suite(
            tiny_suite, out, [], quick=True, resume=True, workers=1, references=REFS, progress=False
        )
    (out / "results" / "TinyA-v0" / "stale.json").write_text("{}")
    (out / "notes.txt").write_text("mine")
    suite.run_suite(
        tiny_suite, out, [], quick=True, overwrite=True, workers=1, references=REFS, progress=False
    )
    assert json.loads(path.read_text())["spec"] == "random"
    assert not (out / "results" / "TinyA-v0" / "stale.json").exists()  # --overwrite starts clean
    assert (out / "notes.txt").read_text() == "mine"  # and leaves other files alone


def test_a_folder_without_suite_results_is_used_as_it_is(tiny_suite, tmp_path):
    out = tmp_path / "suite"
    out.mkdir()
    (out / "README.txt").write_text("notes")
    suite.run_suite(tiny_suite, out, [], quick=True, workers=1, references=REFS, progress=False)
    assert (out / "leaderboard.md").is_file() and (out / "README.txt").is_file()


def test_policy_file_maps_tasks_to_their_policies(tiny_suite, tmp_path):
    pf = tmp_path / "policies.yaml"
    pf.write_text("policies: [shortest_path]\ntasks:\n  TinyB-v0: {oracle: oracle_shortest_path}\n")
    board = suite.run_suite(
        tiny_suite,
        tmp_path / "suite",
        policies_file=pf,
        quick=True,
        workers=1,
        references=REFS,
        progress=False,
    )
    cells = {row["task"]: set(row["cells"]) for row in board["tasks"]}
    assert cells["test/TinyA-v0"] == {"random", "aoi_shortest_path", "shortest_path"}
    assert cells["test/TinyB-v0"] == {"random", "aoi_shortest_path", "shortest_path", "oracle"}
    assert board["iqm"]["oracle"]["skipped_tasks"] == ["test/TinyA-v0"]
    pf.write_text("tasks:\n  NoSuchTask-v0: [shortest_path]\n")
    with pytest.raises(ConfigError, match="unknown task"):
        suite.run_suite(
            tiny_suite,
            tmp_path / "suite2",
            policies_file=pf,
            quick=True,
            references=REFS,
            progress=False,
        )


def test_suite_from_the_command_line(tiny_suite, tmp_path, capsys):
    out = tmp_path / "suite"
    rc = main(
        [
            "--suite",
            tiny_suite,
            "--quick",
            "--policies",
            "shortest_path",
            "--references",
            "random,aoi_shortest_path",
            "--out",
            str(out),
            "--workers",
            "1",
        ]
    )
    assert rc == 0
    printed = capsys.readouterr().out
    assert "leaderboard" in printed and "**IQM**" in printed
    assert (
        len(json.loads((out / "suite.json").read_text())["tasks"][0]["seeds"]) == suite.QUICK_SEEDS
    )
    assert (
        main(
            [
                "--suite",
                tiny_suite,
                "--quick",
                "--out",
                str(out),
                "--references",
                "random,aoi_shortest_path",
            ]
        )
        == 2
    )
    assert "--resume" in capsys.readouterr().err
    assert main(["--suite", tiny_suite, "--set", "horizon_s=60", "--out", str(tmp_path / "x")]) == 2
    assert "does not apply to --suite" in capsys.readouterr().err
    assert main(["--suite", "no-such-suite", "--out", str(tmp_path / "y")]) == 2
    assert (
        main(
            [
                "--suite",
                tiny_suite,
                "--seeds",
                "11",
                "--references",
                "random,aoi_shortest_path",
                "--out",
                str(tmp_path / "w"),
            ]
        )
        == 2
    )  # the test range holds 10
    assert "has 10 test seeds" in capsys.readouterr().err
    assert main(["--quick", "--out", str(tmp_path / "z")]) == 2


SUITE_REFUSED = [
    (["--references", "random,random"], "--references names 'random' twice"),
    (["--references", "random,no_such_policy"], "--references ONE: unknown policy"),
    (["--references", "no_such_policy,random"], "--references ZERO: unknown policy"),
    (["--references", "random"], "--references expects ZERO,ONE"),
    (["--policies", "shortest_path,shortest_path"], "duplicate policy name(s)"),
    (["--policies", "no_such_policy"], "unknown policy 'no_such_policy'"),
    (["--policies", ","], "--policies names no policy"),
    (["--seeds", "0-4"], "--seeds is a number of seeds, got '0-4'; with --suite"),
    (["--seeds", "11"], "has 10 test seeds"),
    (["--quick", "--seeds", "2"], "drop --seeds or --quick"),
    (["--side-by-side"], "--side-by-side does not apply to --suite"),
    (["--tune-seeds", "30"], "--tune-seeds does not apply to --suite"),
    (["--workers", "0"], "--workers must be >= 1"),
    (["--policies-file", "no_such_file.yaml"], "cannot read the suite policy file"),
]


@pytest.mark.parametrize("args, words", SUITE_REFUSED, ids=[" ".join(a) for a, _ in SUITE_REFUSED])
def test_a_refused_suite_is_one_line_and_creates_no_folder(
    tiny_suite, tmp_path, capsys, monkeypatch, args, words
):
    calls = _counting(monkeypatch)
    out = tmp_path / "suite"
    argv = ["--suite", tiny_suite, "--out", str(out), "--workers", "1"]
    if "--references" not in args:
        argv += ["--references", ",".join(REFS)]
    assert main([*argv, *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err, err
    assert not out.exists() and calls == []


@pytest.mark.parametrize(
    "doc, where",
    [
        ("policies: {aoi_shortest_path: random}\n", "policies maps 'aoi_shortest_path'"),
        (
            "tasks:\n  TinyB-v0: {perfect_info_aoi_shortest_path: shortest_path}\n",
            "tasks.TinyB-v0 maps 'perfect_info_aoi_shortest_path'",
        ),
    ],
)
def test_a_policy_file_cannot_replace_a_score_reference(tiny_suite, tmp_path, capsys, doc, where):
    """The normalised score's references are the task's: a policy file that maps the tuned
    rule's (or the perfect-information rule's) name to another policy is refused."""
    pf = tmp_path / "policies.yaml"
    pf.write_text(doc)
    out = tmp_path / "suite"
    assert main(["--suite", tiny_suite, "--policies-file", str(pf), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert where in err and "reference" in err and "always runs as itself" in err, err
    assert not out.exists()
    with pytest.raises(ConfigError, match="always runs as itself"):
        suite.run_suite(tiny_suite, out, policies_file=pf, progress=False)
    # under a name of its own the same policy is welcome, and a reference may name itself
    refs = (suite.stats.SCORE_ZERO, suite.stats.SCORE_ONE)
    named = {"random_too": "random", refs[0]: refs[0]}
    suite.check_not_a_reference(named, refs, "policies")


def test_identical_references_define_no_score(tiny_suite, tmp_path):
    with pytest.raises(ConfigError, match="names 'random' twice"):
        suite.run_suite(tiny_suite, tmp_path / "s", references=("random", "random"))
    assert not (tmp_path / "s").exists()


def test_suite_progress_in_a_log_is_one_line_per_episode(tmp_path, capsys, monkeypatch):
    """stderr that is no terminal (a log file, CI; capsys here) gets the single-run evaluator's
    counter lines, never a bar redrawn with carriage returns."""
    one = _task_yaml(tmp_path / "one.yaml", "one", "test/One-v0")
    monkeypatch.setitem(benchmark.SUITES, "one-v0", (one,))
    argv = ["--suite", "one-v0", "--seeds", "1", "--policies", "shortest_path", "--workers", "1"]
    refs = ["--references", ",".join(REFS)]
    assert main([*argv, *refs, "--out", str(tmp_path / "suite")]) == 0
    err = capsys.readouterr().err
    assert "\r" not in err
    lines = [x for x in err.splitlines() if "episodes done" in x]
    assert [x.split(" (")[0] for x in lines] == [
        f"carshare-evaluate: {i}/3 episodes done" for i in (1, 2, 3)
    ]
    assert lines[0].endswith("(One-v0: random)")


class _Terminal:
    def __init__(self) -> None:
        self.text = ""

    def isatty(self) -> bool:
        return True

    def write(self, s: str) -> None:
        self.text += s

    def flush(self) -> None:
        pass


def test_progress_on_a_terminal_is_a_bar_and_in_a_log_lines():
    from io import StringIO

    from carshare_env.evaluation.progress import episode_counter, print_progress

    log = StringIO()
    step = episode_counter(2, stream=log)
    step("a")
    step("b")
    assert log.getvalue() == (
        "carshare-evaluate: 1/2 episodes done (a)\ncarshare-evaluate: 2/2 episodes done (b)\n"
    )
    tty = _Terminal()
    print_progress(1, 2, stream=tty)
    print_progress(2, 2, stream=tty)
    assert tty.text.count("\r") == 2 and tty.text.endswith("2/2 episodes\x1b[K\n")
