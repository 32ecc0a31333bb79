"""Policies: the LQR agent, and adapters for what users bring."""

import numpy as np
import pytest
import torch

import competency as cp
from competency.policies.lqr import linearise


def test_lqr_keeps_the_pole_up_from_gymnasiums_starting_states():
    task = cp.get_task("cartpole-deterministic")
    rng = np.random.default_rng(0)
    s0 = rng.uniform(-0.05, 0.05, (100, 4))
    real = cp.rollout(
        task.make_env(), task.make_agent(), seeds=range(100), horizon=task.horizon, states=s0
    )
    assert task.success(real.obs, real.actions).all()
    assert np.abs(real.obs[:, -1]).max() < 0.1  # and brings it back to the centre


def test_linearisation_matches_the_small_angle_physics():
    p = cp.envs.CartPoleParams()
    A, B = linearise(p)
    np.testing.assert_allclose(np.diag(A), 1.0)
    np.testing.assert_allclose([A[0, 1], A[2, 3]], p.tau)
    assert A[3, 2] > 0 and B[1, 0] > 0 and B[3, 0] < 0  # gravity topples; a push tilts back


def test_from_callable_and_from_torch_act_on_batches():
    pol = cp.policies.from_callable(lambda o: -o[:, :1])
    carry = pol.reset(torch.zeros(3, 4))
    _, a = pol.act(carry, torch.ones(3, 4))
    assert a.shape == (3, 1) and a.dtype == torch.float32 and torch.all(a == -1)
    tp = cp.policies.from_torch(torch.nn.Linear(4, 1))
    _, a = tp.act(tp.reset(torch.zeros(5, 4)), torch.zeros(5, 4))
    assert a.shape == (5, 1)
    assert isinstance(pol, cp.policies.Policy) and isinstance(task_agent(), cp.policies.Policy)


def task_agent():
    return cp.get_task("cartpole-stochastic").make_agent()


def test_bad_policies_are_named():
    with pytest.raises(cp.InputError, match="needs a function"):
        cp.policies.from_callable(3)
    nan = cp.policies.from_callable(lambda o: np.full((len(o), 1), np.nan), name="nan")
    with pytest.raises(cp.InputError, match="NaN"):
        nan.act(None, torch.zeros(2, 4))
    with pytest.raises(cp.UnknownNameError, match="unknown agent.*lqr"):
        cp.get_task("cartpole-stochastic").make_agent("ppo")


def test_a_stable_baselines3_agent_is_assessed_end_to_end(trained, tmp_path, monkeypatch):
    sb3 = pytest.importorskip("stable_baselines3")
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path))  # its logger's folder, else one per run in /tmp
    task = cp.get_task("cartpole-stochastic")
    agent = sb3.PPO(
        "MlpPolicy",
        task.make_env(),
        n_steps=128,
        batch_size=64,
        seed=0,
        device="cpu",
        policy_kwargs={"net_arch": [16, 16]},
    )
    agent.learn(256)
    policy = cp.policies.from_sb3(agent)
    real = cp.rollout(task.make_env(), policy, seeds=range(6), horizon=30)
    expected, _ = agent.predict(real.obs[:, 5], deterministic=True)
    np.testing.assert_allclose(real.actions[:, 5], np.clip(expected, -1, 1), atol=1e-6)
    fc = cp.forecast(trained["rvae"], policy, real.obs[:, 0], horizon=30, n_samples=4)
    p = cp.probability(fc, task.success)
    assert p.shape == (6,) and 0 <= cp.brier_score(p, task.success(real.obs, real.actions)) <= 1


def test_from_sb3_refuses_what_is_not_a_model():
    with pytest.raises(cp.InputError, match="predict"):
        cp.policies.from_sb3(object())
