"""`competency monitor`: the surprise of each real step under the model's one-step predictive,
a conformal alarm threshold, and reassessments given the real path so far."""

import numpy as np
import pytest

import competency as cp
from competency.errors import InputError
from competency.monitor import calibrate_threshold, monitor, reassess, surprise
from competency.seeds import monitor_seeds


@pytest.fixture(scope="module")
def det():
    task = cp.get_task("cartpole-deterministic")
    agent = task.make_agent("lqr")
    runs = cp.rollout(task.make_env(), agent, monitor_seeds(0, 40, 0), task.horizon)
    return task, agent, runs


def test_a_perfect_model_is_never_surprised_and_reassesses_the_real_outcome(true_model, det):
    task, agent, runs = det
    ok = cp.met(task.success, runs)
    assert 0 < ok.mean() < 1  # both outcomes among the runs
    z = surprise(true_model, runs, np.full(4, 1e-3))
    assert np.nanmax(z) < 1e-2  # float32 physics against the env's float64: nearly exact
    # the real path so far and the model's forecast of the rest: the real outcome, whenever
    steps = np.random.default_rng(0).integers(0, task.horizon + 1, len(runs))
    p = reassess(true_model, task, agent, runs, steps)
    assert np.array_equal(p, ok.astype(float))


def test_alarms_fire_where_the_world_departs_from_the_model(true_model, det):
    task, agent, runs = det
    threshold = calibrate_threshold(true_model, task, runs, alpha=0.1)
    assert threshold.runs == int(cp.met(task.success, runs).sum()) and threshold.value < 1e-2
    noisy = cp.get_task("cartpole-stochastic")  # the same physics with action noise
    real = cp.rollout(noisy.make_env(), agent, monitor_seeds(0, 10, 1), noisy.horizon)
    watched = monitor(true_model, noisy, agent, real, threshold, n_samples=4)
    assert all(w.alarmed for w in watched)  # every noisy step is off the noiseless model
    w = watched[0]
    first = w.reassessments[0]
    assert first.step == 1 and first.surprise > threshold.value and first.previous == w.start
    assert w.probability().shape == (noisy.horizon + 1,)
    assert w.probability()[-1] == w.reassessments[-1].probability
    lines = w.lines(noisy.state_names)
    assert lines[0].startswith("t = 0.00 s: ") and "sd off the one-step forecast" in lines[1]
    assert lines[-1].startswith("real outcome: ")


def test_the_false_alarm_rate_on_successful_runs_is_at_most_alpha(trained, task):
    agent, model = task.make_agent("lqr"), trained["rvae"]
    cal = cp.rollout(task.make_env(), agent, monitor_seeds(1, 80, 0), task.horizon)
    threshold = calibrate_threshold(model, task, cal, alpha=0.2, particles=8)
    new = cp.rollout(task.make_env(), agent, monitor_seeds(1, 120, 1), task.horizon)
    good = new.subset(np.flatnonzero(cp.met(task.success, new)))
    scores = np.nanmax(surprise(model, good, threshold.floor, 8), axis=(1, 2))
    rate = (scores > threshold.value).mean()
    se = np.sqrt(0.2 * 0.8 / len(good))
    assert len(good) >= 40 and rate <= 0.2 + 2 * se


@pytest.mark.parametrize(
    "alpha, message", [(0.0, r"in \(0, 1\)"), (1.5, r"in \(0, 1\)"), (0.01, "at least 99")]
)
def test_bad_alpha_is_one_line(true_model, det, alpha, message):
    task, _, runs = det
    with pytest.raises(InputError, match=message):
        calibrate_threshold(true_model, task, runs, alpha)


def test_runs_of_another_task_are_refused(true_model, det):
    task, agent, runs = det
    short = cp.rollout(task.make_env(), agent, [1, 2], 10)
    with pytest.raises(InputError, match="10 steps"):
        calibrate_threshold(true_model, task, short, 0.5)
    T = task.horizon  # a pendulum's runs: 3 state dims
    pend = cp.Trajectories(np.zeros((1, T + 1, 3)), np.zeros((1, T, 1)), np.array([T]))
    with pytest.raises(InputError, match="3 state and 1 action dims"):
        monitor(true_model, task, agent, pend, calibrate_threshold(true_model, task, runs, 0.5))


def test_monitor_on_the_command_line(trained, tmp_path, capsys, monkeypatch):
    from conftest import cli_run

    path, png = trained["mlp"].save(tmp_path / "mlp.pt"), tmp_path / "monitor.png"
    code, out, err = cli_run(capsys, monkeypatch, "monitor", path, "--agent", "lqr", "--preset",
                             "tiny", "--alpha", "0.2", "--calibration", "30", "--runs", "2",
                             "--samples", "4", "--particles", "4", "--out", png)  # fmt: skip
    assert code == 0, err
    assert "threshold " in out and "successful real runs: false alarms on at most 20%" in out
    assert out.count("real outcome: ") == 2 and "runs alarmed" in out
    assert png.stat().st_size > 10_000
    for args, message in [
        (["--alpha", "1.5"], "--alpha is a false-alarm rate in (0, 1), got 1.5"),
        (["--runs", "0"], "must be at least 1"),
        (["--alpha", "0.01", "--calibration", "20"], "needs at least 99 successful real runs"),
        (["--replay", tmp_path / "missing.npz"], "missing.npz"),
    ]:
        code, out, err = cli_run(capsys, monkeypatch, "monitor", path, "--agent", "lqr",
                                 "--preset", "tiny", "--particles", "2", *args)  # fmt: skip
        assert (
            code == 1 and len(err.strip().splitlines()) == 1 and message in err.replace("\n", " ")
        )


def test_watching_step_by_step_is_watching_the_log(true_model, det):
    from competency.monitor import Watcher

    task, agent, runs = det
    threshold = calibrate_threshold(true_model, task, runs, alpha=0.1)
    noisy = cp.get_task("cartpole-stochastic")
    real = cp.rollout(noisy.make_env(), agent, monitor_seeds(0, 3, 1), noisy.horizon)
    logged = monitor(true_model, noisy, agent, real, threshold, n_samples=4)
    watcher = Watcher(true_model, noisy, agent, threshold, n_samples=4)
    for e, w in enumerate(logged):
        assert watcher.start(real.obs[e, 0]) == w.start
        seen = [
            watcher.observe(real.actions[e, t], real.obs[e, t + 1]) for t in range(noisy.horizon)
        ]
        assert [r for r in seen if r is not None] == list(w.reassessments)
    with pytest.raises(InputError, match="the run is over"):
        watcher.observe(real.actions[0, 0], real.obs[0, 1])
    with pytest.raises(InputError, match="an action of 1 and a state of 4 values"):
        watcher.start(real.obs[0, 0])
        watcher.observe(real.actions[0, 0], real.obs[0, 1, :2])
