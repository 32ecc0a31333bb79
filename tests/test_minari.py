"""Minari datasets in and out: a tiny dataset made with Minari's own data collector, read
back as `Trajectories`, trained on from the command line, and refused in one line where it
is missing or of another env."""

import numpy as np
import pytest

import competency as cp
from competency.data.minari import collect_minari, is_minari, load_data, load_minari
from competency.errors import FileFormatError, InputError


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return tmp_path_factory.mktemp("minari")


def test_a_collected_dataset_reads_back_as_the_episodes_it_holds(root):
    env = cp.get_task("cartpole-stochastic").make_env()
    folder = collect_minari(env, "cartpole/tiny-v0", n_episodes=6, horizon=12, seed=0, root=root)
    assert is_minari(folder) and is_minari("minari:cartpole/tiny-v0")
    data = load_minari("minari:cartpole/tiny-v0", root=root)
    assert data.obs.shape == (6, 13, 4) and data.actions.shape == (6, 12, 1)
    assert (data.lengths == 12).all() and data.meta["env_id"] == "competency/CartPoleContinuous-v0"
    ours = cp.collect(env, 6, 12, seed=0)  # the same reset seeds: the same starts
    np.testing.assert_array_equal(data.obs[:, 0], ours.obs[:, 0])
    assert np.abs(data.actions).max() <= 1 and np.abs(data.actions).max() > 0.5
    longer = load_minari(folder, horizon=20)  # padded with the last state and zero actions
    assert longer.obs.shape == (6, 21, 4) and (longer.lengths == 12).all()
    np.testing.assert_array_equal(longer.obs[:, 13:], np.repeat(longer.obs[:, 12:13], 8, 1))
    assert (longer.actions[:, 12:] == 0).all()
    model = cp.make_model("mlp", data, seed=0)  # the metadata a model needs is there
    assert model.info.env_id == data.meta["env_id"] and model.info.state_dim == 4


def test_an_existing_missing_or_foreign_dataset_is_one_line(root):
    env = cp.get_task("cartpole-stochastic").make_env()
    collect_minari(env, "cartpole/once-v0", 2, 5, root=root)
    with pytest.raises(InputError, match="exists already"):
        collect_minari(env, "cartpole/once-v0", 2, 5, root=root)
    with pytest.raises(FileFormatError, match="no local Minari dataset"):
        load_minari("minari:nothing/here-v0", root=root)
    with pytest.raises(FileFormatError, match="not 'Pendulum-v1'"):
        load_data(root / "cartpole/once-v0", env_id="Pendulum-v1")
    (root / "cartpole/once-v0/data/main_data.hdf5").write_bytes(b"damaged")
    with pytest.raises(FileFormatError, match="cannot be read"):
        load_minari(root / "cartpole/once-v0")
