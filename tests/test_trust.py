"""The trust check where the data's episodes end before the horizon (issue 33): a forecast
is read up to where the data say an episode ends, as a real run is padded there; and
`Trust.risk`, the ranking of the forecasts likeliest to miss."""

from dataclasses import replace

import numpy as np
import pytest

import competency as cp
from competency.support import attach_support
from competency.trust import has_support, trust
from competency.types import Forecast

ENV = "InvertedPendulum-v5"  # ends where the pole leaves +-0.2 rad (obs[1])


@pytest.fixture(scope="module")
def falling():
    """Random-action data on InvertedPendulum (nearly every episode ends within 20 steps) and an
    untrained MLP that keeps its support."""
    data = cp.collect(ENV, 400, 20, seed=0)
    model = cp.make_model("mlp", data, seed=0)
    attach_support(model, data)
    return data, model


def _forecast(obs: np.ndarray) -> Forecast:
    """``obs [B, N, T+1, S]`` with zero actions as a forecast."""
    B, N, T1, _ = obs.shape
    return Forecast(obs.astype(np.float32), np.zeros((B, N, T1 - 1, 1), np.float32), "mlp")


def test_the_data_say_where_episodes_end(falling):
    """The pole's angle is bounded on both sides by the data's ends; no other dim is."""
    data, model = falling
    assert (data.lengths < data.horizon).mean() > 0.5
    low, high = model.support_ends.numpy()
    assert np.isfinite(low[1]) and np.isfinite(high[1])
    others = [0, 2, 3]
    assert np.isinf(low[others]).all() and np.isinf(high[others]).all()


def test_what_follows_an_end_does_not_count(falling, tmp_path):
    """An episode that ended, padded as a real run is, and the same episode wandering on
    after its end far beyond anything in the data: the same trust, ended, on the data."""
    data, model = falling
    model = cp.load_model(model.save(tmp_path / "m.pt"))  # the ends are saved
    assert has_support(model) and "support_ends" in model._buffers
    e = int(np.flatnonzero((data.lengths > 5) & (data.lengths < data.horizon))[0])
    n = int(data.lengths[e])
    padded = data.obs[e][None, None]  # [1, 1, T+1, S]: held at the state it ended in
    wandering = padded.copy()
    wandering[..., n + 1 :, :] = 50.0 * np.sign(data.obs[e, n, 1])  # far off, the same side
    t_pad, t_wander = (
        trust(model, _forecast(padded), 0.04),
        trust(model, _forecast(wandering), 0.04),
    )
    assert t_wander.score[0] == pytest.approx(t_pad.score[0])
    assert t_pad.score[0] < 1.5 and t_pad.ended.tolist() == [1.0]
    assert t_pad.warning(0) == ""


def test_off_the_data_where_no_episode_ends_is_low_trust(falling):
    """The cart's velocity at 100x the data's, the pole upright: no end, far off the data."""
    data, model = falling
    obs = np.repeat(data.obs[:1, :1], data.horizon + 1, 1)[None]  # [1, 1, T+1, S] at rest
    obs[..., 5:, 2] = 100 * np.abs(data.obs[..., 2]).max()
    t = trust(model, _forecast(obs), 0.04)
    assert t.ended.tolist() == [0.0]
    assert t.score[0] > 5 and t.low.tolist() == [True]
    assert t.leaves_at[0] == pytest.approx(5 * 0.04)


def test_data_that_run_to_the_horizon_keep_no_ends(trained, data):
    """The tiny preset's CartPole never ends an episode: no ends kept, trust as before."""
    assert (data.lengths == data.horizon).all()
    model = trained["mlp"]
    assert has_support(model) and "support_ends" not in model._buffers
    fc = _forecast(np.repeat(data.obs[:2, None], 2, 1))
    assert trust(model, fc, 0.02).ended is None


def test_risk_ranks_even_odds_first_on_or_off_the_data(falling):
    """`Trust.risk`: f (1 - f), the same for f and 1 - f, whether or not the forecast leaves
    the data or an ensemble's members disagree."""
    data, model = falling
    rest = np.repeat(data.obs[:1, :1], data.horizon + 1, 1)  # [1, T+1, S] at rest, on the data
    far = rest.copy()
    far[:, 5:, 2] = 100 * np.abs(data.obs[..., 2]).max()
    N = 10
    # instances: sure, even, 30% and 70% on the data; sure and even off it
    obs = np.stack([np.repeat(x, N, 0) for x in (rest,) * 4 + (far,) * 2])  # [6, N, T+1, S]
    marked = np.zeros((6, N), bool)
    marked[1, :5] = marked[2, :3] = marked[3, :7] = marked[5, :5] = True
    obs[marked, 0, 0] += 1e-3  # the criterion's mark: a start nudged right

    def nudged(obs, actions):
        return obs[..., 0, 0] > rest[0, 0, 0] + 5e-4

    fc = _forecast(obs)
    t = trust(model, fc, 0.04, nudged)
    assert t.probability.tolist() == [0.0, 0.5, 0.3, 0.7, 0.0, 0.5]
    assert t.score[0] < 1 < t.score[4]
    assert t.risk.tolist() == pytest.approx([0.0, 0.25, 0.21, 0.21, 0.0, 0.25])
    assert t.risk[2] == t.risk[3]  # exactly: a ranking with no float tie-break
    assert trust(model, fc, 0.04).risk is None  # no criterion, no risk
    # two members, one sure of a fall where the other says 60%: the pooled 30% is the risk
    members = np.zeros((6, N), np.int64)
    members[:, N // 2 :] = 1
    split = obs.copy()
    split[0, N // 2 : N // 2 + 3, 0, 0] += 1e-3  # instance 0: member 1 succeeds 3 of 5
    t2 = trust(model, replace(fc, obs=split, members=members), 0.04, nudged)
    assert t2.disagreement[0] > 0.1
    assert t2.probability[0] == pytest.approx(0.3)
    assert t2.risk[0] == pytest.approx(0.3 * 0.7)
