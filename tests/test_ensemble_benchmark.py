"""The ensemble benchmark (benchmarks/ensemble.py) on a tiny reproduce folder."""

import json

import numpy as np
import pytest

from competency import reproduce as rp
from competency.presets import get_preset


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("ensemble")


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    tiny = get_preset("tiny")
    rp.reproduce(tiny, out, variants=("cartpole-stochastic",), kinds=("rvae",), log=lambda _: 0)
    return out


def test_it_scores_a_seed_only_ensemble_beside_the_runs_single_model(
    bench, folder, tmp_path, capsys
):
    argv = ["--run", str(folder), "--out", str(tmp_path), "--preset", "tiny", "--samples", "8"]
    bench.main([*argv, "--members", "2", "--workers", "1"])
    lines = capsys.readouterr().out.splitlines()
    assert "forecast again: identical" in lines[0]  # the replica of the forecast stage is exact
    [row] = json.loads(lines[-1])["rows"]
    single = np.load(folder / "cartpole-stochastic" / "forecast-rvae-n8.npy")
    f = np.load(tmp_path / "cartpole-stochastic" / "forecast-rvae-x2-n8.npy")
    assert f.shape == (6, 3) and np.allclose(f[:, 0], f[:, 1:].mean(1))  # 4 forecasts each
    assert row["variant"] == "cartpole-stochastic" and len(row["less_sampling"]["members"]) == 2
    diff, lo, hi = row["ensemble_minus_single"]
    assert lo <= diff <= hi and diff == pytest.approx(row["ensemble"] - row["single"])
    ev = rp.load_truth(folder / "cartpole-stochastic" / "truth-r6.npz")
    q = ev.true_successes / ev.n_real  # Brier against the re-runs: mean_r (f - o_r)^2
    assert row["single"] == pytest.approx(np.mean(single**2 - 2 * single * q + q))
    member = tmp_path / "cartpole-stochastic" / "member-1.pt"
    stamp = member.stat().st_mtime_ns
    bench.main([*argv, "--members", "2", "--workers", "1"])  # a rerun trains nothing again
    assert member.stat().st_mtime_ns == stamp


def test_a_folder_without_the_forecasts_at_those_samples_is_one_line(bench, folder, tmp_path):
    argv = ["--run", str(folder), "--out", str(tmp_path), "--preset", "tiny", "--samples", "20"]
    with pytest.raises(SystemExit, match="forecast-rvae-n20.npy is missing"):
        bench.main(argv)
