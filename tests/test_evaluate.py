"""Ground truth from real rollouts, the oracle's floor, and scoring a model."""

import numpy as np
import pytest

import competency as cp
from competency.evaluate import ground_truth, oracle_seeds, real_successes, score_model


def test_rollout_is_batched_reproducible_and_pads_early_ends(task):
    agent = task.make_agent()
    a = cp.rollout(task.make_env(), agent, seeds=range(5), horizon=40)
    b = cp.rollout(task.make_env(), agent, seeds=range(5), horizon=40)
    np.testing.assert_array_equal(a.obs, b.obs)
    assert a.obs.shape == (5, 41, 4) and np.all(a.lengths == 40)
    first = task.make_env().reset(seed=3)[0]
    np.testing.assert_array_equal(a.obs[3, 0], first)  # an instance is its reset seed
    env = cp.get_task("cartpole-deterministic").make_env()
    ended = cp.rollout(
        lambda: env.unwrapped.__class__(terminate=True),
        cp.policies.from_callable(lambda o: np.ones((len(o), 1))),
        seeds=range(3),
        horizon=200,
    )
    assert np.all(ended.lengths < 200)


def test_rollout_runs_any_gymnasium_env():
    policy = cp.policies.from_callable(lambda o: np.zeros((len(o), 1)))
    real = cp.rollout("Pendulum-v1", policy, seeds=[0, 1], horizon=10)
    assert real.obs.shape == (2, 11, 3)


def test_deterministic_variant_has_certain_outcomes_and_a_zero_oracle():
    task = cp.get_task("cartpole-deterministic")
    ev = ground_truth(task, task.make_agent(), n_instances=40, n_real=4)
    assert set(np.unique(ev.true_successes)) <= {0, 4}
    np.testing.assert_array_equal(ev.true_successes == 4, ev.outcomes)
    assert ev.oracle == 0.0


def test_oracle_reruns_use_fresh_hidden_draws(task):
    seeds = np.array([10, 11])
    rerun = oracle_seeds(seeds, 5)
    assert rerun.shape == (2, 5) and not np.isin(rerun, seeds).any()
    assert len(np.unique(rerun)) == 10
    env = task.make_env()
    s0 = np.stack([env.reset(seed=int(s))[0] for s in seeds])
    k = real_successes(env, task.make_agent(), task.success, s0, seeds, 5, 30)
    assert k.shape == (2,) and np.all((k >= 0) & (k <= 5))


def test_perfect_model_scores_zero_on_the_deterministic_variant(true_model):
    task = cp.get_task("cartpole-deterministic")
    agent = task.make_agent()
    ev = ground_truth(task, agent, n_instances=30, n_real=2)
    assert 0 < ev.outcomes.mean() < 1
    score = score_model(ev, task, true_model, agent, n_samples=3)
    assert score.brier == 0.0 and score.ece == 0.0


def test_stochastic_variant_spreads_the_true_probabilities(task):
    """The task's starting distribution is chosen so that the LQR agent's success
    probability is spread over (0, 1), not piled at 0 and 1 (README, "The task")."""
    ev = ground_truth(task, task.make_agent(), n_instances=150, n_real=20)
    p = ev.true_p
    assert 0.5 < ev.outcomes.mean() < 0.9
    assert np.mean((p > 0.05) & (p < 0.95)) > 0.1
    assert 0.01 < ev.oracle < 0.1


def test_trained_models_are_scored_against_the_truth(trained, task):
    ev = ground_truth(task, task.make_agent(), n_instances=6, n_real=4)
    for m in trained.values():
        s = score_model(ev, task, m, task.make_agent(), n_samples=4, name=m.kind)
        assert 0.0 <= s.brier <= 1.0 and s.probabilities.shape == (6,)
        assert s.brier_interval[0] <= s.brier <= s.brier_interval[1]
        scored = ev.with_score(s)
        assert s.model not in ev.scores and scored.n_samples == 4  # ev is left as it was
        assert len(scored.scores) == len(ev.scores) + 1
        ev = scored
    assert [r["model"] for r in ev.table()] == [*trained, "oracle"]


def test_bad_instance_counts_are_refused(task):
    with pytest.raises(cp.InputError, match="n_instances"):
        ground_truth(task, task.make_agent(), n_instances=0, n_real=4)


def test_the_rerun_brier_is_the_mean_over_reruns_and_the_oracle_is_its_floor():
    from competency.evaluate import rerun_brier

    rng = np.random.default_rng(0)
    R = 7
    outcomes = rng.random((5, R)) < 0.4  # [B, R]
    f = np.array([0.0, 0.3, 0.5, 0.9, 1.0])
    direct = ((f[:, None] - outcomes) ** 2).mean(1)
    np.testing.assert_allclose(rerun_brier(f, outcomes.sum(1), R), direct)
    # forecasting the true p: the rerun Brier's mean is the oracle's floor in expectation
    p = rng.uniform(0, 1, 20000)
    k = rng.binomial(R, p)
    assert rerun_brier(p, k, R).mean() == pytest.approx(cp.oracle_brier(k, R), abs=3e-3)


def test_the_paired_interval_sees_a_small_shared_shift_that_unpaired_intervals_miss():
    from competency.evaluate import bootstrap_interval

    rng = np.random.default_rng(0)
    shared = rng.uniform(0, 0.5, 200)  # instance difficulty both models share
    a, b = shared, shared + 0.01 + rng.normal(0, 0.002, 200)
    mean, lo, hi = cp.paired_interval(a, b)
    assert mean == pytest.approx(-0.01, abs=1e-3)
    assert lo < mean < hi < 0  # paired: measurably lower
    a_lo, a_hi = bootstrap_interval(a)
    b_lo, b_hi = bootstrap_interval(b)
    assert a_hi > b_lo  # unpaired intervals overlap
    with pytest.raises(cp.InputError, match="same length"):
        cp.paired_interval(a, b[:10])


def test_calibration_bins_count_each_bin_with_its_wilson_interval_and_its_reruns():
    from competency.evaluate import calibration_bins
    from competency.outcomes import interval

    f = np.array([0.05, 0.05, 0.95, 0.95, 0.97])
    o = np.array([0, 1, 1, 1, 1])
    k = np.array([1, 2, 4, 3, 4])
    bins = calibration_bins(f, o, k, n_real=4)
    np.testing.assert_allclose(bins.forecast, [0.05, (0.95 + 0.95 + 0.97) / 3])
    np.testing.assert_allclose(bins.frequency, [0.5, 1.0])
    assert bins.count.tolist() == [2, 3]
    np.testing.assert_allclose([bins.low[0], bins.high[0]], interval(1, 2))
    assert bins.low[1] < 1.0 == bins.high[1]  # 3 of 3 is not certainty
    np.testing.assert_allclose(bins.rerun_frequency, [3 / 8, 11 / 12])
