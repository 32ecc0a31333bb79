"""CartPole with a continuous force: Gymnasium's physics, the batched twin, check_env."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import competency as cp
from competency.envs.cartpole import CartPoleBatch, CartPoleContinuousEnv, CartPoleParams


@pytest.mark.parametrize("action,force", [(1, 1.0), (0, -1.0)])
def test_step_equals_gymnasium_cartpole(action, force):
    ours = gym.make("competency/CartPoleContinuous-v0").unwrapped
    theirs = gym.make("CartPole-v1").unwrapped
    rng = np.random.default_rng(0)
    for _ in range(20):
        state = rng.uniform(-0.2, 0.2, 4)
        ours.reset(seed=0, options={"state": state})
        theirs.reset(seed=0)
        theirs.state = state.copy()
        o1, *_ = ours.step(np.array([force], np.float32))
        o2, *_ = theirs.step(action)
        np.testing.assert_allclose(o1, o2, rtol=0, atol=1e-6)
        np.testing.assert_allclose(ours.state, theirs.state, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("variant", ["cartpole-deterministic", "cartpole-stochastic"])
def test_check_env_passes(variant):
    check_env(cp.get_task(variant).make_env().unwrapped, skip_render_check=True)


def test_batched_twin_equals_scalar_env_for_the_same_seeds():
    params = CartPoleParams()
    scalar = CartPoleContinuousEnv(params, action_noise=(0.0, 0.2), terminate=False)
    seeds = np.array([3, 11, 42, 7])
    batch = CartPoleBatch(len(seeds), params, (0.0, 0.2), terminate=False)
    obs_b = batch.reset(seeds)
    rng = np.random.default_rng(1)
    actions = rng.uniform(-1, 1, (300, len(seeds), 1)).astype(np.float32)  # > one noise block
    traj_b = [obs_b]
    for a in actions:
        traj_b.append(batch.step(a)[0])
    traj_b = np.stack(traj_b, 1)
    for k, seed in enumerate(seeds):
        obs, _ = scalar.reset(seed=int(seed))
        traj = [obs]
        for a in actions[:, k]:
            traj.append(scalar.step(a)[0])
        np.testing.assert_array_equal(np.stack(traj), traj_b[k])


def test_noise_is_hidden_and_per_episode():
    env = CartPoleContinuousEnv(action_noise=(0.0, 0.2))
    levels = []
    for s in range(200):
        obs, info = env.reset(seed=s)
        assert obs.shape == (4,) and info == {}
        levels.append(env._episode.noise_frac)
    levels = np.array(levels)
    assert 0.0 <= levels.min() < 0.02 and 0.18 < levels.max() <= 0.2
    assert env.observation_space.shape == (4,)


def test_noise_changes_the_trajectory_and_the_seed_fixes_it():
    def run(noise, seed):
        env = CartPoleContinuousEnv(action_noise=noise, terminate=False)
        env.reset(seed=seed, options={"state": [0, 0, 0.05, 0]})
        return np.stack([env.step(np.array([0.3], np.float32))[0] for _ in range(50)])

    assert not np.allclose(run(0.1, 0), run(0.0, 0))
    np.testing.assert_array_equal(run(0.1, 5), run(0.1, 5))
    assert not np.allclose(run(0.1, 5), run(0.1, 6))


def test_terminates_at_the_thresholds_unless_told_not_to():
    p = CartPoleParams()
    for terminate in (True, False):
        env = CartPoleContinuousEnv(terminate=terminate)
        env.reset(seed=0, options={"state": [0, 0, p.theta_threshold - 1e-3, 2.0]})
        _, reward, terminated, _, _ = env.step(np.array([0.0], np.float32))
        assert terminated is terminate and reward == 0.0


@pytest.mark.parametrize("noise", [-0.1, (0.3, 0.1), float("nan")])
def test_bad_noise_is_refused(noise):
    with pytest.raises(cp.InputError, match="action_noise"):
        CartPoleContinuousEnv(action_noise=noise)


def test_bad_reset_state_is_refused():
    env = CartPoleContinuousEnv()
    with pytest.raises(cp.InputError, match="4 finite numbers"):
        env.reset(options={"state": [0.0, np.nan, 0, 0]})
    with pytest.raises(cp.InputError, match="4 finite numbers"):
        env.reset(options={"state": [0.0, 0.0]})
