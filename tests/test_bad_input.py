"""The bad-input matrix of the public API: every case raises a specific exception whose
message names the problem (the CLI's twin cases are in test_cli.py)."""

import numpy as np
import pytest
import torch

import competency as cp
from competency.evaluate import ground_truth
from competency.policies.mpc import MPCConfig, MPCPolicy


def _pickle(path):
    torch.save({"x": torch.zeros(2)}, path)


@pytest.fixture(scope="module")
def files(tmp_path_factory, data, trained):
    d = tmp_path_factory.mktemp("bad")
    cp.save_trajectories(data, d / "data.npz")
    trained["rnn"].save(d / "rnn.pt")
    (d / "empty.npz").write_bytes(b"")
    (d / "torn.npz").write_bytes((d / "data.npz").read_bytes()[:300])
    (d / "noise.pt").write_bytes(np.random.default_rng(0).bytes(500))
    _pickle(d / "pickle.pt")
    (d / "a_file").write_text("x")
    return d


def _forecast(trained, task, s0=None, horizon=5, n=2, policy=None):
    s0 = np.zeros((2, 4)) if s0 is None else s0
    return cp.forecast(trained["rnn"], policy or task.make_agent(), s0, horizon, n)


CASES = {
    "unknown env": (
        cp.UnknownNameError,
        "unknown Gymnasium env",
        lambda f, t, task: cp.collect("NoSuchEnv-v9", 2, 5),
    ),
    "unknown variant": (
        cp.UnknownNameError,
        "unknown variant 'cartpole-windy'",
        lambda f, t, task: cp.get_task("cartpole-windy"),
    ),
    "unknown model": (
        cp.UnknownNameError,
        "unknown model 'gan'",
        lambda f, t, task: cp.make_model("gan", cp.load_trajectories(f / "data.npz")),
    ),
    "unknown agent": (
        cp.UnknownNameError,
        "unknown agent for cartpole-stochastic 'ppo'",
        lambda f, t, task: task.make_agent("ppo"),
    ),
    "unknown model setting": (
        cp.InputError,
        "no setting 'depth'",
        lambda f, t, task: cp.make_model("rvae", cp.load_trajectories(f / "data.npz"), depth=3),
    ),
    "state dims": (
        cp.InputError,
        r"shape \[K, 4\], got \[2, 3\]",
        lambda f, t, task: _forecast(t, task, np.zeros((2, 3))),
    ),
    "state rank": (
        cp.InputError,
        r"shape \[K, 4\], got \[4\]",
        lambda f, t, task: _forecast(t, task, np.zeros(4)),
    ),
    "NaN state": (
        cp.InputError,
        "NaN",
        lambda f, t, task: _forecast(t, task, np.array([[0, np.nan, 0, 0.0]])),
    ),
    "inf state": (
        cp.InputError,
        "NaN or inf",
        lambda f, t, task: _forecast(t, task, np.array([[0, 0, -np.inf, 0.0]])),
    ),
    "action dims": (
        cp.InputError,
        "gives 2 action dims, the model expects 1",
        lambda f, t, task: _forecast(
            t, task, policy=cp.policies.from_callable(lambda o: np.zeros((len(o), 2)))
        ),
    ),
    "NaN action": (
        cp.InputError,
        "NaN or inf actions",
        lambda f, t, task: _forecast(
            t, task, policy=cp.policies.from_callable(lambda o: np.full((len(o), 1), np.nan))
        ),
    ),
    "zero horizon": (
        cp.InputError,
        "horizon must be >= 1",
        lambda f, t, task: _forecast(t, task, horizon=0),
    ),
    "negative horizon": (
        cp.InputError,
        "horizon must be >= 1",
        lambda f, t, task: _forecast(t, task, horizon=-5),
    ),
    "zero samples": (
        cp.InputError,
        "n_samples must be >= 1",
        lambda f, t, task: _forecast(t, task, n=0),
    ),
    "negative samples": (
        cp.InputError,
        "n_samples must be >= 1",
        lambda f, t, task: _forecast(t, task, n=-1),
    ),
    "zero episodes": (
        cp.InputError,
        "n_episodes must be >= 1",
        lambda f, t, task: cp.collect(task.make_env(), 0, 5),
    ),
    "zero collect horizon": (
        cp.InputError,
        "horizon must be >= 1",
        lambda f, t, task: cp.collect(task.make_env(), 2, 0),
    ),
    "zero instances": (
        cp.InputError,
        "n_instances must be >= 1",
        lambda f, t, task: ground_truth(task, task.make_agent(), 0, 4),
    ),
    "zero epochs": (
        cp.InputError,
        "epochs must be >= 1",
        lambda f, t, task: cp.train(t["rnn"], cp.load_trajectories(f / "data.npz"), epochs=0),
    ),
    "empty data file": (
        cp.FileFormatError,
        "not a competency data file",
        lambda f, t, task: cp.load_trajectories(f / "empty.npz"),
    ),
    "truncated data file": (
        cp.FileFormatError,
        "not a competency data file",
        lambda f, t, task: cp.load_trajectories(f / "torn.npz"),
    ),
    "data of another env": (
        cp.FileFormatError,
        "not 'Pendulum-v1'",
        lambda f, t, task: cp.load_trajectories(f / "data.npz", env_id="Pendulum-v1"),
    ),
    "missing data file": (
        cp.FileFormatError,
        "does not exist",
        lambda f, t, task: cp.load_trajectories(f / "nope.npz"),
    ),
    "directory for a data file": (
        cp.FileFormatError,
        "is a directory",
        lambda f, t, task: cp.load_trajectories(f),
    ),
    "directory for an output": (
        cp.InputError,
        "is a directory",
        lambda f, t, task: cp.save_trajectories(cp.load_trajectories(f / "data.npz"), f),
    ),
    "unwritable output folder": (
        cp.InputError,
        "cannot write to",
        lambda f, t, task: cp.save_trajectories(
            cp.load_trajectories(f / "data.npz"), f / "a_file" / "d.npz"
        ),
    ),
    "missing checkpoint": (
        cp.FileFormatError,
        "does not exist",
        lambda f, t, task: cp.load_model(f / "nope.pt"),
    ),
    "corrupt checkpoint": (
        cp.FileFormatError,
        "not a competency checkpoint",
        lambda f, t, task: cp.load_model(f / "noise.pt"),
    ),
    "pickled checkpoint": (
        cp.FileFormatError,
        "not a competency checkpoint",
        lambda f, t, task: cp.load_model(f / "pickle.pt"),
    ),
    "checkpoint of another env": (
        cp.FileFormatError,
        "not 'Pendulum-v1'",
        lambda f, t, task: cp.load_model(f / "rnn.pt", env_id="Pendulum-v1"),
    ),
    "data file as checkpoint": (
        cp.FileFormatError,
        "not a competency checkpoint",
        lambda f, t, task: cp.load_model(f / "data.npz"),
    ),
    "criterion shape": (
        cp.InputError,
        r"returned shape \[2\], expected",
        lambda f, t, task: cp.probability(_forecast(t, task), lambda o, a: o[:, 0, -1, 0] > 0),
    ),
    "criterion type": (
        cp.InputError,
        "must return booleans",
        lambda f, t, task: cp.probability(_forecast(t, task), lambda o, a: o[..., -1, 0] + 0.5),
    ),
    "brier lengths": (
        cp.InputError,
        "same length",
        lambda f, t, task: cp.brier_score(np.zeros(3), np.zeros(2)),
    ),
    "brier range": (
        cp.InputError,
        r"lie in \[0, 1\]",
        lambda f, t, task: cp.brier_score(np.array([2.0]), np.array([1])),
    ),
    "planner candidates": (
        cp.InputError,
        "candidates M must be >= 1",
        lambda f, t, task: MPCConfig(candidates=0),
    ),
    "planner horizon": (
        cp.InputError,
        "horizon must be >= 1",
        lambda f, t, task: MPCConfig(horizon=0),
    ),
    "planner beta": (
        cp.InputError,
        r"beta must lie in \(0, 1\]",
        lambda f, t, task: MPCConfig(beta=1.2),
    ),
    "planner reward shape": (
        cp.InputError,
        "per-step rewards",
        lambda f, t, task: _forecast(
            t,
            task,
            policy=MPCPolicy(
                t["rnn"], lambda s, a: s[..., 0, 0], MPCConfig(horizon=2, candidates=4)
            ),
        ),
    ),
    "planner missing": (
        cp.InputError,
        "needs a planning model",
        lambda f, t, task: task.make_agent("mpc"),
    ),
    "noise below zero": (
        cp.InputError,
        "action_noise",
        lambda f, t, task: cp.envs.CartPoleContinuousEnv(action_noise=-0.1),
    ),
    "rollout states shape": (
        cp.InputError,
        "starting states must be finite",
        lambda f, t, task: cp.rollout(
            task.make_env(), task.make_agent(), range(2), 5, states=np.zeros((3, 4))
        ),
    ),
    "discrete env": (cp.InputError, "Box", lambda f, t, task: cp.collect("CartPole-v1", 2, 5)),
    "NaN in training data": (
        cp.InputError,
        "NaN or inf",
        lambda f, t, task: cp.make_model(
            "rnn",
            cp.Trajectories(
                np.full((2, 3, 4), np.nan, np.float32),
                np.zeros((2, 2, 1), np.float32),
                np.full(2, 2),
            ),
        ),
    ),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_input_raises_a_named_error(case, files, trained, task):
    error, message, call = CASES[case]
    with pytest.raises(error, match=message) as info:
        call(files, trained, task)
    assert isinstance(info.value, cp.CompetencyError)
    assert "\n" not in str(info.value)


def test_the_matrix_is_wide():
    assert len(CASES) >= 30


def test_a_write_that_dies_midway_leaves_the_old_file(files, data, monkeypatch):
    path = files / "keep.npz"
    cp.save_trajectories(data, path)
    before = path.read_bytes()

    def dies(f, *args, **kwargs):  # the first array, half written
        f.write(b"partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(np.lib.format, "write_array", dies)
    with pytest.raises(KeyboardInterrupt):
        cp.save_trajectories(data, path)
    assert path.read_bytes() == before
    assert not [p for p in files.iterdir() if p.name.startswith(".keep.npz")]


def test_written_files_get_the_usual_permissions_not_the_temporary_files(files, data):
    import os

    mask = os.umask(0o022)
    try:
        path = cp.save_trajectories(data, files / "shared.npz")
    finally:
        os.umask(mask)
    assert path.stat().st_mode & 0o777 == 0o644  # readable by others, as open() would make


@pytest.mark.parametrize(
    "call,message",
    [
        (
            lambda: cp.brier_score(np.array([0.5, 0.5]), np.array([0.6, 1.0])),
            "outcomes must be 0/1",
        ),
        (lambda: cp.oracle_brier(np.array([5]), 4), r"successes must lie in \[0, 4\]"),
        (lambda: cp.statement(5, 3, "x"), "0 <= k <= n"),
        (lambda: cp.rollout("Pendulum-v1", None, seeds=[-1], horizon=3), "reset seed"),
        (lambda: cp.rollout("Pendulum-v1", None, seeds=[], horizon=3), "reset seed"),
        (lambda: cp.models.TrainConfig(batch_size=0), "bad training settings"),
        (lambda: cp.models.TrainConfig(lr=float("nan")), "bad training settings"),
        (lambda: cp.models.TrainConfig(weight_decay=-1e-4), "bad training settings"),
        (lambda: cp.models.TrainConfig(lr_final=-0.1), r"lr_final must lie in \[0, 1\]"),
        (lambda: cp.models.TrainConfig(lr_final=float("nan")), "lr_final must lie in"),
        (lambda: cp.collect("MountainCarContinuous-v0", 2, 5, seed=-1), r"seed must lie in"),
        (
            lambda: cp.rollout(
                "MountainCarContinuous-v0",
                cp.policies.from_callable(lambda o: np.zeros((len(o), 3))),
                seeds=range(2),
                horizon=3,
            ),
            "actions of shape",
        ),
    ],
)
def test_more_bad_input(call, message):
    with pytest.raises(cp.InputError, match=message):
        call()
