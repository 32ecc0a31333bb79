"""`competency reproduce`: cached, resumable stages and the report they leave."""

import json
from dataclasses import replace

import numpy as np
import pytest

import competency as cp
from competency import experiment
from competency import reproduce as rp
from competency.presets import get_preset
from competency.report.paper import _env_tables
from competency.stages import Stages
from competency.store import read_manifest

VARIANTS = ("cartpole-stochastic", "pusher-stochastic")
KINDS = ("rvae", "mlp", "rnn")


@pytest.fixture(scope="module")
def small():
    return replace(get_preset("tiny"), n_instances=4, n_real=2, n_samples=2)


def test_a_killed_run_resumes_without_redoing_finished_stages(tmp_path, small, monkeypatch):
    out = tmp_path / "run"
    real_truth = experiment.save_truth
    calls = {"n": 0}

    def killed_in_the_pushers_second_truth_chunk(ev, path):
        calls["n"] += "pusher-stochastic" in str(path)
        if calls["n"] == 2:
            raise KeyboardInterrupt  # as if the process were killed mid-stage
        real_truth(ev, path)

    monkeypatch.setattr(experiment, "save_truth", killed_in_the_pushers_second_truth_chunk)
    with pytest.raises(KeyboardInterrupt):
        rp.reproduce(small, out, variants=VARIANTS, log=lambda line: None)
    first = {p.relative_to(out): p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    chunks = out / "pusher-stochastic" / "chunks"
    assert (chunks / "truth-r2-000000-000003.npz").exists()  # the chunk that finished
    assert not (chunks / "truth-r2-000003-000004.npz").exists()  # the chunk in progress
    assert not (out / "pusher-stochastic" / "truth-r2.npz").exists()  # ... and their merge
    assert not list(out.rglob(".*.npz"))  # ... left no torn temporary file
    monkeypatch.setattr(experiment, "save_truth", real_truth)

    log: list[str] = []
    path = rp.reproduce(small, out, variants=VARIANTS, log=log.append)
    # every artefact of the first run is untouched; the rest ran once
    for rel, mtime in first.items():
        assert (out / rel).stat().st_mtime_ns == mtime, rel
    skipped = [line for line in log if "skipped" in line]
    assert len(skipped) == len([p for p in first if str(p).endswith(".stage.json")])
    assert any("pusher-stochastic/truth-r2.npz:" in line for line in log)
    assert "  pusher-stochastic/chunks/truth-r2-000000-000003.npz ..." not in log
    text = path.read_text()
    assert "| cartpole-stochastic |" in text and "| pusher-stochastic |" in text
    assert text.count("| variant | RVAE - MLP | RVAE - RNN |") == 2 * 2  # re-runs, scored run
    assert "95% paired bootstrap interval" in text
    assert (out / "pusher-stochastic" / "outcomes.png").stat().st_size > 10_000
    page = (out / "report.html").read_text()
    assert page.count("data:image/png;base64,") == 2 * 2 + 1  # calibration, spread; histogram
    assert "<th>RVAE - MLP</th>" in page

    # a third run redoes nothing; a changed size redoes the stages that depend on it, beside
    # the first size's artefacts, which a run back at that size finds in place
    log.clear()
    rp.reproduce(small, out, variants=VARIANTS, log=log.append)
    assert not [line for line in log if line.endswith(" ...")]
    log.clear()
    rp.reproduce(replace(small, n_samples=3), out, variants=VARIANTS[:1], log=log.append)
    redone = [line.split()[0] for line in log if line.endswith(" ...")]
    order = ("rvae", "rnn", "mlp")
    chunks = [
        f"chunks/forecast-{k}-n3-{a}.npy" for k in order for a in ("000000-000003", "000003-000004")
    ]
    merges = [f"forecast-{k}-n3.npy" for k in order]
    assert redone == [f"cartpole-stochastic/{name}" for name in chunks + merges]
    manifest = read_manifest(out / "cartpole-stochastic")
    assert manifest.n_samples == 3 and manifest.n_real == 2  # the manifest is the last run's
    assert manifest.truth == "truth-r2.npz" and manifest.preset == "tiny"
    assert manifest.models == {k: f"{k}.pt" for k in KINDS} and manifest.agent == "lqr"
    assert manifest.planner is None and manifest.data == "data.npz"  # the LQR plans nothing
    assert experiment.stored_run(out / "cartpole-stochastic").forecasts == {
        k: out / "cartpole-stochastic" / f"forecast-{k}-n3.npy" for k in KINDS
    }
    results = json.loads((out / "cartpole-stochastic" / "results.json").read_text())
    assert results["n_samples"] == 3  # written for people, read back by nothing
    log.clear()
    rp.reproduce(small, out, variants=VARIANTS[:1], log=log.append)
    assert not [line for line in log if line.endswith(" ...")]


def test_the_tables_hold_every_model_and_the_oracle(tmp_path, small):
    stages = Stages(tmp_path, log=lambda line: None)
    result = experiment.run_variant(
        experiment.prepare("cartpole-deterministic", small, stages), stages
    )
    ev = result.evaluation
    assert set(ev.scores) == {"rvae", "rnn", "mlp"} and ev.oracle >= 0
    for s in ev.scores.values():
        rel, res, unc = s.decomposition
        assert rel - res + unc == pytest.approx(s.brier, abs=1e-9)
    tables = _env_tables({"cartpole-deterministic": result}, "CartPole", ["cartpole-deterministic"])
    brier, rerun, ece, dec = tables.brier, tables.rerun, tables.ece, tables.decomposition
    assert brier[0][-1] == "Oracle (floor)" and len(brier) == 2 and len(ece) == len(dec) == 2
    assert rerun[1][-1] == brier[1][-1]  # the same floor
    assert np.isfinite(float(brier[1][1].split()[0].strip("*")))

    # the paired table: RVAE - MLP and RVAE - RNN, from the forecasts stored on disk
    assert tables.paired_rerun[0] == ["variant", "RVAE - MLP", "RVAE - RNN"]
    f = {k: np.load(tmp_path / "cartpole-deterministic" / f"forecast-{k}-n2.npy") for k in KINDS}
    rerun_b = {k: cp.rerun_brier(f[k], ev.true_successes, ev.n_real) for k in KINDS}
    scored = {k: (f[k] - ev.outcomes) ** 2 for k in KINDS}
    for table, per_instance in ((tables.paired_rerun, rerun_b), (tables.paired_brier, scored)):
        for col, other in enumerate(("mlp", "rnn"), start=1):
            mean, lo, hi = cp.paired_interval(per_instance["rvae"], per_instance[other])
            cell = f"{mean:+.3f} [{lo:+.3f}, {hi:+.3f}]"
            marked = f"**{cell}** {'lower' if hi < 0 else 'higher'}"
            assert table[1][col] == (cell if lo <= 0 <= hi else marked)


def test_the_tables_survive_a_missing_model_and_an_extra_kind(tmp_path, small):
    stages = Stages(tmp_path, log=lambda line: None)
    setup = experiment.prepare("cartpole-stochastic", small, stages, kinds=("rvae", "mlp"))
    result = experiment.run_variant(setup, stages)
    ev = result.evaluation
    ev.scores["rvae-x"] = replace(ev.scores["rvae"], model="rvae-x")  # no display name
    tables = _env_tables({"cartpole-stochastic": result}, "CartPole", ["cartpole-stochastic"])
    assert tables.brier[0] == ["variant", "Recurrent VAE", "Probabilistic MLP"] + [
        "Deterministic RNN",
        "rvae-x",
        "Oracle (floor)",
    ]
    assert tables.brier[1][3] == "-"  # no RNN
    assert tables.paired_rerun[0] == ["variant", "RVAE - MLP", "RVAE - RNN", "RVAE - rvae-x"]
    assert tables.paired_rerun[1][2] == "-"
    assert tables.paired_rerun[1][3] == "+0.000 [+0.000, +0.000]"  # the same forecasts
    del ev.scores["rvae"]  # no reference: no paired numbers, and still no crash
    tables = _env_tables({"cartpole-stochastic": result}, "CartPole", ["cartpole-stochastic"])
    assert tables.paired_rerun[1][1:] == ["-", "-", "-"]


def test_unknown_variant_is_refused(tmp_path, small):
    with pytest.raises(cp.UnknownNameError, match="unknown variant 'pusher-windy'"):
        rp.reproduce(small, tmp_path, variants=("pusher-windy",))


def test_a_changed_resolved_config_remakes_exactly_the_stages_that_depend_on_it(
    tmp_path, small, monkeypatch
):
    from competency import stages as stages_module

    task = cp.get_task("cartpole-stochastic")
    preset = replace(small, agent="mpc")  # its MPC config leaves sigma to the task

    def ran(t, p=preset):
        stages = Stages(tmp_path, log=lambda line: None)
        experiment.run_variant(experiment.prepare(t, p, stages), stages)
        merged = {name for name in stages.ran if "/chunks/" not in name}
        for name in set(stages.ran) - merged:  # a chunk ran only where its artefact did
            stem = name.split("/chunks/")[1].rsplit("-", 2)[0]  # "truth-r2", "forecast-rvae-n2"
            assert any(m.startswith(f"{v}{stem}.") for m in merged), name
        return merged

    v = "cartpole-stochastic/"
    models = {f"{v}{k}.pt" for k in (*KINDS, "planner")}
    downstream = {f"{v}truth-r2.npz", *(f"{v}forecast-{k}-n2.npy" for k in KINDS)}
    assert ran(task) == {f"{v}data.npz", *models, *downstream}
    assert ran(task) == set()
    # a reward weight changes what the planner does, not what it plans with
    assert ran(replace(task, reward=replace(task.reward, angle=0.6))) == downstream
    # the sampling std the task fills in where the preset leaves it open
    assert ran(replace(task, planner_sigma=0.5)) == downstream
    assert ran(task) == downstream  # back to the first config: remade, not stale
    # the LQR plans nothing: its runs do not depend on the planner's reward
    lqr = replace(preset, agent="lqr")
    ran(task, lqr)
    assert ran(replace(task, reward=replace(task.reward, angle=0.6)), lqr) == set()
    # an edit of the package's code remakes everything
    monkeypatch.setattr(stages_module, "source_hash", lambda: "edited")
    assert ran(task) == {f"{v}data.npz", *models, *downstream}


def test_the_manifest_round_trips_and_a_bad_one_is_refused_in_one_line(tmp_path):
    from competency.store import MANIFEST, RunManifest, stored_run, write_manifest

    m = RunManifest(
        variant="cartpole-stochastic", agent="lqr", preset="tiny", seed=3, device="cpu",
        n_instances=6, n_samples=8, n_real=6, truth="truth-r6.npz",
        forecasts={"rvae": "forecast-rvae-n8.npy", "mlp": "forecast-mlp-n8.npy"},
        models={"rvae": "rvae.pt", "mlp": "/elsewhere/mlp.pt"},
    )  # fmt: skip
    path = write_manifest(m, tmp_path)
    assert read_manifest(tmp_path) == m
    mtime = path.stat().st_mtime_ns
    write_manifest(m, tmp_path)  # the same manifest: the file is left as it was
    assert path.stat().st_mtime_ns == mtime
    (tmp_path / "forecast-rvae-n8.npy").write_bytes(b"")
    run = stored_run(tmp_path)  # only the forecasts in place
    assert run.forecasts == {"rvae": tmp_path / "forecast-rvae-n8.npy"} and run.n_samples == 8
    assert run.truth == tmp_path / "truth-r6.npz" and run.manifest == m

    for text, says in [
        ("{", "is not JSON"),
        ('{"format": "other"}', "is not a competency run manifest"),
        ('{"format": "competency-run", "format_version": 99}', "format version 99"),
        ('{"format": "competency-run", "format_version": 1, "variant": "x"}', "not a complete"),
    ]:
        (tmp_path / MANIFEST).write_text(text)
        with pytest.raises(cp.FileFormatError, match=says) as e:
            read_manifest(tmp_path)
        assert "\n" not in str(e.value)
    bad = json.loads(m.to_json()) | {"n_samples": "8"}
    (tmp_path / MANIFEST).write_text(json.dumps(bad))
    with pytest.raises(cp.FileFormatError, match="wrong type: n_samples str"):
        read_manifest(tmp_path)
    with pytest.raises(cp.FileFormatError, match="holds no run.json of a finished run"):
        stored_run(tmp_path / "nowhere")


@pytest.mark.slow
def test_ray_and_local_at_default_threads_write_the_same_store(tmp_path):
    """The store's thread rule: every stage runs on the same torch threads on either
    backend (by default the driver's, here two), so the trainings, and Figure 5's samples
    downstream of them, are the same bytes (at one thread per Ray task they were not)."""
    import os
    import subprocess
    import sys

    pytest.importorskip("ray")
    env = {**os.environ, "OMP_NUM_THREADS": "2"}  # torch's default threads: two
    sizes = ["--preset", "tiny", "--variant", "pusher-deterministic", "--instances", "3"]
    for backend in ("local", "ray"):
        cmd = [sys.executable, "-m", "competency.cli", "reproduce", *sizes]
        cmd += ["--backend", backend, "--out", str(tmp_path / backend)]
        result = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=env)
        assert result.returncode == 0, result.stderr[-2000:]
    folder = {b: tmp_path / b / "pusher-deterministic" for b in ("local", "ray")}
    names = sorted(
        p.name for p in folder["local"].iterdir() if p.suffix in (".pt", ".npy", ".npz", ".json")
    )
    assert any(n.startswith("outcomes-") for n in names)  # Figure 5's samples
    assert "rvae.pt" in names and "planner.pt" in names and "run.json" in names
    for name in names:
        if name != "results.json" and not name.endswith(".stage.json"):  # their seconds differ
            same = (folder["local"] / name).read_bytes() == (folder["ray"] / name).read_bytes()
            assert same, name
