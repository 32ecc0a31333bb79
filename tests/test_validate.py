"""`competency validate`: open-loop errors, interval coverage and MMD on held-out data."""

from __future__ import annotations

import numpy as np
import pytest

import competency as cp
from competency.validate import Replay, _mmd2, validate, validation_lines


def test_the_true_physics_replays_held_out_episodes_without_error(true_model):
    task = cp.get_task("cartpole-deterministic")
    held = cp.collect(task.make_env(), 12, 20, seed=3)
    v = validate(true_model, held, n_samples=2)
    assert v.episodes == 12 and set(v.k_step) == {1, 10}  # 50 steps exceed the episodes
    assert max(v.k_step.values()) < 1e-4
    assert v.mmd < 0.05  # the same trajectories, up to float32 rounding


def test_a_trained_model_errs_more_further_out_and_its_table_says_so(trained, data, task):
    held = cp.collect(task.make_env(), 16, 20, seed=5)
    v = validate(trained["mlp"], held, name="held", n_samples=8)
    assert 0 < v.k_step[1] < v.k_step[10]
    assert 0 <= v.coverage[0.5] <= v.coverage[0.9] <= 1
    lines = validation_lines([v])
    assert lines[0].startswith("| data | episodes | 1-step error | 10-step error")
    assert lines[2].startswith("| held | 16 | ")


def test_replay_plays_the_recorded_actions_back(data):
    import torch

    acts = torch.as_tensor(data.actions[:3])
    carry = Replay(1).reset(torch.zeros(3, 4), {"actions": acts.reshape(3, -1)})
    for t in range(3):
        carry, a = Replay(1).act(carry, torch.zeros(3, 4))
        assert torch.equal(a, acts[:, t])


def test_mmd_is_near_zero_for_one_distribution_and_large_for_two():
    rng = np.random.default_rng(0)
    same = _mmd2(rng.normal(size=(200, 3)), rng.normal(size=(200, 3)))
    apart = _mmd2(rng.normal(size=(200, 3)), rng.normal(3, 1, size=(200, 3)))
    assert abs(same) < 0.02 < 0.5 < apart


def test_held_out_data_of_another_shape_is_refused(trained):
    pusher = cp.get_task("pusher-deterministic")
    other = cp.collect(pusher.make_env(), 2, 5, seed=0)
    with pytest.raises(cp.InputError, match="state/action dims 12/2, the model 4/1"):
        validate(trained["mlp"], other)
