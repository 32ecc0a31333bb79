"""The PDDM planner: its settings, its reward contract, and control with a perfect model."""

import numpy as np
import pytest
import torch

import competency as cp
from competency.policies.mpc import MPCConfig, MPCPolicy


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"candidates": 0}, "candidates M must be >= 1"),
        ({"horizon": 0}, "horizon must be >= 1"),
        ({"beta": 0.0}, r"beta must lie in \(0, 1\]"),
        ({"beta": 1.5}, r"beta must lie in \(0, 1\]"),
        ({"sigma": -1.0}, "sigma and gamma"),
        ({"precision": "fp8"}, "precision must be one of float32, bfloat16, float16, got 'fp8'"),
    ],
)
def test_bad_planner_settings_are_named(kwargs, match):
    with pytest.raises(cp.InputError, match=match):
        MPCConfig(**kwargs)


def test_a_reward_of_the_wrong_shape_is_named(true_model):
    policy = MPCPolicy(true_model, lambda s, a: s.sum(-1).sum(-1), MPCConfig(candidates=8))
    carry = policy.reset(torch.zeros(2, 4))
    with pytest.raises(cp.InputError, match=r"per-step rewards \[2, 8, 15\]"):
        policy.act(carry, torch.zeros(2, 4))


def test_the_mpc_agent_needs_a_planning_model(task):
    with pytest.raises(cp.InputError, match="planning model"):
        task.make_agent("mpc")


def test_planner_with_a_perfect_model_balances_the_pole(true_model):
    task = cp.get_task("cartpole-deterministic")
    agent = MPCPolicy(true_model, task.reward, MPCConfig(horizon=10, candidates=64))
    s0 = np.random.default_rng(0).uniform(-0.05, 0.05, (8, 4))
    real = cp.rollout(task.make_env(), agent, seeds=range(8), horizon=100, states=s0)
    assert task.success(real.obs, real.actions).all()
    assert np.abs(real.obs[:, -1, 2]).max() < 0.1


def test_same_seed_same_plan(true_model, task):
    obs = torch.tensor([[0.1, 0.0, 0.05, -0.1], [0.0, 0.3, -0.02, 0.0]])

    def plan(seed):
        agent = MPCPolicy(true_model, task.reward, MPCConfig(horizon=5, candidates=16), seed=seed)
        return agent.act(agent.reset(obs), obs)[1]

    torch.testing.assert_close(plan(0), plan(0), rtol=0, atol=0)
    assert not torch.allclose(plan(0), plan(1))


def test_the_carry_follows_the_real_history(trained, task):
    agent = task.make_agent("mpc", trained["rnn"])
    agent.config = MPCConfig(horizon=4, candidates=8)
    obs = torch.zeros(3, 4)
    carry = agent.reset(obs)
    carry, a = agent.act(carry, obs)
    assert carry.mean.shape == (3, 4, 1) and torch.equal(carry.prev, a)
    assert carry.model_state.h.abs().sum() > 0  # the planner's GRU has seen one step
    assert a.abs().max() <= 1


@pytest.mark.slow
def test_mpc_with_a_trained_planning_rnn_keeps_the_pole_up():
    """Issue 3's bar: from Gymnasium's starting states, at least 95 of 100 episodes."""
    from competency.presets import get_preset

    task = cp.get_task("cartpole-deterministic")
    demo = get_preset("demo")
    data = cp.collect(task.make_env(), demo.n_episodes, demo.collect_horizon, seed=0)
    planner = cp.make_model("rnn", data, demo.planner, seed=1)  # the agent's own planner
    cp.train(planner, data, demo.planner_settings, seed=1, progress=False)
    agent = task.make_agent("mpc", planner, demo.mpc)
    s0 = np.random.default_rng(0).uniform(-0.05, 0.05, (100, 4))
    real = cp.rollout(task.make_env(), agent, seeds=range(100), horizon=task.horizon, states=s0)
    assert task.success(real.obs, real.actions).sum() >= 95


def test_forecasts_and_real_rollouts_plan_with_independent_streams(true_model, task):
    """The same starting rows in a forecast and in the oracle's re-runs must not share the
    planner's noise; the forecast's seed must reach the planner."""
    from competency.forecast import forecast_rows

    agent = MPCPolicy(true_model, task.reward, MPCConfig(horizon=3, candidates=8))
    s0 = torch.zeros(4, 4) + torch.tensor([0.0, 0.0, 0.05, 0.0])

    def first_actions(generator):
        return forecast_rows(true_model, agent, s0, 3, generator)[1][:, 0]

    a = first_actions(torch.Generator().manual_seed(1))
    b = first_actions(torch.Generator().manual_seed(2))
    assert not torch.allclose(a, b)  # the forecast seed reaches the planner
    real = cp.rollout(task.make_env(), agent, seeds=range(4), horizon=3, states=s0.numpy())
    assert not np.allclose(real.actions[:, 0], a.numpy())
    again = cp.rollout(task.make_env(), agent, seeds=range(4), horizon=3, states=s0.numpy())
    np.testing.assert_array_equal(real.actions, again.actions)  # the seeds fix the agent


def test_a_task_without_a_reward_refuses_the_mpc_agent_in_one_line(trained):
    from dataclasses import replace

    task = replace(cp.get_task("cartpole-stochastic"), reward=None)
    with pytest.raises(cp.InputError, match="plans with the task's reward"):
        task.make_agent("mpc", trained["rnn"])


def three_actions(policy: MPCPolicy, obs: torch.Tensor, seed: int) -> torch.Tensor:
    """``[3, K, A]`` the actions of three steps from ``obs`` (held there), planning with
    the stream ``seed``; the carry's warm start stays float32 throughout."""
    carry = policy.reset(obs, generator=torch.Generator().manual_seed(seed))
    actions = []
    for _ in range(3):
        carry, a = policy.act(carry, obs)
        actions.append(a)
        assert carry.mean.dtype == torch.float32
    return torch.stack(actions)


def test_the_plan_does_not_depend_on_the_thread_count(trained, task, data):
    """The CPU planner's chunks run side by side on a pool, each on one thread: one
    thread or two, the same actions bit for bit."""
    obs = torch.as_tensor(data.obs[:, 0])[:40]
    config = MPCConfig(candidates=16, horizon=4, max_rows=64)  # 10 chunks of 4 problems
    before, plans = torch.get_num_threads(), []
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            plans.append(three_actions(MPCPolicy(trained["rnn"], task.reward, config), obs, 3))
            assert torch.get_num_threads() == threads  # the pool gives the threads back
    finally:
        torch.set_num_threads(before)
    assert torch.equal(plans[0], plans[1])


@pytest.mark.parametrize("precision", ["bfloat16", "float16"])
def test_a_reduced_precision_planner_plans_as_float32_does(trained, task, data, precision):
    """The candidates' rollout in bfloat16 or float16 (matmuls under autocast, the states
    and returns float32): the same sampling noise, so the plans differ only by the
    rounding of the predicted returns; and the planning RNN really ran in that precision."""
    obs = torch.as_tensor(data.obs[:, 0])[:16]
    plans = {}
    for p in ("float32", precision):
        policy = MPCPolicy(trained["rnn"], task.reward, MPCConfig(8, 64, precision=p))
        plans[p] = three_actions(policy, obs, 0)
        assert plans[p].dtype == torch.float32
    low, high = cp.models.base.action_bounds(trained["rnn"], "cpu")
    err = (plans[precision] - plans["float32"]).abs().max() / (high - low).max()
    assert 0 < err < 0.02  # it did round differently, and by little


def test_gru_step_under_a_cpu_autocast_rounds_its_matmuls():
    """gru_cell has no autocast rule on a CPU; `gru_step` then writes it out as linears,
    which are float32 to rounding and bfloat16-rounded under the autocast."""
    from competency.models._nn import gru_step

    gru = torch.nn.GRU(5, 16, batch_first=True)
    x, h = torch.randn(64, 5), torch.randn(64, 16)
    exact = gru_step(gru, x, h)
    with torch.autocast("cpu", torch.bfloat16):
        low = gru_step(gru, x, h)
    assert low.dtype == torch.float32
    err = (low - exact).abs().max().item()
    assert 1e-4 < err < 3e-2
