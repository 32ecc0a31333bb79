"""`competency.testing`: the conformance kit passes our own models, policies and tasks, and
names a user's broken contract in one line, through the kit and through `cp.forecast`."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import competency as cp
from competency.models.base import ModelInfo, WorldModel
from competency.policies.base import bind_policy
from competency.policies.mpc import MPCConfig
from competency.testing import check_policy, check_task, check_world_model

CARTPOLE = ModelInfo("competency/CartPoleContinuous-v0", 4, 1, (-1.0,), (1.0,))


def _one_line(e: pytest.ExceptionInfo) -> str:
    message = str(e.value)
    assert "\n" not in message and len(message) < 240, message
    return message


# ------------------------------------------------------------------ ours pass


@pytest.mark.parametrize("kind", sorted(cp.MODELS))
def test_every_registered_model_kind_passes_the_kit(kind, trained, data):
    checked = check_world_model(trained[kind], data=data)
    assert "generator honoured" in checked and "loss" in checked
    assert ("stochastic declared" in checked) == trained[kind].stochastic


def test_an_ensemble_passes_the_kit(data, tiny):
    ens = cp.make_model("mlp", data, tiny.model_config("mlp"), ensemble=2)
    assert ens.n_members == 2 and ens.name == "mlp-x2"
    assert "state passed in and out" in check_world_model(ens, data=data)


def test_the_kit_leaves_the_model_as_it_was(trained, data):
    model = trained["rvae"]
    before, mode = {k: v.clone() for k, v in model.state_dict().items()}, model.training
    check_world_model(model, data=data)  # loss and fit_prior run on a copy
    after = model.state_dict()
    assert before.keys() == after.keys() and model.training == mode
    assert all(torch.equal(before[k], after[k]) for k in before)


def test_the_kit_passes_a_user_model_whose_init_state_takes_no_generator(true_model):
    # docs/design.md, Protocols: such a model still works, by a declared part
    assert type(true_model).init_takes_generator is False
    assert "deterministic declared" in check_world_model(true_model)


@pytest.mark.parametrize("name", sorted(cp.TASKS))
def test_the_papers_tasks_pass_the_kit(name):
    checked = check_task(cp.get_task(name), seeds=range(4), steps=3)
    assert {"instances", "criteria and outcomes", "reward"} <= set(checked)


def test_our_policies_pass_the_kit(task, trained, data):
    s0 = data.obs[:8, 0]
    lqr = task.make_agent("lqr")
    assert "deterministic declared" in check_policy(lqr, s0, action_dim=1)
    mpc = task.make_agent("mpc", trained["rnn"], MPCConfig(horizon=3, candidates=8))
    assert "generator honoured" in check_policy(mpc, s0, action_dim=1)
    pd = cp.policies.from_callable(lambda o: np.clip(o @ [[0.2], [0.3], [3.6], [0.9]], -1, 1))
    assert check_policy(pd, s0, action_dim=1)
    assert "agent mpc" in check_task(task, seeds=range(4), planner=trained["rnn"], steps=2)


def test_a_duck_typed_policy_declares_its_parts_or_gets_the_defaults():
    class Sampler:
        def reset(self, s0, task=None, generator=None):  # the documented way to sample
            return generator

        def act(self, carry, obs):
            return carry, torch.rand(len(obs), 1, generator=carry)

    class Named:
        name, deterministic = "zero", True

        def reset(self, s0, task=None):
            return None

        def act(self, carry, obs):
            return None, torch.zeros(len(obs), 1)

    bound = bind_policy(Sampler())
    assert bind_policy(bound) is bound  # bound once
    assert (bound.name, bound.deterministic, bound.samples) == ("Sampler", False, True)
    bound = bind_policy(Named())
    assert (bound.name, bound.deterministic, bound.samples) == ("zero", True, False)
    s0 = np.zeros((8, 4), np.float32)
    assert "generator honoured" in check_policy(Sampler(), s0, action_dim=1)
    assert "deterministic declared" in check_policy(Named(), s0, action_dim=1)


# ------------------------------------------------------------------ a broken model


class WrongShape(WorldModel):
    """A user model whose step drops a state dim."""

    kind = "wrong-shape"
    stochastic = False

    def __init__(self):
        super().__init__(CARTPOLE)

    def init_state(self, s0, generator=None):
        return s0

    def step(self, state, a, generator=None):
        return state[:, :3], state[:, :3]


class GlobalNoise(WorldModel):
    """A user model that samples from torch's global stream, not its generator."""

    kind = "global-noise"

    def __init__(self):
        super().__init__(CARTPOLE)

    def init_state(self, s0, generator=None):
        return s0

    def step(self, state, a, generator=None):
        s = state + (0 if generator is None else 0.01 * torch.randn_like(state))
        return s, s


class SaysDeterministic(GlobalNoise):
    kind = "says-deterministic"
    stochastic = False

    def step(self, state, a, generator=None):
        s = state + (0 if generator is None else torch.randn(state.shape, generator=generator))
        return s, s


def test_a_model_without_a_normaliser_passes_the_kit_and_forecasts_unbounded():
    class Bare(WrongShape):
        def __init__(self):
            super().__init__()
            self.norm = None

        def step(self, state, a, generator=None):
            return state + a, state + a

    model = Bare()
    assert model.device == torch.device("cpu") and check_world_model(model)
    policy = cp.policies.from_callable(lambda o: np.ones((len(o), 1)))
    fc = cp.forecast(model, policy, np.zeros((2, 4)), 30, 1)
    assert fc.obs[0, 0, -1, 0] == 30  # no bounds to keep it within


def test_a_model_with_the_wrong_state_shape_gets_one_line_from_the_kit_and_the_forecast():
    s0 = np.zeros((8, 4), np.float32)
    expected = "WorldModel.step returned s_next of shape [8, 3]; the contract is [K, S] = [8, 4]"
    with pytest.raises(cp.ContractError) as e:
        check_world_model(WrongShape(), s0)
    assert expected in _one_line(e)
    policy = cp.policies.from_callable(lambda o: np.zeros((len(o), 1)))
    with pytest.raises(cp.ContractError) as e:
        cp.forecast(WrongShape(), policy, s0, horizon=5, n_samples=1)
    assert expected in _one_line(e) and "wrong-shape" in str(e.value)


@pytest.mark.parametrize(
    "model, contract",
    [
        (GlobalNoise, "draws from the global RNG"),
        (SaysDeterministic, "declares stochastic = False but two generators gave different"),
    ],
)
def test_the_kit_names_a_generator_contract_broken(model, contract):
    with pytest.raises(cp.ContractError, match=contract) as e:
        check_world_model(model())
    _one_line(e)


def test_a_model_declaring_a_generator_its_init_state_lacks_is_refused_when_defined():
    with pytest.raises(cp.ContractError, match="declares init_takes_generator = True"):

        class Liar(WorldModel):
            kind = "liar"
            init_takes_generator = True

            def init_state(self, s0):
                return s0

            def step(self, state, a, generator=None):
                return state, state


def test_a_model_missing_step_or_not_a_world_model_is_refused():
    class NoStep(WorldModel):
        kind = "no-step"

        def init_state(self, s0, generator=None):
            return s0

    with pytest.raises(TypeError, match="abstract"):
        NoStep(CARTPOLE)
    with pytest.raises(cp.ContractError, match="is not a WorldModel") as e:
        check_world_model(object())
    _one_line(e)
    policy = cp.policies.from_callable(lambda o: np.zeros((len(o), 1)))
    with pytest.raises(cp.ContractError, match="is not a WorldModel"):
        cp.forecast(torch.nn.Linear(4, 4), policy, np.zeros((2, 4)), 3, 1)


def test_a_model_whose_state_is_not_a_tensor_or_a_named_tuple_gets_one_line():
    class Pair(WrongShape):
        def init_state(self, s0, generator=None):
            return (s0, s0)

        def step(self, state, a, generator=None):
            return (state[0], state[0]), state[0]

    contract = "WorldModel state is a tuple; the contract is a tensor s"
    with pytest.raises(cp.ContractError, match=contract) as e:
        check_world_model(Pair())
    _one_line(e)
    policy = cp.policies.from_callable(lambda o: np.zeros((len(o), 1)))
    with pytest.raises(cp.ContractError, match=contract):
        cp.forecast(Pair(), policy, np.zeros((2, 4)), 3, 1)


def test_a_model_whose_step_raises_gets_one_line_naming_the_call():
    class Raises(WrongShape):
        def step(self, state, a, generator=None):
            return state @ torch.ones(3, 3), state  # a shape error deep in torch

    with pytest.raises(cp.ContractError, match="WorldModel.step raised RuntimeError") as e:
        check_world_model(Raises())
    _one_line(e)


# ------------------------------------------------------------------ a broken policy


class Policy:
    """A user policy following the protocol, with one thing wrong (``bad``)."""

    def __init__(self, bad: str):
        self.bad = bad

    def reset(self, s0, task=None):
        return 0

    def act(self, carry, obs):
        K = len(obs)
        if self.bad == "shape":
            return carry + 1, torch.zeros(K, 3)
        if self.bad == "rows":
            return carry + 1, torch.zeros(K + 1, 1)
        if self.bad == "nan":
            return carry + 1, torch.full((K, 1), float("nan") if carry >= 1 else 0.0)
        if self.bad == "in place":
            obs[:, 0] = 0
        if self.bad == "no carry":
            return torch.zeros(K, 1)
        return carry + 1, torch.zeros(K, 1)


@pytest.mark.parametrize(
    "bad, contract",
    [
        ("shape", "Policy.act returned 3 action dims; the env's are 1"),
        ("rows", "returned actions of shape [9, 1]; the contract is [K, A] with K = 8"),
        ("nan", "returned NaN or inf actions; the contract is finite"),
        ("in place", "Policy.act changed its observations in place"),
        ("no carry", "the contract is a pair (carry, actions [K, A])"),
    ],
)
def test_a_broken_policy_gets_one_line_naming_the_contract(bad, contract):
    with pytest.raises(cp.ContractError) as e:
        check_policy(Policy(bad), np.ones((8, 4), np.float32), action_dim=1)
    assert contract in _one_line(e) and "'Policy'" in str(e.value)


@pytest.mark.parametrize(
    "bad, contract",
    [
        ("shape", "the policy gives 3 action dims, the model expects 1"),
        ("rows", "returned actions of shape [9, 1]; the contract is [K, A] with K = 8"),
        ("nan", "policy 'Policy' returned NaN or inf actions during the forecast"),
        ("no carry", "the contract is a pair (carry, actions [K, A])"),
    ],
)
def test_a_broken_policy_gets_one_line_from_the_forecast(bad, contract, true_model):
    with pytest.raises(cp.ContractError) as e:
        cp.forecast(true_model, Policy(bad), np.zeros((8, 4), np.float32), 5, 1)
    assert contract in _one_line(e)


def test_a_policy_declaring_what_it_lacks_is_refused():
    class Says(Policy):
        samples = True
        deterministic = "yes"

    with pytest.raises(cp.ContractError, match="Says.deterministic is a str; the contract is a"):
        bind_policy(Says("none"))
    Says.deterministic = True
    with pytest.raises(cp.ContractError, match="declares samples = True but its reset takes no"):
        bind_policy(Says("none"))
    with pytest.raises(cp.ContractError, match="is not a Policy"):
        bind_policy(lambda obs: obs)


# ------------------------------------------------------------------ a broken task


def test_a_broken_task_gets_one_line_naming_the_contract():
    from dataclasses import replace

    task = cp.get_task("cartpole-deterministic")
    wrong = cp.Criterion("wrong", lambda obs, actions: obs[..., 0] > 0, "per step, not per run")
    with pytest.raises(cp.InputError, match="returned shape .*expected one bool per") as e:
        check_task(replace(task, success=wrong), seeds=range(2), steps=2)
    _one_line(e)

    def reward(states, actions):
        return states.sum(-1).sum(-1)  # [k, M], not [k, M, H]

    with pytest.raises(cp.ContractError, match=r"Task.reward returned \[2, 2\]; the contract"):
        check_task(replace(task, reward=reward), seeds=range(2), steps=3)
    with pytest.raises(cp.ContractError, match="Task.horizon is 0"):
        check_task(replace(task, horizon=0))


def test_the_conformance_page_runs_as_written(capsys):
    import re
    from pathlib import Path

    page = Path(__file__).parents[1] / "docs" / "how-to" / "conformance.md"
    blocks = re.findall(r"^```python\n(.*?)^```$", page.read_text(), flags=re.M | re.S)
    assert len(blocks) == 3
    namespace: dict = {"__name__": "conformance"}
    for i, block in enumerate(blocks):
        exec(compile(block, f"{page.name}, block {i + 1}", "exec"), namespace)
    out = capsys.readouterr().out
    assert "deterministic declared" in out and "criteria and outcomes" in out
