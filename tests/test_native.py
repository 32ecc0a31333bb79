"""The native planner kernel: the same states as the RNN's torch steps up to float rounding,
torch ops where it is switched off or does not build, and non-finite states kept so."""

import os
import shutil
import warnings

import numpy as np
import pytest
import torch

import competency as cp
from competency import native
from competency.models.base import WorldModel
from competency.models.rnn import RNNConfig
from competency.policies.mpc import MPCConfig, MPCPolicy


@pytest.fixture
def fresh_kernels():
    """`native.kernels` looked up anew in the test, and again after it (the build itself
    stays in torch's on-disk cache, so the second lookup only loads it)."""
    native.kernels.cache_clear()
    yield
    native.kernels.cache_clear()


def built():
    """The kernel, which must build wherever a C++ compiler is on the PATH (the test skips
    only where none is)."""
    if shutil.which(os.environ.get("CXX", "c++")) is None:
        pytest.skip("no C++ compiler here")
    assert native.kernels() is not None, "the native kernel did not build"
    return native.kernels()


def planning_rnn(variant, head_layers=1, seed=0):
    task = cp.get_task(variant)
    data = cp.collect(task.make_env(), 8, 6, seed=0)
    config = RNNConfig(hidden=24, head=16, head_layers=head_layers, l1=True)
    return cp.make_model("rnn", data, config, seed=seed).eval(), data


@pytest.mark.parametrize("variant", ["cartpole-stochastic", "pusher-stochastic"])
def test_the_kernel_steps_the_rnn_as_torch_does(variant):
    model, data = planning_rnn(variant)
    built()
    g = torch.Generator().manual_seed(0)
    s0 = torch.as_tensor(np.resize(data.obs[:, 0], (37, model.state_dim)))  # 37: no vector multiple
    state = model.init_state(s0)._replace(h=torch.randn(37, 24, generator=g) * 0.5)
    actions = torch.rand(37, 5, model.action_dim, generator=g) * 2 - 1
    with torch.inference_mode():
        fast = model.rollout(state, actions)
        slow = WorldModel.rollout(model, state, actions)  # step by step on torch ops
    assert fast.shape == (37, 5, model.state_dim)
    torch.testing.assert_close(fast, slow, rtol=1e-4, atol=1e-5)
    assert not torch.equal(fast, slow)  # it did run the kernel: rounding differs


def test_non_finite_states_stay_non_finite():
    model, _ = planning_rnn("cartpole-stochastic")
    built()
    s0 = torch.tensor([[0.0, 0.0, 0.0, 0.0], [float("inf"), 0.0, 0.0, 0.0], [float("nan")] * 4])
    with torch.inference_mode():
        states = model.rollout(model.init_state(s0), torch.zeros(3, 4, 1))
    assert torch.isfinite(states[0]).all()
    assert not torch.isfinite(states[1:, -1]).all(-1).any()  # the planner weighs them 0


def test_switched_off_the_planner_runs_on_torch_ops(monkeypatch, fresh_kernels):
    monkeypatch.setenv(native.ENV, "0")
    model, data = planning_rnn("cartpole-stochastic")
    assert native.kernels() is None and native.kernel_name() == "torch"
    s0 = torch.as_tensor(data.obs[:, 0])
    actions = torch.rand(8, 4, 1, generator=torch.Generator().manual_seed(1))
    with torch.inference_mode():
        states = model.rollout(model.init_state(s0), actions)
        loop = WorldModel.rollout(model, model.init_state(s0), actions)
    assert torch.equal(states, loop)


def test_a_failed_build_warns_once_and_the_planner_still_plans(monkeypatch, fresh_kernels):
    import torch.utils.cpp_extension as ext

    def no_compiler(*args, **kwargs):
        raise RuntimeError("Error building extension: g++ not found\nmore detail")

    monkeypatch.setattr(ext, "load", no_compiler)
    model, data = planning_rnn("cartpole-stochastic")
    with pytest.warns(RuntimeWarning, match=r"did not build \(Error building extension: g\+\+"):
        assert native.kernels() is None
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no second warning: the failure is remembered
        assert native.kernels() is None
    task = cp.get_task("cartpole-stochastic")
    policy = MPCPolicy(model, task.reward, MPCConfig(horizon=3, candidates=8))
    obs = torch.as_tensor(data.obs[:, 0])
    _, a = policy.act(policy.reset(obs), obs)
    assert a.shape == (8, 1) and torch.isfinite(a).all()


def test_other_heads_and_autograd_take_torch_ops():
    model, data = planning_rnn("cartpole-stochastic", head_layers=2)
    state = model.init_state(torch.as_tensor(data.obs[:, 0]))
    actions = torch.zeros(8, 3, 1)
    with torch.inference_mode():
        assert native.rnn_rollout(model, state.h, state.s, actions) is None  # two head layers
    one, _ = planning_rnn("cartpole-stochastic")
    assert native.rnn_rollout(one, state.h, state.s, actions) is None  # autograd is on
    with torch.inference_mode():  # float64 actions: torch's ops, not a kernel's dtype error
        assert native.rnn_rollout(one, state.h, state.s, actions.double()) is None


def test_native_and_torch_plans_agree(monkeypatch, fresh_kernels):
    model, data = planning_rnn("cartpole-stochastic")
    task = cp.get_task("cartpole-stochastic")
    obs = torch.as_tensor(data.obs[:, 0])

    def plan():
        native.kernels.cache_clear()
        policy = MPCPolicy(model, task.reward, MPCConfig(horizon=4, candidates=32))
        carry = policy.reset(obs, generator=torch.Generator().manual_seed(0))
        return policy.act(carry, obs)[1]

    fast = plan()
    built()
    monkeypatch.setenv(native.ENV, "0")
    torch.testing.assert_close(fast, plan(), rtol=1e-4, atol=1e-4)
