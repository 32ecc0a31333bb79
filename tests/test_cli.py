"""The command line on the tiny preset, as a user runs it: in this process
(`competency.cli.main`, as the script calls it), but for two true end-to-end runs in a
subprocess (the demo, and a training killed with SIGKILL)."""

import json
import os
import re
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import torch

import competency as cp
from conftest import competency as run


def run_in_a_subprocess(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "competency.cli", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "OMP_NUM_THREADS": "1"},  # one torch thread, as this process's
    )


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    r = run(
        "collect",
        "--variant",
        "cartpole-stochastic",
        "--preset",
        "tiny",
        "--out",
        "data.npz",
        cwd=d,
    )
    assert r.returncode == 0, r.stderr
    for kind in ("rvae", "rnn", "mlp"):
        r = run(
            "train", "data.npz", "--model", kind, "--preset", "tiny", "--out", f"{kind}.pt", cwd=d
        )
        assert r.returncode == 0, r.stderr
        assert "trained" in r.stdout
    return d


def test_collect_train_assess(workdir):
    assert (workdir / "data.npz").exists() and (workdir / "rvae.pt").exists()
    r = run(
        "assess",
        "rvae.pt",
        "--preset",
        "tiny",
        "--state",
        "0.1,0,0.05,0",
        "--samples",
        "20",
        cwd=workdir,
    )
    assert r.returncode == 0, r.stderr
    assert "with agent lqr" in r.stdout  # tiny names no agent: the task's first
    assert "% confidence (95% interval" in r.stdout and "20 forecasts" in r.stdout
    assert "time the pole stays upright: median" in r.stdout


def test_an_ensemble_trains_and_assesses_with_its_spread_and_self_confidence(workdir):
    args = ["--preset", "tiny", "--model", "mlp", "--ensemble", "2", "--out", "ens.pt"]
    r = run("train", "data.npz", *args, cwd=workdir)
    assert r.returncode == 0, r.stderr
    assert "trained mlp-x2" in r.stdout
    state = ["--state", "0.1,0,0.05,0", "--samples", "20", "--standard", "time_upright>=3"]
    r = run("assess", "ens.pt", "--preset", "tiny", *state, cwd=workdir)
    assert r.returncode == 0, r.stderr
    assert "Probabilistic MLP x2 forecasts" in r.stdout
    assert "20 forecasts; the 2 models disagree:" in r.stdout
    assert "(FaMSeC outcome assessment, -1 to 1) that time_upright >= 3 s" in r.stdout


def test_an_ensemble_trains_its_members_on_every_episode_unless_bootstrap(workdir):
    args = ["--preset", "tiny", "--model", "mlp", "--ensemble", "2", "--epochs", "1"]
    for flag, name in ((["--bootstrap"], "boot.pt"), ([], "seeds.pt")):
        r = run("train", "data.npz", *args, *flag, "--out", name, cwd=workdir)
        assert r.returncode == 0, r.stderr
    boot, seeds = cp.load_model(workdir / "boot.pt"), cp.load_model(workdir / "seeds.pt")
    assert boot.bootstrap and not seeds.bootstrap
    # member 0 starts from the same weights in both; only the episodes it sees differ
    first = [next(m.members[0].parameters()) for m in (boot, seeds)]
    assert first[0].shape == first[1].shape and not torch.equal(*first)


def test_a_training_whose_output_is_not_a_terminal_prints_a_line_per_epoch(workdir):
    args = ["--model", "rnn", "--preset", "tiny", "--epochs", "3", "--out", "lines.pt"]
    r = run("train", "data.npz", *args, cwd=workdir)
    assert r.returncode == 0, r.stderr
    lines = [line for line in r.stdout.splitlines() if line.startswith("rnn ")]
    assert [line.split()[1:3] for line in lines] == [["1/3", "epochs"], ["2/3", "epochs"],
                                                     ["3/3", "epochs"]]  # fmt: skip
    assert all(re.search(r"  val \d+\.\d{3}  \[\d+\.\d s", line) for line in lines), lines


def test_a_bar_of_steps_prints_a_line_every_few_seconds_and_one_at_the_end(capsys, monkeypatch):
    from competency import _progress

    with _progress.progress_bar("forecast x", 3) as advance:
        advance()
        advance()
        advance()
    assert re.fullmatch(r"forecast x 3/3 steps  \[\d+\.\d s\]\n", capsys.readouterr().out)
    monkeypatch.setattr(_progress, "EVERY", 0.0)
    with _progress.progress_bar("forecast x", 3) as advance:
        for _ in range(3):
            advance()
    done = [line.split()[2] for line in capsys.readouterr().out.splitlines()]
    assert done == ["1/3", "2/3", "3/3"]
    with _progress.progress_bar("forecast x", 3, enabled=False) as advance:
        advance()
    assert capsys.readouterr().out == ""


def test_validate_prints_the_table_and_writes_the_plot(workdir):
    r = run("validate", "rvae.pt", "--data", "data.npz", "--samples", "4", cwd=workdir)
    assert r.returncode == 0, r.stderr
    assert "\n| data | 48 | " in r.stdout and "90% coverage" in r.stdout  # a row per file
    assert (workdir / "validation.png").read_bytes()[:4] == b"\x89PNG"


def test_evaluate_scores_given_checkpoints_and_writes_a_report(workdir):
    r = run(
        "evaluate",
        "--preset",
        "tiny",
        "--model",
        "rvae.pt",
        "--model",
        "rnn.pt",
        "--model",
        "mlp.pt",
        "--out",
        "report",
        "--standard",
        "time_upright>=3",
        cwd=workdir,
    )
    assert r.returncode == 0, r.stderr
    for name in ("Recurrent VAE", "Deterministic RNN", "Probabilistic MLP", "Oracle"):
        assert name in r.stdout
    for bar in ("real rollouts", "forecast rvae", "forecast rnn", "forecast mlp"):  # progress
        assert re.search(rf"^{bar} (\d+)/\1 steps  \[\d+\.\d s\]$", r.stdout, re.M), bar
    said = "(FaMSeC outcome assessment, -1 to 1) that time_upright >= 3 s"
    assert r.stdout.count(said) == 6  # each model's statement about each of two instances
    assert said in (workdir / "report" / "report.md").read_text()
    results = json.loads((workdir / "report" / "results.json").read_text())
    assert set(results["models"]) == {"rvae", "rnn", "mlp"}
    assert 0 <= results["oracle"] <= 0.25
    for m in results["models"].values():
        lo, hi = m["rerun_interval"]
        assert lo <= m["rerun_brier"] <= hi and m["rerun_brier"] >= 0
    paired = results["paired"]
    assert paired["reference"] == "rvae"
    for score in ("rerun_brier", "brier"):
        assert set(paired[score]) == {"rnn", "mlp"}
    for other, d in paired["rerun_brier"].items():
        gap = results["models"]["rvae"]["rerun_brier"] - results["models"][other]["rerun_brier"]
        assert d["mean"] == pytest.approx(gap) and d["low"] <= d["mean"] <= d["high"]
    png = (workdir / "report" / "calibration.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    report = (workdir / "report" / "report.md").read_text()
    assert "| Oracle (floor) |" in report and "| Brier vs R re-runs [95%] |" in report
    for row in ("| RVAE - RNN |", "| RVAE - MLP |"):
        assert row in report


def test_demo_runs_end_to_end_on_the_tiny_preset(tmp_path):
    r = run_in_a_subprocess("demo", "--preset", "tiny", "--out", "rep", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("Starting state") == 2 and "Real environment" in r.stdout
    assert (tmp_path / "rep" / "calibration.png").exists()
    assert "| RVAE - MLP |" in (tmp_path / "rep" / "report.md").read_text()
    assert "re-runs" in r.stdout and "RVAE - MLP" in r.stdout  # the printed table, too


@pytest.mark.parametrize(
    "args,message",
    [
        (["evaluate", "--variant", "cartpole-windy", "--preset", "tiny"], "unknown variant"),
        (["evaluate", "--preset", "huge"], "unknown preset 'huge'"),
        (["train", "data.npz", "--model", "gan"], "unknown model 'gan'"),
        (["train", "missing.npz"], "does not exist"),
        (["train", "."], "is a directory"),
        (["train", "rvae.pt"], "not a competency data file"),
        (["assess", "data.npz"], "not a competency checkpoint"),
        (["assess", "rvae.pt", "--state", "0.1,0"], "needs 4 numbers"),
        (["assess", "rvae.pt", "--state", "0,nan,0,0"], "NaN"),
        (["assess", "rvae.pt", "--state", "a,b,c,d"], "separated by commas"),
        (["assess", "rvae.pt", "--preset", "tiny", "--samples", "0"], "--samples must be >= 1"),
        (["assess", "rvae.pt", "--agent", "ppo"], "unknown agent"),
        (["assess", "rvae.pt", "--device", "cuda:7"], "cuda"),
        (["train", "data.npz", "--preset", "tiny", "--epochs", "0"], "epochs must be >= 1"),
        (["collect", "--preset", "tiny", "--seed", "-3"], "--seed must lie in"),
        (["collect", "--preset", "tiny", "--episodes", "0"], "--episodes must be >= 1"),
        (["assess", "rvae.pt", "--instance", "-1"], "--instance is a reset seed"),
        (["train", "data.npz", "--resume", "--out", "fresh.pt"], "nothing to resume"),
        (["train", "data.npz", "--preset", "tiny", "--ensemble", "0"], "at least one member"),
        (["train", "data.npz", "--preset", "tiny", "--bootstrap"], "give --ensemble E too"),
        (["assess", "rvae.pt", "--standard", "speed<=3"], "unknown outcome 'speed'"),
        (["validate", "rvae.pt", "--data", "rvae.pt"], "not a competency data file"),
        (["assess", "rvae.pt", "--standard", "time_upright=3"], "a standard reads"),
    ],
)
def test_bad_input_gives_one_line_and_no_traceback(workdir, args, message):
    r = run(*args, cwd=workdir)
    assert r.returncode != 0
    assert message in r.stderr, r.stderr
    assert "Traceback" not in r.stderr + r.stdout
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_evaluate_with_the_mpc_agent_trains_its_planner(workdir):
    r = run(
        "evaluate",
        "--preset",
        "tiny",
        "--agent",
        "mpc",
        "--instances",
        "3",
        "--samples",
        "2",
        "--real",
        "2",
        "--model",
        "rnn.pt",
        "--planner-precision",
        "bfloat16",
        cwd=workdir,
    )
    assert r.returncode == 0, r.stderr
    assert "Deterministic RNN" in r.stdout and "Oracle" in r.stdout


def test_the_planner_precision_reaches_the_presets_planner():
    from competency import inputs
    from competency.presets import get_preset

    p = get_preset("quick")
    assert inputs.planning(p, None) is p
    low = inputs.planning(p, "bfloat16")
    assert low.mpc.precision == "bfloat16" and p.mpc.precision == "float32"
    assert low.mpc.horizon == p.mpc.horizon and low.n_instances == p.n_instances


@pytest.mark.parametrize(
    "args,message",
    [
        (["assess", "rvae.pt", "--agent", "mpc", "--planner", "data.npz"], "not a competency"),
        (["evaluate", "--preset", "tiny", "--instances", "0"], "--instances must be >= 1"),
        (["evaluate", "--preset", "tiny", "--real", "1"], "--real must be >= 2"),
        (
            ["evaluate", "--preset", "tiny", "--planner-precision", "fp8"],
            "--planner-precision must be one of float32, bfloat16, float16",
        ),
    ],
)
def test_bad_agent_input_gives_one_line(workdir, args, message):
    r = run(*args, cwd=workdir)
    assert r.returncode != 0 and message in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_a_killed_training_resumes_and_ends_as_an_unbroken_run(tmp_path):
    import signal
    import time

    import torch
    from safetensors.torch import load_file

    r = run("collect", "--preset", "tiny", "--episodes", "600", "--out", "d.npz", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    args = ["train", "d.npz", "--model", "rnn", "--preset", "tiny", "--epochs", "40"]
    assert run(*args, "--out", "whole.pt", cwd=tmp_path).returncode == 0
    state = tmp_path / "cut.pt.train-state"
    proc = subprocess.Popen(
        [sys.executable, "-m", "competency.cli", *args, "--out", "cut.pt"],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env={**os.environ, "OMP_NUM_THREADS": "1"},  # one torch thread, as this process's
    )
    deadline = time.time() + 120
    while not state.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    time.sleep(0.3)  # a few more epochs, then kill it mid-run
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert state.exists() and not (tmp_path / "cut.pt").exists()
    r = run(*args, "--out", "cut.pt", "--resume", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert not state.exists()
    whole, cut = load_file(tmp_path / "whole.pt"), load_file(tmp_path / "cut.pt")
    for k in whole:
        torch.testing.assert_close(whole[k], cut[k], rtol=0, atol=0)


def test_histogram_and_assess_on_the_pusher(tmp_path):
    r = run(
        "histogram",
        "--variant",
        "pusher-stochastic",
        "--instance",
        "3",
        "--preset",
        "tiny",
        "--real",
        "4",
        "--samples",
        "4",
        "--out",
        "outcomes.png",
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    png = tmp_path / "outcomes.png"
    assert png.read_bytes()[:4] == b"\x89PNG" and png.stat().st_size > 20_000
    for name in ("time for the ball to reach the target", "the ball's top speed"):
        assert name in r.stdout
    assert "self-confidence (FaMSeC, -1 to 1) that time_to_target <= 7.5 s: real runs " in r.stdout
    assert "target (" in r.stdout  # the instance's task parameter is shown
    r = run("collect", "--variant", "pusher-stochastic", "--preset", "tiny", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    for kind, out in (("rvae", "rvae.pt"), ("rnn", "planner.pt")):
        r = run(
            "train", "data.npz", "--model", kind, "--preset", "tiny", "--out", out, cwd=tmp_path
        )
        assert r.returncode == 0, r.stderr
    base = ("assess", "rvae.pt", "--planner", "planner.pt", "--preset", "tiny", "--samples", "4")
    r = run(*base, "--state", ",".join(["0"] * 12), "--param", "target=0.1,0.1", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "confidence" in r.stdout and "target (0.100, 0.100)" in r.stdout
    r = run(*base, "--state", ",".join(["0"] * 12), cwd=tmp_path)
    assert r.returncode == 1 and "--param target=" in r.stderr
    r = run(*base, "--state", ",".join(["0"] * 12), "--param", "target=0.5,0", cwd=tmp_path)
    assert r.returncode == 1 and "outside the arena" in r.stderr and "Traceback" not in r.stderr
    r = run(*base, "--state", ",".join(["0"] * 12), "--param", "target=0.1", cwd=tmp_path)
    assert r.returncode == 1 and "--param target needs 2 finite numbers" in r.stderr
    r = run(*base, "--param", "target=0.1,0.1", cwd=tmp_path)
    assert r.returncode == 1 and "--param goes with --state" in r.stderr


def test_reproduce_command_writes_the_report_and_names_a_bad_variant(tmp_path):
    r = run(
        "reproduce",
        "--preset",
        "tiny",
        "--variant",
        "cartpole-deterministic",
        "--out",
        "out",
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "out" / "report.md").exists() and "report.html" in r.stdout
    html = (tmp_path / "out" / "report.html").read_text()
    assert html.startswith("<!doctype html>") and html.count("data:image/png;base64,") == 2
    r = run("reproduce", "--preset", "tiny", "--variant", "pusher-windy", cwd=tmp_path)
    assert r.returncode == 1 and "unknown variant 'pusher-windy'" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_assess_and_evaluate_with_one_preset_assess_one_agent(workdir, monkeypatch):
    """The quick preset names the MPC agent: assess used to assess the LQR instead."""
    from typer.testing import CliRunner

    from competency.cli import app
    from competency.presets import PRESETS, get_preset

    monkeypatch.setitem(PRESETS, "quick", replace(get_preset("tiny"), name="quick", agent="mpc"))
    given = ["--preset", "quick", "--planner", str(workdir / "rnn.pt")]
    runner = CliRunner()
    r = runner.invoke(app, ["assess", str(workdir / "rvae.pt"), *given, "--state", "0.1,0,0.05,0"])
    assert r.exit_code == 0, r.output
    assert "with agent mpc" in r.output
    report = workdir / "same-agent"
    args = ["--model", str(workdir / "rvae.pt"), "--instances", "2", "--real", "2"]
    r = runner.invoke(app, ["evaluate", *given, *args, "--out", str(report)])
    assert r.exit_code == 0, r.output
    assert "Agent `mpc`" in (report / "report.md").read_text()


def test_the_readmes_own_task_is_assessed_and_evaluated_from_the_command_line(tmp_path):
    readme = (Path(__file__).parents[1] / "README.md").read_text()
    block = readme.split("<!-- user task: start -->")[1].split("<!-- user task: end -->")[0]
    (tmp_path / "my_task.py").write_text(block.split("```python\n")[1].split("```")[0])
    tiny = ("--preset", "tiny")
    commands = [
        ("collect", "--task", "my_task:pendulum", "--out", "pendulum.npz", *tiny),
        ("train", "pendulum.npz", "--model", "rvae", "--out", "pendulum-rvae.pt", *tiny),
        ("assess", "pendulum-rvae.pt", "--task", "my_task:pendulum", "--instance", "3", *tiny),
        ("evaluate", "--task", "my_task:pendulum", "--out", "pendulum-report", *tiny),
        ("reproduce", "--task", "my_task:pendulum", "--out", "reproduced", *tiny),
    ]
    out = {}
    for args in commands:
        r = run(*args, cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        out[args[0]] = r.stdout
    assert "with agent pd" in out["assess"] and "time spent upright: median" in out["assess"]
    assert "that the pendulum is upright after 3 s" in out["evaluate"]
    assert "Oracle" in out["evaluate"]
    report = (tmp_path / "reproduced" / "report.md").read_text()
    assert "## pendulum-upright" in report and "| pendulum-upright |" in report
    assert "## CartPole" not in report  # --task alone: only the user's task
    results = json.loads((tmp_path / "pendulum-report" / "results.json").read_text())
    assert results["task"] == "pendulum-upright" and set(results["models"]) == {
        "rvae",
        "rnn",
        "mlp",
    }
    for ref, message in (
        ("my_task", "must read module:attr"),
        ("nowhere:task", "cannot import nowhere"),
        ("my_task:missing", "has no attribute 'missing'"),
        ("my_task:DT", "is a float, not a competency Task"),
    ):
        r = run("evaluate", "--task", ref, *tiny, cwd=tmp_path)
        assert r.returncode == 1 and message in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1


def test_evaluate_keeps_its_stages_with_stages_and_reuses_them(workdir):
    args = ("evaluate", "--preset", "tiny", "--model", "rvae.pt", "--stages", "kept")
    first = run(*args, "--out", "kept-report", cwd=workdir)
    assert first.returncode == 0, first.stderr
    assert (workdir / "kept" / "cartpole-stochastic" / "truth-r6.npz").exists()
    again = run(*args, cwd=workdir)
    assert again.returncode == 0, again.stderr
    assert "truth-r6.npz: done already" in again.stdout and " ..." not in again.stdout
    table = [line for line in first.stdout.splitlines() if line.startswith("│ Recurrent")]
    assert (
        table
        and table[0][:40]
        == next(line for line in again.stdout.splitlines() if line.startswith("│ Recurrent"))[:40]
    )
