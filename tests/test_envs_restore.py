"""Restarting Gymnasium envs from simulator snapshots: same state, fresh hidden draws."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import competency as cp
from competency.envs import SIM_STATE, make_batched
from competency.evaluate import ground_truth, real_successes

ENVS = ["InvertedPendulum-v5", "Reacher-v5", "MountainCarContinuous-v0", "Pendulum-v1"]


class RandomStrength(gym.Wrapper):
    """Scales the action by a strength drawn per episode from the reset seed, never shown."""

    def reset(self, *, seed=None, options=None):
        self.strength = np.random.default_rng(seed).uniform(0.2, 1.0)
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        return self.env.step(self.strength * np.asarray(action))


class NoState(gym.Env):
    """An env with neither MuJoCo's set_state nor a state attribute."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,))
    action_space = gym.spaces.Box(-1.0, 1.0, (1,))

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._x = self.np_random.uniform(-1, 1, 2)
        return self._x.astype(np.float32), {}

    def step(self, action):
        return self._x.astype(np.float32), 0.0, False, False, {}


def _actions(env_id: str, K: int, T: int) -> np.ndarray:
    space = gym.make(env_id).action_space
    return np.random.default_rng(0).uniform(space.low, space.high, (T, K, *space.shape))


@pytest.mark.parametrize("env_id", ENVS)
def test_restoring_gives_the_same_observation_and_the_same_steps(env_id):
    K, T = 4, 5
    first = make_batched(env_id, K)
    s0 = first.reset(np.arange(K) + 10)
    snaps = first.task_params()[SIM_STATE]
    assert snaps.shape[0] == K and snaps.dtype == np.float64
    again = make_batched(env_id, K)
    restored = again.reset(np.arange(K) + 500, s0.astype(np.float64), {SIM_STATE: snaps})
    np.testing.assert_array_equal(restored, s0)
    np.testing.assert_array_equal(again.task_params()[SIM_STATE], snaps)
    for a in _actions(env_id, K, T):
        np.testing.assert_array_equal(again.step(a)[0], first.step(a)[0])


@pytest.mark.parametrize("env_id", ENVS)
def test_rollouts_carry_the_snapshots_back_to_reruns(env_id):
    A = gym.make(env_id).action_space.shape[0]
    policy = cp.policies.from_callable(lambda o: np.zeros((len(o), A)), name="zero")
    real = cp.rollout(env_id, policy, seeds=[3, 4], horizon=6)
    assert real.params[SIM_STATE].dtype == np.float64
    rerun = cp.rollout(
        env_id, policy, seeds=[90, 91], horizon=6, states=real.obs[:, 0], params=real.params
    )
    np.testing.assert_array_equal(rerun.obs, real.obs)  # a deterministic env: the same episode


def test_a_criterion_of_obs_and_actions_never_sees_the_snapshot():
    """User criteria ``fn(obs, actions)``, policies and forecasts work on runs that carry
    the env's snapshots; the ground truth re-runs start from the instances' states."""
    policy = cp.policies.from_callable(lambda o: -np.clip(3 * o[:, 2:3], -2, 2))
    real = cp.rollout("Pendulum-v1", policy, seeds=range(6), horizon=20)

    def upright(obs, actions):
        return obs[..., -1, 0] > 0.0

    o = cp.met(upright, real)
    s0, seeds = real.obs[:, 0], np.arange(6)
    k = real_successes("Pendulum-v1", policy, upright, s0, seeds, 3, 20, params=real.params)
    np.testing.assert_array_equal(k, 3 * o)  # a deterministic env repeats every instance
    data = cp.collect("Pendulum-v1", 8, 10, seed=0)
    model = cp.make_model("mlp", data)
    fc = cp.forecast(model, policy, real.obs[:, 0], 5, 2, params=real.params)
    assert cp.probability(fc, upright).shape == (6,)


def test_the_library_ground_truth_runs_on_a_plain_gymnasium_env():
    left = cp.Criterion("left", lambda o, a: o[..., -1, 1] > 0, "the pendulum ends on the left")
    task = cp.Task("pendulum", "Pendulum-v1", {}, 30, 0.05, left, ())
    ev = ground_truth(task, NoisyPendulum(), n_instances=8, n_real=4)
    assert ev.true_successes.shape == (8,) and 0 < ev.true_p.mean() < 1
    assert 0 < ev.oracle <= 0.25  # the policy's own noise leaves some starts uncertain
    assert ev.params[SIM_STATE].shape == (8, 2)


class NoisyPendulum:
    """A damping law on Pendulum with Gaussian action noise from the generator it is given."""

    def reset(self, s0, task=None, generator=None):
        assert not task  # the env's snapshot never reaches a policy
        return generator

    def act(self, generator, obs):
        a = -0.5 * obs[:, 2:3]
        return generator, a + 2 * torch.randn(a.shape, generator=generator, dtype=a.dtype)


def test_reruns_draw_the_hidden_factor_afresh():
    def factory():
        return RandomStrength(gym.make("MountainCarContinuous-v0"))

    policy = cp.policies.from_callable(lambda o: np.ones((len(o), 1)))
    real = cp.rollout(factory, policy, seeds=[7], horizon=40)
    reruns = cp.rollout(
        factory,
        policy,
        seeds=[100, 101, 102],
        horizon=40,
        states=np.repeat(real.obs[:, 0], 3, 0),
        params={k: np.repeat(v, 3, 0) for k, v in real.params.items()},
    )
    np.testing.assert_array_equal(reruns.obs[:, 0], np.repeat(real.obs[:, 0], 3, 0))
    final = reruns.obs[:, -1, 0]
    assert len(np.unique(final)) == 3 and not np.isin(real.obs[0, -1, 0], final)
    batch = make_batched(factory, 3)
    batch.reset(np.array([100, 101, 102]), reruns.obs[:, 0], reruns.params)
    strengths = [e.strength for e in batch.envs]
    assert len(set(strengths)) == 3


def test_states_alone_restore_where_the_observation_is_the_simulator_state():
    batch = make_batched("InvertedPendulum-v5", 2)
    s = np.array([[0.1, -0.05, 0.2, 0.3], [0.0, 0.02, -0.1, 0.0]])
    np.testing.assert_allclose(batch.reset(np.array([1, 2]), s), s, rtol=1e-6)


@pytest.mark.parametrize(
    ("env", "states", "params", "match"),
    [
        (NoState, np.zeros((2, 2)), None, "NoState cannot be restarted from a given state"),
        ("Reacher-v5", np.zeros((2, 10)), None, "Reacher-v5 cannot restart from an observation"),
        ("Pendulum-v1", np.zeros((2, 3)), {SIM_STATE: np.ones((2, 2))}, "did not restart"),
        ("Pendulum-v1", None, {"target": np.ones((2, 2))}, "no task parameters besides"),
    ],
)
def test_a_state_that_cannot_be_restored_is_a_one_line_error(env, states, params, match):
    batch = make_batched(env, 2)
    with pytest.raises(cp.InputError, match=match) as err:
        batch.reset(np.array([0, 1]), states, params)
    assert "\n" not in str(err.value)
