"""Random-action collection and data files."""

import json
import zipfile

import gymnasium as gym
import numpy as np
import pytest

import competency as cp
from competency.data import FORMAT_VERSION


def test_collect_shapes_lengths_and_metadata(task):
    data = cp.collect(task.make_env(), n_episodes=5, horizon=30, seed=0, variant=task.name)
    assert data.obs.shape == (5, 31, 4) and data.actions.shape == (5, 30, 1)
    assert data.obs.dtype == np.float32
    np.testing.assert_array_equal(data.lengths, 30)
    assert np.all(np.abs(data.actions) <= 1) and data.actions.std() > 0.4  # uniform on [-1, 1]
    assert data.meta["env_id"] == "competency/CartPoleContinuous-v0"
    assert data.meta["variant"] == "cartpole-stochastic" and data.meta["seed"] == 0
    assert data.meta["env_config"]["action_noise"] == [0.0, 0.2]


def test_same_seed_same_data_other_seed_other_data(task):
    a = cp.collect(task.make_env(), 4, 20, seed=1)
    b = cp.collect(task.make_env(), 4, 20, seed=1)
    c = cp.collect(task.make_env(), 4, 20, seed=2)
    np.testing.assert_array_equal(a.obs, b.obs)
    np.testing.assert_array_equal(a.actions, b.actions)
    assert not np.allclose(a.obs, c.obs)


def test_any_gymnasium_env_with_box_spaces_and_early_ends_are_padded():
    data = cp.collect("MountainCarContinuous-v0", n_episodes=3, horizon=20, seed=0)
    assert data.obs.shape == (3, 21, 2) and data.meta["env_id"] == "MountainCarContinuous-v0"
    # our CartPole with termination on: random episodes fall early and are padded
    env = gym.make("competency/CartPoleContinuous-v0", terminate=True)
    data = cp.collect(env, n_episodes=8, horizon=150, seed=0)
    assert data.lengths.min() < 150
    for k in np.flatnonzero(data.lengths < 150):
        n = data.lengths[k]
        np.testing.assert_array_equal(
            data.obs[k, n:], np.repeat(data.obs[k, n : n + 1], 151 - n, 0)
        )
        assert np.all(data.actions[k, n:] == 0)


def test_discrete_env_is_refused():
    with pytest.raises(cp.InputError, match="Box"):
        cp.collect("CartPole-v1", n_episodes=2, horizon=5)


def test_save_load_roundtrip(tmp_path, data):
    path = cp.save_trajectories(data, tmp_path / "d.npz")
    back = cp.load_trajectories(path, env_id="competency/CartPoleContinuous-v0")
    np.testing.assert_array_equal(back.obs, data.obs)
    np.testing.assert_array_equal(back.lengths, data.lengths)
    assert back.meta["format_version"] == FORMAT_VERSION
    assert back.meta["variant"] == data.meta["variant"]


def test_load_refuses_another_env_version_and_corrupt_files(tmp_path, data):
    path = cp.save_trajectories(data, tmp_path / "d.npz")
    with pytest.raises(cp.FileFormatError, match="not 'Pendulum-v1'"):
        cp.load_trajectories(path, env_id="Pendulum-v1")
    with np.load(path) as z:
        arrays = dict(z)
    meta = json.loads(str(arrays["meta"]))
    meta["format_version"] = 99
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(tmp_path / "old.npz", **arrays)
    with pytest.raises(cp.FileFormatError, match="format version 99"):
        cp.load_trajectories(tmp_path / "old.npz")
    (tmp_path / "torn.npz").write_bytes(path.read_bytes()[:200])
    with pytest.raises(cp.FileFormatError, match="not a competency data file"):
        cp.load_trajectories(tmp_path / "torn.npz")
    with pytest.raises(cp.FileFormatError, match="does not exist"):
        cp.load_trajectories(tmp_path / "missing.npz")
    with pytest.raises(cp.FileFormatError, match="directory"):
        cp.load_trajectories(tmp_path)
    assert zipfile.is_zipfile(path)  # the original is untouched


def test_collect_rejects_bad_sizes(task):
    with pytest.raises(cp.InputError, match="n_episodes"):
        cp.collect(task.make_env(), n_episodes=0, horizon=5)
    with pytest.raises(cp.InputError, match="horizon"):
        cp.collect(task.make_env(), n_episodes=2, horizon=0)
