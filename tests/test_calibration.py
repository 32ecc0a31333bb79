"""Calibration on real runs: the map, the certificate's bound, the sample-size plan, the
prediction-powered success rate, and `competency calibrate` from the command line."""

import json

import numpy as np
import pytest
from scipy.stats import binomtest

import competency as cp
from competency import calibration as cal
from competency.errors import FileFormatError, InputError
from conftest import cli_run


def draw(rng, p):
    return (rng.random(len(p)) < p).astype(float)


def test_a_calibrated_model_keeps_its_probabilities():
    rng = np.random.default_rng(0)
    f = rng.random(400)
    recal = cal.fit_recalibration(f, draw(rng, f), n_samples=100)
    assert not recal.applied and recal.p_value > cal.TEST_LEVEL
    np.testing.assert_array_equal(recal(f), f)
    low, high = recal.interval(f)
    assert (low <= f).all() and (f <= high).all() and (high - low).mean() < 0.3


def test_a_biased_model_is_corrected_towards_the_truth():
    rng = np.random.default_rng(1)
    f = rng.random(2000)
    p = f**3  # the model is far too optimistic
    recal = cal.fit_recalibration(f, draw(rng, p), n_samples=100)
    assert recal.applied and recal.p_value < 1e-6
    g = recal(f)
    assert np.mean((g - p) ** 2) < 0.25 * np.mean((f - p) ** 2)


def test_the_certificate_of_one_bin_is_the_exact_binomial_interval():
    o = np.array([1.0] * 30 + [0.0] * 70)
    p = np.full(100, 0.35)
    cert = cal.certify(p, o, p, bins=1, confidence=0.9, starts_exact=True)
    ci = binomtest(30, 100).proportion_ci(confidence_level=0.9, method="exact")
    assert cert.ece == pytest.approx(0.05)
    assert cert.bound == pytest.approx(max(ci.high - 0.35, 0.35 - ci.low))
    assert cert.counts == [100] and cert.successes == [30]


def test_the_certificate_covers_the_true_calibration_error():
    rng = np.random.default_rng(2)
    p_true = rng.beta(0.7, 0.7, 500)  # a population of starts and their success chances
    g = np.clip(p_true + 0.15 * (rng.random(500) - 0.3), 0, 1)  # a miscalibrated map
    true_ece = cp.metrics.expected_calibration_error(g, p_true)
    covered = []
    for _ in range(100):
        i = rng.integers(0, 500, 200)
        cert = cal.certify(g[i], draw(rng, p_true[i]), g, bins=10)
        covered.append(true_ece <= cert.bound)
        assert cert.ece <= 1 and cert.bound <= 1
    assert np.mean(covered) >= 0.95


def test_runs_needed_is_the_least_that_reach_the_bound():
    p = np.random.default_rng(3).random(1000)
    n = cal.runs_needed(0.1, bins=5, p_starts=p)
    assert cal.runs_needed(0.05, bins=5, p_starts=p) > 2 * n  # half the bound, ~4x the runs
    extreme = np.r_[np.zeros(500), np.ones(500)]  # a sure model needs fewer runs than a vague one
    assert cal.runs_needed(0.1, bins=5, p_starts=extreme) < n


def test_the_prediction_powered_interval_covers_whatever_the_bias():
    rng = np.random.default_rng(4)
    population = rng.beta(2, 2, 5000)
    theta = population.mean()
    biased = np.clip(population + 0.2, 0, 1)  # the model overstates every start by 0.2
    covered, widths = [], []
    for _ in range(200):
        i = rng.integers(0, 5000, 100)
        rate = cal.success_rate(biased[i], draw(rng, population[i]), biased)
        covered.append(rate.low <= theta <= rate.high)
        widths.append(rate.high - rate.low)
    assert np.mean(covered) >= 0.95 - 2 * np.sqrt(0.95 * 0.05 / 200)
    good = cal.success_rate(population[:100], draw(rng, population[:100]), population)
    assert good.effective_runs > 100  # an unbiased model's forecasts add real runs' worth
    k = int(draw(np.random.default_rng(5), population[:100]).sum())
    ci = binomtest(k, 100).proportion_ci(method="exact")
    other = cal.success_rate(population[:100], draw(np.random.default_rng(5), population[:100]),
                             population)  # fmt: skip
    assert (other.real_low, other.real_high) == pytest.approx((ci.low, ci.high))


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: cal.fit_recalibration(np.zeros(0), np.zeros(0), 100), "at least one real run"),
        (lambda: cal.fit_recalibration([0.5, 0.2], [1.0, np.nan], 100), "0 or 1"),
        (lambda: cal.fit_recalibration([0.5, np.nan], [1.0, 0.0], 100), "NaN"),
        (lambda: cal.fit_recalibration([0.5, 0.2], [1.0, 2.0], 100), "0 or 1"),
        (lambda: cal.fit_all(np.full(20, 0.5), np.ones(20), np.full(9, 0.5), 10, bins=20),
         "20 bins for 10 held-out"),
        (lambda: cal.fit_all(np.full(20, 0.5), np.ones(20), np.full(9, 0.5), 10, holdout=1.0),
         "(0, 1)"),
        (lambda: cal.runs_needed(0.0), "epsilon"),
        (lambda: cal.runs_needed(1e-4, limit=1000), "more than 1,000"),
        (lambda: cal.certify([0.5], [1.0], [0.5], confidence=1.0), "confidence"),
    ],
)  # fmt: skip
def test_bad_input_is_one_line(call, message):
    with pytest.raises(InputError, match=None) as e:
        call()
    assert message in str(e.value) and "\n" not in str(e.value)


def test_a_calibration_file_round_trips_and_refuses_another_checkpoint(tmp_path):
    rng = np.random.default_rng(6)
    f = rng.random(120)
    recal, cert, rate, n_fit = cal.fit_all(f, draw(rng, f), f, 100)
    made = cal.Calibration("t", "lqr", "mlp", "abc", recal, cert, rate, 120, n_fit, 0, 0, 0.5, 0)
    path = made.save(tmp_path / "m.pt.calibration.json")
    assert cal.load_calibration(path, "abc") == made
    with pytest.raises(FileFormatError, match="another checkpoint"):
        cal.load_calibration(path, "def")
    path.write_text(path.read_text()[:50])
    with pytest.raises(FileFormatError, match="damaged"):
        cal.load_calibration(path)


# ---------------------------------------------------------------------------------------
# The command line, on a tiny model that the trust check covers on most LQR runs


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """An MLP of cartpole-stochastic good enough that the trust check covers most starts."""
    folder = tmp_path_factory.mktemp("calibrate")
    task = cp.get_task("cartpole-stochastic")
    data = cp.collect(task.make_env(), 400, 40, seed=0, variant=task.name)
    model = cp.make_model("mlp", data, seed=0)
    cp.train(model, data, epochs=40, seed=0, progress=False)
    return model.save(folder / "mlp.pt")


TINY = ["--agent", "lqr", "--preset", "tiny", "--samples", "10", "--starts", "50"]


def test_calibrate_then_assess_states_the_calibrated_probability(checkpoint, capsys, monkeypatch):
    runs, plot = checkpoint.with_name("runs.npz"), checkpoint.with_name("rel.png")
    code, out, err = cli_run(capsys, monkeypatch, "calibrate", checkpoint, "--real", 60,
                         "--save-runs", runs, "--plot", plot, *TINY)  # fmt: skip
    assert code == 0, err
    assert "certificate on" in out and "prediction-powered from 60 real runs" in out
    made = json.loads(cal.sidecar(checkpoint).read_text())
    assert made["n_real"] == 60 and made["agent"] == "lqr"
    assert plot.stat().st_size > 10_000
    # the same runs from the file they were kept in give the same calibration
    again = checkpoint.with_name("again.json")
    code, _, err = cli_run(capsys, monkeypatch, "calibrate", checkpoint, "--runs", runs,
                       "--out", again, *TINY)  # fmt: skip
    assert code == 0, err
    assert json.loads(again.read_text()) == made
    code, out, err = cli_run(capsys, monkeypatch, "assess", checkpoint, "--instance", 3,
                         "--agent", "lqr", "--preset", "tiny", "--samples", 20)  # fmt: skip
    assert code == 0, err
    assert "on 60 real runs" in out and ("calibrated: " in out or "does not cover" in out)
    code, out, err = cli_run(
        capsys, monkeypatch, "calibrate", checkpoint, "--plan", "--epsilon", 0.1
    )
    assert code == 0 and "held-out real runs bound the ECE at 10 bins by 0.1" in out


def test_calibrate_bad_input_is_one_line(checkpoint, capsys, monkeypatch, tmp_path):
    nan_runs = tmp_path / "nan.npz"
    np.savez(nan_runs, s0=np.zeros((5, 4)), outcomes=np.array([1, 0, np.nan, 1, 0]))
    pendulum = tmp_path / "pendulum.npz"
    cp.save_trajectories(cp.collect("Pendulum-v1", 3, 5, seed=0), pendulum)
    deterministic = tmp_path / "deterministic.npz"  # CartPole's env, but not this task's
    task = cp.get_task("cartpole-deterministic")
    made = cp.rollout(task.make_env(), task.make_agent("lqr"), range(4), task.horizon)
    cp.save_trajectories(made, deterministic)
    damaged = tmp_path / "damaged.npz"
    damaged.write_bytes(b"PK\x03\x04 not a zip")
    out_file = ["--out", tmp_path / "c.json"]
    cases = [
        (["--real", 0], "at least one run"),
        (["--real", 5, "--runs", nan_runs], "one"),
        (["--runs", nan_runs, *out_file], "0 or 1"),
        (["--runs", pendulum, *out_file], "Pendulum-v1"),
        (["--runs", damaged, *out_file], "damaged"),
        (["--runs", deterministic, *out_file], "runs of another task: their env has action_noise"),
        (["--real", 10, "--bins", 20, *out_file], "bins"),
        (["--real", 10, "--confidence", 1.5], "--confidence"),
    ]
    for extra, message in cases:
        code, _, err = cli_run(capsys, monkeypatch, "calibrate", checkpoint, *TINY, *extra)
        lines = err.strip().splitlines()
        assert code == 1 and len(lines) == 1 and lines[0].startswith("error: "), (extra, err)
        assert message in lines[0], (extra, lines[0])
    sidecar = cal.sidecar(checkpoint)
    sidecar.write_text("{}")  # an existing file is never overwritten by surprise
    code, _, err = cli_run(capsys, monkeypatch, "calibrate", checkpoint, "--real", 40, *TINY)
    assert code == 1 and "--replace" in err and sidecar.read_text() == "{}"


def test_calibrate_reads_the_agents_logged_runs_from_a_minari_dataset(
    checkpoint, capsys, monkeypatch, tmp_path
):
    """A user's logs of the agent, made with Minari's own data collector, are real runs."""
    import minari
    import torch

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    task = cp.get_task("cartpole-stochastic")
    agent, env = task.make_agent("lqr"), minari.DataCollector(task.make_env())
    for seed in range(30):
        obs, _ = env.reset(seed=seed)
        carry = agent.reset(torch.as_tensor(obs[None]), {})
        for _ in range(task.horizon):
            carry, a = agent.act(carry, torch.as_tensor(obs[None]))
            obs, _, terminated, truncated, _ = env.step(a[0].numpy())
            if terminated or truncated:
                break
    with pytest.warns(UserWarning):  # Minari's advice to name an author, an email, ...
        env.create_dataset(dataset_id="cartpole/lqr-v0", algorithm_name="lqr")
    out_file, logged = tmp_path / "m.json", "minari:cartpole/lqr-v0"
    code, out, err = cli_run(capsys, monkeypatch, "calibrate", checkpoint, "--runs", logged,
                         "--out", out_file, "--bins", 5, *TINY)  # fmt: skip
    assert code == 0, err
    assert "30 real runs" in out and json.loads(out_file.read_text())["n_real"] == 30
