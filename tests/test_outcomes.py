"""Criteria, probabilities, statements with intervals, and the Brier score."""

import numpy as np
import pytest

import competency as cp
from competency.evaluate import bootstrap_interval, expected_calibration_error
from competency.outcomes import interval


def test_perfect_forecaster_scores_zero_and_constant_half_a_quarter():
    o = np.array([1, 0, 1, 1, 0, 0, 1, 0])
    assert cp.brier_score(o.astype(float), o) == 0.0
    assert cp.brier_score(np.full(8, 0.5), o) == pytest.approx(0.25)
    assert cp.brier_score(1.0 - o, o) == 1.0


def test_brier_refuses_mismatched_or_out_of_range_input():
    with pytest.raises(cp.InputError, match="same length"):
        cp.brier_score(np.zeros(3), np.zeros(4))
    with pytest.raises(cp.InputError, match=r"\[0, 1\]"):
        cp.brier_score(np.array([1.5, 0.0]), np.array([1, 0]))


def test_oracle_brier_is_the_unbiased_p_one_minus_p():
    # p = 0.5 exactly: k = 5 of 10 gives 5*5/(10*9); certain instances give 0
    assert cp.oracle_brier(np.array([5, 0, 10]), 10) == pytest.approx((25 / 90) / 3)
    # unbiased: averaging over binomial draws recovers p(1-p)
    rng = np.random.default_rng(0)
    k = rng.binomial(4, 0.3, 200_000)
    assert cp.oracle_brier(k, 4) == pytest.approx(0.21, abs=2e-3)
    with pytest.raises(cp.InputError, match="at least 2"):
        cp.oracle_brier(np.array([1]), 1)


def test_probability_and_statement_from_a_forecast():
    obs = np.zeros((2, 10, 5, 1))
    obs[0, :7, -1, 0] = 1.0  # 7 of 10 forecasts of instance 0 end high
    fc = cp.Forecast(obs, np.zeros((2, 10, 4, 1)))
    crit = cp.Criterion("high", lambda o, a: o[..., -1, 0] > 0.5, "the value ends high")
    np.testing.assert_allclose(cp.probability(fc, crit), [0.7, 0.0])
    s = cp.statements(fc, crit)[0]
    lo, hi = interval(7, 10)
    assert (s.probability, s.low, s.high) == (0.7, lo, hi)
    assert str(s) == (
        f"70% confidence (95% interval {100 * lo:.0f}-{100 * hi:.0f}%, "
        "10 forecasts) that the value ends high"
    )


def test_wilson_interval_matches_the_formula():
    k, n, z = 87, 100, 1.959963984540054
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    np.testing.assert_allclose(interval(k, n), (centre - half, centre + half), rtol=1e-9)
    text = cp.statement(87, 100, "the pole stays up").text
    assert text.startswith("87% confidence (95% interval 79-92%")


def test_criterion_of_the_wrong_shape_or_type_is_named():
    fc = cp.Forecast(np.zeros((2, 3, 5, 1)), np.zeros((2, 3, 4, 1)))
    with pytest.raises(cp.InputError, match=r"returned shape \[2\], expected .*\[2, 3\]"):
        cp.probability(fc, lambda o, a: o[:, 0, -1, 0] > 0)
    with pytest.raises(cp.InputError, match="booleans"):
        cp.probability(fc, lambda o, a: o[..., -1, 0] + 0.5)


def test_cartpole_outcomes_on_known_trajectories(task):
    p = cp.envs.CartPoleParams()
    obs = np.zeros((4, task.horizon + 1, 4), np.float32)
    obs[1, 50:, 2] = p.theta_threshold + 0.01  # falls at step 50
    obs[2, 120:, 0] = -p.x_threshold - 0.1  # leaves the track at step 120
    obs[3, -1, 2] = -p.theta_threshold - 0.01  # falls at the very last step
    acts = np.zeros((4, task.horizon, 1), np.float32)
    np.testing.assert_array_equal(task.success(obs, acts), [True, False, False, False])
    np.testing.assert_allclose(
        task.outcome_map["time_upright"](obs, acts),
        [task.horizon * p.tau, 49 * p.tau, 119 * p.tau, (task.horizon - 1) * p.tau],
    )
    crit = task.outcome_map["time_upright"].at_least(2.0, "the pole stays up for 2 s")
    np.testing.assert_array_equal(crit(obs, acts), [True, False, True, True])


def test_calibration_error_and_bootstrap():
    o = np.array([0, 0, 1, 1] * 25, float)
    assert expected_calibration_error(o.copy(), o) == 0.0
    assert expected_calibration_error(np.full(100, 0.5), o) == pytest.approx(0.0)
    assert expected_calibration_error(np.full(100, 0.9), o) == pytest.approx(0.4)
    lo, hi = bootstrap_interval((np.full(100, 0.5) - o) ** 2)
    assert lo == hi == 0.25
