"""The model-quality benchmark (benchmarks/models.py) at tiny sizes on one env."""

import json
import math
import shutil

import numpy as np
import pytest

from competency import reproduce as rp
from competency.evaluate import Evaluation
from competency.experiment import forecast_name, truth_name
from competency.store import RunManifest, write_manifest


@pytest.fixture(scope="module")
def suite(load_benchmark):
    return load_benchmark("models")


@pytest.fixture(scope="module")
def quick_dir(tmp_path_factory):
    """A folder laid out as `competency reproduce` leaves one variant."""
    out = tmp_path_factory.mktemp("quick")
    folder = out / "cartpole-stochastic"
    folder.mkdir()
    rng = np.random.default_rng(0)
    B, R = 12, 5
    k = rng.integers(0, R + 1, B)
    ev = Evaluation(
        "cartpole-stochastic", "mpc", np.arange(B), np.zeros((B, 4)), k > 2, k, R, 0, 0.1
    )
    rp.save_truth(ev, folder / truth_name(R))
    for kind in ("rvae", "mlp", "rnn"):
        np.save(folder / forecast_name(kind, 5), rng.integers(0, 6, B) / 5)
    models = {kind: {} for kind in ("rvae", "mlp", "rnn")}
    meta = {"n_real": R, "n_samples": 5, "models": models}
    (folder / "results.json").write_text(json.dumps(meta))
    files = {kind: forecast_name(kind, 5) for kind in models}  # what stored_run reads
    pts = {k: f"{k}.pt" for k in models}
    write_manifest(RunManifest("cartpole-stochastic", "mpc", "tiny", 0, "cpu", B, 5, R,
                               truth_name(R), files, pts), folder)  # fmt: skip
    return out


@pytest.fixture(scope="module")
def run(suite, tmp_path_factory, quick_dir):
    out = tmp_path_factory.mktemp("suite")
    argv = ["--size", "tiny", "--rows", "pendulum-strength", "--seeds", "0,1"]
    argv += ["--out", str(out / "models.md"), "--json", str(out / "models.json")]
    argv += ["--quick", str(quick_dir)]
    suite.main(argv)
    return (out / "models.md").read_text(), json.loads((out / "models.json").read_text())


def test_the_table_has_every_section_and_column(run):
    text, _ = run
    for heading in ("## Rows", "## Scores", "## Paired differences", "## Spread over training"):
        assert heading in text
    for column in ("success", "uncertain", "oracle", "base rate", "Brier (re-runs) [95%]", "ECE"):
        assert f"| {column}" in text or f" {column} |" in text
    assert "RVAE - MLP" in text and "RVAE - RNN" in text and "factor low / high" in text
    assert "cpu" in text.lower() and "torch threads" in text and "total time" in text
    quick = text[text.index("<!-- quick variants: start -->") :]
    assert "cartpole-stochastic" in quick and "<!-- quick variants: end -->" in quick


def _interval_ok(d):
    return d["low"] <= d["mean"] <= d["high"] and all(math.isfinite(d[k]) for k in d)


def test_the_json_holds_finite_scores_in_their_ranges(run):
    _, result = run
    (row,) = result["rows"]
    B, R = result["sizes"]["instances"], result["sizes"]["reruns"]
    assert 0 <= row["oracle"] <= 0.25 and 0 <= row["base_rate_brier"] <= 1
    assert 0 <= row["success_reruns"] <= 1 and 0 <= row["uncertain"] <= 1
    assert row["factor_check"]["runs"] > 0
    assert len(row["successes"]) == B and max(row["successes"]) <= R
    assert [r["seed"] for r in row["runs"]] == [0, 1]
    for r in row["runs"]:
        assert set(r["scores"]) == {"rvae", "mlp", "rnn"}
        for kind, s in r["scores"].items():
            assert 0 <= s["brier_reruns_low"] <= s["brier_reruns"] <= s["brier_reruns_high"] <= 1
            assert 0 <= s["brier_scored"] <= 1 and 0 <= s["ece_reruns"] <= 1
            p = np.array(r["probabilities"][kind])
            assert p.shape == (B,) and np.all((p >= 0) & (p <= 1))
        assert set(r["paired"]) == {"rvae-mlp", "rvae-rnn"}
        assert all(_interval_ok(d) for d in r["paired"].values())
    (variant,) = result["quick"]["variants"]
    assert variant["name"] == "cartpole-stochastic" and 0 <= variant["oracle"] <= 0.25
    assert all(_interval_ok(d) for d in variant["paired"].values())


def test_a_rows_env_arguments_reach_its_data_and_its_real_runs(suite):
    """invpend-noise starts within +-0.2 (reset_noise_scale), its wrapped env copies too."""
    import competency as cp

    row = suite.ROWS["invpend-noise"]
    data = cp.collect(row.make_env, 40, 2, seed=0)
    real = cp.rollout(row.make_env, row.policy(), np.arange(40) + suite.INSTANCE_OFFSET, 2)
    for starts in (data.obs[:, 0], real.obs[:, 0]):
        assert 0.1 < np.abs(starts).max() <= 0.2


def test_mountaincar_is_decided_inside_its_random_data(suite):
    import competency as cp

    row = suite.ROWS["mountaincar"]
    data = cp.collect(row.make_env, 100, 80, seed=0)
    assert np.percentile(np.abs(data.obs[..., 1]), 95) > suite.SPEED


def test_merged_runs_make_one_table_with_every_rows_verdict(suite, run, tmp_path):
    _, result = run
    path = tmp_path / "a.json"
    path.write_text(json.dumps(result))
    suite.main(["--merge", f"{path},{path}", "--out", str(tmp_path / "m.md")])
    text = (tmp_path / "m.md").read_text()
    targets = text[text.index("## Targets") : text.index("## Paper variants")]
    assert targets.count("| pendulum-strength | 0 | yes |") == 1  # one seed, run twice
    assert f"competency {result['machine']['competency']}\n" in text  # one version: as is
    other = tmp_path / "b.json"
    other.write_text(json.dumps({**result, "machine": {**result["machine"], "competency": "9.9"}}))
    suite.main(["--merge", f"{path},{other}", "--out", str(tmp_path / "v.md")])
    rows = ", ".join(row["name"] for row in result["rows"])
    version = result["machine"]["competency"]
    said = f"competency {version} (rvae/mlp/rnn on {rows}), 9.9 (rvae/mlp/rnn on {rows})"
    assert said in (tmp_path / "v.md").read_text()
    quick = text[text.index(suite.QUICK_SECTION[0]) :]
    assert "| cartpole-stochastic (N = 5) | 0 | yes |" in quick  # the variant's own targets
    assert "cartpole-stochastic" not in targets
    gap, ok = suite.verdict(
        {"rvae": {"brier_reruns": 0.10}, "mlp": {"brier_reruns": 0.12}},
        {"rvae-mlp": {"mean": -0.02, "low": -0.03, "high": -0.01}},
        hidden=True,
    )
    assert (gap, ok) == ("-0.0200", "yes")
    assert (
        suite.verdict({"rvae": {"brier_reruns": 0.106}, "mlp": {"brier_reruns": 0.1}}, {}, False)[1]
        == "no"
    )
    po = {
        "name": "pusher-partially-observable",
        "oracle": 0.09,
        "scores": {"rvae": {"brier_reruns": 0.118}},
    }
    assert suite.oracle_verdict(po, "yes") == "no (RVAE - oracle 0.0280, target <= 0.027)"
    po["scores"]["rvae"]["brier_reruns"] = 0.116
    assert suite.oracle_verdict(po, "yes") == "yes (RVAE - oracle 0.0260, target <= 0.027)"
    assert suite.oracle_verdict(po, "no").startswith("no (")
    assert suite.oracle_verdict({**po, "name": "pusher-stochastic"}, "yes") == "yes"


def test_replace_quick_remakes_the_paper_variants_alone(suite, run, quick_dir, tmp_path):
    """The quick run and its checkpoints forecast again at another N: one section, a row of
    each, the suite's rows above it as they were."""
    text, _ = run
    out = tmp_path / "models.md"
    out.write_text(text)
    again = tmp_path / "again"
    shutil.copytree(quick_dir, again)
    meta = again / "cartpole-stochastic" / "results.json"
    meta.write_text(meta.read_text().replace('"n_samples": 5', '"n_samples": 7'))
    run = again / "cartpole-stochastic" / "run.json"  # the manifest stored_run reads
    text7 = run.read_text().replace('"n_samples": 5', '"n_samples": 7')
    run.write_text(text7.replace("-n5.", "-n7."))
    for kind in ("rvae", "mlp", "rnn"):
        folder = again / "cartpole-stochastic"
        (folder / forecast_name(kind, 5)).rename(folder / forecast_name(kind, 7))
    suite.main(
        ["--replace-quick", "--out", str(out), "--quick", str(quick_dir), "--quick", str(again)]
    )
    new = out.read_text()
    start = text.index(suite.QUICK_SECTION[0])
    assert new[:start] == text[:start]
    section = new[start:]
    assert (
        "| cartpole-stochastic (N = 5) |" in section
        and "| cartpole-stochastic (N = 7) |" in section
    )
    assert section.count("| cartpole-stochastic | mpc | 12 x 5, 7 |") == 3  # a row per model
    assert "--replace-quick" in section and new.endswith(suite.QUICK_SECTION[1] + "\n")


@pytest.mark.parametrize(
    "argv,message",
    [
        (["--replace-quick"], "--replace-quick needs --quick DIR"),
        (["--replace-quick", "--quick", "."], "cannot read --out"),
    ],
)
def test_replace_quick_refuses_what_it_cannot_do(suite, tmp_path, argv, message):
    with pytest.raises(SystemExit, match=message):
        suite.main([*argv, "--out", str(tmp_path / "none.md")])
    (tmp_path / "plain.md").write_text("# no markers\n")
    with pytest.raises(SystemExit, match="no section between the quick markers"):
        suite.main(["--replace-quick", "--quick", ".", "--out", str(tmp_path / "plain.md")])


def test_a_run_of_the_rvae_alone_replaces_its_scores_and_pairs_anew(suite, run, tmp_path):
    """After a change to the RVAE alone, its run merges over a full one: the RVAE's scores
    and the paired differences are the new run's, the MLP's and RNN's the old run's."""
    _, result = run
    old, new = tmp_path / "old.json", tmp_path / "new.json"
    old.write_text(json.dumps(result))
    rvae_only = json.loads(json.dumps(result))
    rvae_only["models"] = ["rvae"]
    for row in rvae_only["rows"]:
        for r in row["runs"]:
            s = r["scores"]["rvae"]
            s["per_instance"] = [x + 0.5 for x in s["per_instance"]]  # a far worse RVAE
            s["brier_reruns"] += 0.5
            r["scores"] = {"rvae": s}
            r["probabilities"] = {"rvae": r["probabilities"]["rvae"]}
            r["paired"] = {}
    new.write_text(json.dumps(rvae_only))
    merged = suite.merge([old, new])
    assert merged["models"] == ["rvae", "mlp", "rnn"]
    for before, row in zip(result["rows"], merged["rows"], strict=True):
        assert [r["seed"] for r in row["runs"]] == [r["seed"] for r in before["runs"]]
        for b, r in zip(before["runs"], row["runs"], strict=True):
            assert r["scores"]["mlp"] == b["scores"]["mlp"]
            assert r["scores"]["rvae"]["brier_reruns"] == b["scores"]["rvae"]["brier_reruns"] + 0.5
            d = r["paired"]["rvae-mlp"]
            assert d["mean"] == pytest.approx(b["paired"]["rvae-mlp"]["mean"] + 0.5)
            assert d["low"] > 0.4  # made anew from the new RVAE's per-instance scores
