"""`competency validate`: open-loop errors, interval coverage and MMD on held-out data."""

from __future__ import annotations

import numpy as np
import pytest

import competency as cp
from competency.models.base import ModelInfo, WorldModel
from competency.validate import Replay, _mmd2, skill_warnings, validate, validation_lines


class Frozen(WorldModel):
    """A model that knows nothing: every state stays where it started (persistence)."""

    kind = "frozen"
    stochastic = False

    def __init__(self):
        super().__init__(ModelInfo("competency/CartPoleContinuous-v0", 4, 1, (-1.0,), (1.0,)), None)

    def init_state(self, s0):
        return s0

    def step(self, state, a, generator=None):
        return state, state


def test_the_true_physics_replays_held_out_episodes_without_error(true_model):
    task = cp.get_task("cartpole-deterministic")
    held = cp.collect(task.make_env(), 12, 20, seed=3)
    v = validate(true_model, held, n_samples=2)
    assert v.episodes == 12 and set(v.k_step) == {1, 10}  # 50 steps exceed the episodes
    assert max(v.k_step.values()) < 1e-4
    assert v.mmd < 0.05  # the same trajectories, up to float32 rounding
    assert min(v.skill.values()) > 0.999 and np.nanmin(v.dim_skill[10]) > 0.999
    assert skill_warnings([v]) == []


def test_a_model_that_knows_only_persistence_has_no_skill_and_is_named_for_it():
    task = cp.get_task("cartpole-deterministic")
    held = cp.collect(task.make_env(), 12, 20, seed=3)
    v = validate(Frozen(), held, name="held", n_samples=2)
    assert v.skill == {1: 0.0, 10: 0.0}
    assert np.array_equal(v.dim_skill[10], np.zeros(4))
    (line,) = skill_warnings([v])
    assert line.startswith("held: no skill at 10 steps in state dims 0 (+0.00), 1 (+0.00), 2")


def test_a_trained_model_errs_more_further_out_and_its_table_says_so(trained, data, task):
    held = cp.collect(task.make_env(), 16, 20, seed=5)
    v = validate(trained["mlp"], held, name="held", n_samples=8)
    assert 0 < v.k_step[1] < v.k_step[10]
    assert all(-10 < x < 1 for x in v.skill.values())  # imperfect, a tiny model no better
    assert 0 <= v.coverage[0.5] <= v.coverage[0.9] <= 1
    lines = validation_lines([v])
    assert lines[0].startswith("| data | episodes | 1-step error | 10-step error")
    assert lines[2].startswith("| held | 16 | ")
    assert lines[0].endswith("| MMD^2 | skill vs persistence (1/10 steps) |")
    assert lines[2].endswith(f" | {v.skill[1]:.2f} / {v.skill[10]:.2f} |")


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


def test_real_runs_of_the_agent_save_and_validate_as_the_rollouts_set(true_model, tmp_path):
    task = cp.get_task("cartpole-deterministic")
    real = cp.rollout(task.make_env(), task.make_agent(), seeds=range(4), horizon=30)
    assert real.meta["env_id"] == true_model.info.env_id and real.meta["policy"] == "lqr"
    path = cp.save_trajectories(real, tmp_path / "real.npz")
    loaded = cp.load_trajectories(path, env_id=true_model.info.env_id)
    v = validate(true_model, loaded, name="real", n_samples=2)
    assert v.episodes == 4 and v.k_step[10] < 1e-4


def test_data_where_nothing_moves_have_no_skill_score_and_no_warning():
    task = cp.get_task("cartpole-deterministic")
    held = cp.collect(task.make_env(), 4, 10, seed=3)
    still = cp.Trajectories(
        np.repeat(held.obs[:, :1], 11, 1), held.actions, held.lengths, held.meta, held.params
    )
    v = validate(Frozen(), still, name="still", n_samples=2)
    assert np.isnan(v.skill[1]) and np.isnan(v.dim_skill[10]).all()
    assert skill_warnings([v]) == []
