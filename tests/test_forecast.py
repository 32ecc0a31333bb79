"""Algorithm 1, batched: shapes, the policy on forecast states, seeds, chunks, bad input."""

import numpy as np
import pytest
import torch

import competency as cp
from conftest import KINDS


@pytest.mark.parametrize("kind", KINDS)
def test_forecast_shapes_and_starting_state(kind, trained, task, data):
    s0 = data.obs[:3, 0]
    fc = cp.forecast(trained[kind], task.make_agent(), s0, horizon=12, n_samples=5, seed=0)
    assert fc.obs.shape == (3, 5, 13, 4) and fc.actions.shape == (3, 5, 12, 1)
    np.testing.assert_array_equal(fc.obs[:, :, 0], np.repeat(s0[:, None], 5, 1))
    assert np.all(np.isfinite(fc.obs)) and np.all(np.abs(fc.actions) <= 1)


def test_deterministic_rnn_gives_one_trajectory_stochastic_models_many(trained, task, data):
    s0 = data.obs[:2, 0]
    fcs = {k: cp.forecast(m, task.make_agent(), s0, 10, 6, seed=0) for k, m in trained.items()}
    assert np.all(fcs["rnn"].obs == fcs["rnn"].obs[:, :1])
    for kind in ("rvae", "mlp"):
        assert fcs[kind].obs[:, :, -1].std(1).min() > 0


@pytest.mark.parametrize("kind", KINDS)
def test_same_seed_same_forecast(kind, trained, task, data):
    s0 = data.obs[:4, 0]
    a = cp.forecast(trained[kind], task.make_agent(), s0, 10, 4, seed=7)
    b = cp.forecast(trained[kind], task.make_agent(), s0, 10, 4, seed=7)
    np.testing.assert_array_equal(a.obs, b.obs)
    if kind != "rnn":
        c = cp.forecast(trained[kind], task.make_agent(), s0, 10, 4, seed=8)
        assert not np.allclose(a.obs, c.obs)


def test_chunking_does_not_change_a_deterministic_forecast(trained, task, data):
    s0 = data.obs[:5, 0]
    whole = cp.forecast(trained["rnn"], task.make_agent(), s0, 15, 3, chunk_size=10_000)
    pieces = cp.forecast(trained["rnn"], task.make_agent(), s0, 15, 3, chunk_size=2)
    np.testing.assert_allclose(whole.obs, pieces.obs, rtol=0, atol=1e-6)


def test_the_policy_acts_on_the_forecast_states(trained, data):
    seen = []

    def fn(obs):
        seen.append(obs.copy())
        return np.full((len(obs), 1), 0.5)

    fc = cp.forecast(trained["mlp"], cp.policies.from_callable(fn), data.obs[:2, 0], 6, 3)
    seen = np.stack(seen, 1)  # [B*N, T, S]
    np.testing.assert_allclose(seen, fc.obs[:, :, :-1].reshape(6, 6, 4), rtol=0, atol=1e-6)
    assert np.all(fc.actions == 0.5)


def test_perfect_model_reproduces_the_real_deterministic_rollout(true_model):
    task = cp.get_task("cartpole-deterministic")
    real = cp.rollout(task.make_env(), task.make_agent(), seeds=range(6), horizon=task.horizon)
    fc = cp.forecast(true_model, task.make_agent(), real.obs[:, 0], task.horizon, 2)
    np.testing.assert_allclose(fc.obs[:, 0], real.obs, atol=1e-4)
    np.testing.assert_array_equal(
        task.success(fc.obs, fc.actions)[:, 0], task.success(real.obs, real.actions)
    )


@pytest.mark.parametrize(
    "s0,match",
    [
        (np.zeros((2, 3)), r"shape \[K, 4\]"),
        (np.zeros(4), r"shape \[K, 4\]"),
        (np.array([[0.0, np.nan, 0, 0]]), "NaN"),
        (np.array([[0.0, np.inf, 0, 0]]), "NaN or inf"),
    ],
)
def test_bad_starting_states_are_named(trained, task, s0, match):
    with pytest.raises(cp.InputError, match=match):
        cp.forecast(trained["rnn"], task.make_agent(), s0, 5, 2)


@pytest.mark.parametrize("horizon,n", [(0, 2), (-3, 2), (5, 0), (5, -1)])
def test_non_positive_sizes_are_refused(trained, task, horizon, n):
    with pytest.raises(cp.InputError, match="must be >= 1"):
        cp.forecast(trained["rnn"], task.make_agent(), np.zeros((1, 4)), horizon, n)


def test_policy_with_wrong_action_shape_is_named(trained):
    bad = cp.policies.from_callable(lambda obs: np.zeros((len(obs), 3)), name="bad")
    with pytest.raises(cp.InputError, match="3 action dims"):
        cp.forecast(trained["rnn"], bad, np.zeros((2, 4)), 5, 2)
    worse = cp.policies.from_callable(lambda obs: np.zeros(1), name="worse")
    with pytest.raises(cp.InputError, match="policy 'worse' returned actions of shape"):
        cp.forecast(trained["rnn"], worse, np.zeros((2, 4)), 5, 2)


def test_forecast_accepts_torch_input_and_returns_numpy(trained, task):
    fc = cp.forecast(trained["mlp"], task.make_agent(), torch.zeros(2, 4), 4, 2)
    assert isinstance(fc.obs, np.ndarray) and fc.model == "mlp"


def test_a_sampling_policy_gets_n_forecasts_even_from_a_deterministic_model(trained, data):
    rng = np.random.default_rng(0)
    noisy = cp.policies.from_callable(lambda o: rng.uniform(-1, 1, (len(o), 1)), name="noisy")
    fc = cp.forecast(trained["rnn"], noisy, data.obs[:2, 0], 8, 5)
    assert fc.obs[:, :, -1].std(1).min() > 0  # the policy's randomness is forecast


def test_nan_actions_later_in_the_forecast_are_caught(trained):
    class GoesBad:  # a bare Policy: no adapter checks its actions
        def reset(self, s0, task=None):
            return 0

        def act(self, t, obs):
            return t + 1, torch.full((len(obs), 1), float("nan") if t >= 2 else 0.0)

    with pytest.raises(cp.InputError, match="NaN or inf actions during the forecast"):
        cp.forecast(trained["mlp"], GoesBad(), np.zeros((2, 4)), 6, 2)


def test_a_model_that_goes_nan_is_named_not_the_policy_it_feeds(trained):
    """The model's step 2 makes NaN states, which the policy then turns into NaN actions:
    the error names the model, which went bad first."""
    model = trained["mlp"]
    step = model.step

    def bad_step(state, a, generator):
        state, s = step(state, a, generator)
        bad_step.t += 1
        return (state, s * float("nan")) if bad_step.t >= 2 else (state, s)

    bad_step.t = 0
    model.step = bad_step
    try:

        class Follows:  # a bare Policy: no adapter checks its actions
            def reset(self, s0, task=None):
                return 0

            def act(self, t, obs):
                return t + 1, obs[:, :1]

        with pytest.raises(cp.InputError, match="the mlp model's forecast became NaN or inf"):
            cp.forecast(model, Follows(), np.zeros((2, 4)), 6, 2)
        follows = cp.policies.from_callable(lambda o: np.asarray(o)[:, :1], name="follows")
        with pytest.raises(cp.InputError, match="'follows' was given NaN or inf states"):
            cp.forecast(model, follows, np.zeros((2, 4)), 6, 2)
    finally:
        del model.step


def test_a_model_driven_off_its_data_stays_finite_and_the_planner_still_acts(trained, task, data):
    import copy

    from competency.forecast import STATE_BOUND

    mlp = copy.deepcopy(trained["mlp"])
    with torch.no_grad():  # a model that runs away from its data
        for p in mlp.parameters():
            p.mul_(50.0)
    agent = task.make_agent("mpc", trained["rnn"], cp.policies.mpc.MPCConfig(4, 8))
    fc = cp.forecast(mlp, agent, data.obs[:3, 0], horizon=30, n_samples=2, seed=0)
    assert np.all(np.isfinite(fc.obs)) and np.all(np.isfinite(fc.actions))
    low = (mlp.norm.s_mean - STATE_BOUND * mlp.norm.s_std).numpy()
    high = (mlp.norm.s_mean + STATE_BOUND * mlp.norm.s_std).numpy()
    assert np.all((fc.obs[:, :, 1:] >= low - 1e-4) & (fc.obs[:, :, 1:] <= high + 1e-4))
    assert np.any(np.isclose(fc.obs, high) | np.isclose(fc.obs, low))  # it did run away
    assert np.all(np.abs(fc.actions) <= 1.0)


@pytest.mark.parametrize("kind", ["rvae", "rnn"])
def test_criteria_evaluated_during_the_forecast_match_those_on_its_trajectories(
    kind, trained, task, data
):
    s0, agent = data.obs[:3, 0], task.make_agent()
    full = cp.forecast(trained[kind], agent, s0, 30, 7, seed=3, chunk_size=5)
    items = [task.success, *task.outcomes]
    lean = cp.forecast(
        trained[kind], agent, s0, 30, 7, seed=3, chunk_size=5, evaluate=items, keep=2
    )
    assert lean.obs.shape == (3, 2, 31, 4) and lean.n_samples == 7 and not lean.complete
    np.testing.assert_array_equal(lean.obs, full.obs[:, :2])  # the first samples, as they were
    np.testing.assert_array_equal(cp.met(task.success, lean), cp.met(task.success, full))
    np.testing.assert_array_equal(
        cp.probability(lean, task.success), cp.probability(full, task.success)
    )
    for outcome in task.outcomes:
        np.testing.assert_array_equal(cp.values(outcome, lean), cp.values(outcome, full))
    assert str(cp.statements(lean, task.success)[0]) == str(cp.statements(full, task.success)[0])


def test_a_lean_forecast_names_what_it_did_not_evaluate(trained, task, data):
    s0, agent = data.obs[:2, 0], task.make_agent()
    lean = cp.forecast(trained["mlp"], agent, s0, 10, 4, evaluate=[task.success], keep=1)
    other = task.outcomes[0]
    with pytest.raises(cp.InputError, match=f"did not evaluate '{other.name}'.*evaluate="):
        cp.values(other, lean)
    with pytest.raises(cp.InputError, match=r"keep must lie in \[1, n_samples = 4\], got 5"):
        cp.forecast(trained["mlp"], agent, s0, 10, 4, keep=5)
    with pytest.raises(cp.InputError, match="evaluate takes Criterion and Outcome objects"):
        cp.forecast(trained["mlp"], agent, s0, 10, 4, evaluate=[lambda o, a: o[..., 0] > 0])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
@pytest.mark.parametrize("agent", ["mpc", "lqr"])
def test_a_forecast_step_on_a_gpu_waits_on_nothing(trained, task, data, agent):
    """Inside a forecast step (the policy's act, the planner's candidate rollout, the
    model's step) nothing synchronises the GPU with the host: CUDA's sync debug mode
    raises on any op that would. The checks of the whole trajectory come after the loop."""
    import copy

    from competency.policies.base import reset_policy

    device = torch.device("cuda")  # copies: the session's models stay on the CPU
    model = copy.deepcopy(trained["rvae"]).to(device)
    policy = task.make_agent(agent, copy.deepcopy(trained["rnn"]).to(device))
    if agent == "mpc":
        policy.config = cp.policies.mpc.MPCConfig(4, 16)
    s = torch.as_tensor(data.obs[:8, 0], device=device)
    generator = torch.Generator(device=device).manual_seed(0)
    carry = reset_policy(policy, s, {}, generator)
    state = model.init_state(s, generator)
    carry, a = policy.act(carry, s)  # the first step moves what it needs to the device
    state, s = model.step(state, a, generator)
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("error")
    try:
        for _ in range(3):
            carry, a = policy.act(carry, s)
            state, s = model.step(state, a, generator)
    finally:
        torch.cuda.set_sync_debug_mode("default")
    assert torch.isfinite(s).all()
