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
    results = json.loads((out / "cartpole-stochastic" / "results.json").read_text())
    assert results["n_samples"] == 3  # the report is the last run's
    assert experiment.stored_run(out / "cartpole-stochastic").forecasts == {
        k: out / "cartpole-stochastic" / f"forecast-{k}-n3.npy" for k in KINDS
    }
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
