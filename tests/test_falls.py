"""Robots that fall (issue 33): data collected with the agent in the loop, mixtures with
random actions, and the suite's terminating MuJoCo rows."""

import dataclasses
import hashlib
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch

import competency as cp
from competency.dispersion import SCALES, SURE, fit_dispersion, scale_of, set_noise_scale
from competency.errors import InputError
from competency.models import load_model
from competency.tasks import get_task


def _digest(data):
    return hashlib.sha256(
        data.obs.tobytes() + data.actions.tobytes() + data.lengths.tobytes()
    ).hexdigest()


# the digests of competency 0.10.0's random-action collection, before `policy=` existed
RANDOM_DATA = {
    "cartpole-stochastic": "1f899696a3b6a624609da09e59e6e09fed8c6e720889a1c461b171497a1768d0",
    "pusher-stochastic": "ba3d3b02a1f5dbcbf9d6b37928af0440ff4bb858a1b7fbddc948a2f1276cbed2",
}


@pytest.mark.parametrize("variant", sorted(RANDOM_DATA))
def test_random_action_data_is_as_before_byte_for_byte(variant):
    task = get_task(variant)
    data = cp.collect(task.make_env(), 6, 12, 3, variant)
    assert _digest(data) == RANDOM_DATA[variant]
    assert data.meta["policy"] == "uniform-random" and "agent" not in data.meta


class Law:
    """A deterministic linear law on InvertedPendulum-v5 (that of the suite's invpend row)."""

    name = "law"

    def reset(self, s0, task=None):
        return None

    def act(self, carry, obs):
        gains = torch.tensor([1.9, 24.8, 0.64, 2.3], dtype=obs.dtype)
        return carry, (obs @ gains)[:, None]


ENV = "InvertedPendulum-v5"


def _law(obs):
    return np.clip(obs @ np.array([1.9, 24.8, 0.64, 2.3]), -3, 3)[..., None]


def test_agent_data_without_noise_takes_the_agents_actions():
    data = cp.collect(ENV, 8, 20, seed=1, policy=Law())
    real = np.arange(20)[None, :] < data.lengths[:, None]  # [E, T]
    expected = _law(data.obs[:, :-1].astype(np.float64))
    assert np.allclose(data.actions[real], expected[real], atol=1e-4)
    assert data.meta["agent"] == "law" and data.meta["noise"] == 0 and data.meta["mix"] == 0


def test_exploration_noise_is_its_std_of_half_the_action_range():
    data = cp.collect(ENV, 40, 20, seed=2, policy=Law(), noise=0.1)
    real = (np.arange(20)[None, :] < data.lengths[:, None]) & (np.abs(data.actions) < 2.9)[..., 0]
    gap = data.actions[..., 0] - _law(data.obs[:, :-1].astype(np.float64))[..., 0]
    assert 0.25 < gap[real].std() < 0.35  # 0.1 x half of [-3, 3]
    again = cp.collect(ENV, 40, 20, seed=2, policy=Law(), noise=0.1)
    assert _digest(again) == _digest(data)  # same seed, same data


def test_the_agent_covers_what_random_actions_do_not():
    """InvertedPendulum-v5 falls within a few random steps; the agent's episodes last."""
    random = cp.collect(ENV, 30, 40, seed=0)
    agent = cp.collect(ENV, 30, 40, seed=0, policy=Law(), noise=0.1)
    assert random.lengths.mean() < 15 and agent.lengths.mean() > 35


def test_a_mix_puts_random_episodes_first():
    data = cp.collect(ENV, 10, 20, seed=0, policy=Law(), mix=0.3)
    first = data.actions[:3, 0, 0]
    law = _law(data.obs[:, 0].astype(np.float64))[:, 0]
    assert not np.allclose(first, law[:3], atol=1e-3)  # random
    assert np.allclose(data.actions[3:, 0, 0], law[3:], atol=1e-4)  # the agent's
    assert data.meta["mix"] == 0.3 and len(data.lengths) == 10
    all_random = cp.collect(ENV, 10, 20, seed=0, policy=Law(), mix=1.0)
    assert np.all(np.abs(all_random.actions[:, 0, 0] - law) > 0)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"policy": Law(), "noise": -0.1},
        {"policy": Law(), "noise": float("nan")},
        {"policy": Law(), "mix": 1.5},
        {"noise": 0.1},
        {"policy": object()},
    ],
)
def test_bad_collection_settings_are_one_line_errors(kwargs):
    with pytest.raises(InputError) as e:
        cp.collect(ENV, 4, 5, **kwargs)
    assert "\n" not in str(e.value)


def _cli(*args, tmp_path):
    return subprocess.run(
        [sys.executable, "-m", "competency.cli", "collect", *args],
        capture_output=True, text=True, cwd=tmp_path, timeout=300,
    )  # fmt: skip


def test_cli_collects_with_an_agent_and_noise(tmp_path):
    out = tmp_path / "agent.npz"
    args = ["--variant", "cartpole-deterministic", "--preset", "tiny", "--agent", "lqr"]
    done = _cli(*args, "--noise", "0.2", "--out", str(out), tmp_path=tmp_path)
    assert done.returncode == 0, done.stderr
    data = cp.load_trajectories(out)
    assert data.meta["agent"] and data.meta["noise"] == 0.2 and data.n_episodes > 1
    horizon = get_task("cartpole-deterministic").horizon
    assert data.horizon == horizon  # the task's, not the preset's
    # train, as evaluate's training stage, trains on the episodes' first steps
    done = subprocess.run(
        [sys.executable, "-m", "competency.cli", "train", str(out), "--model", "mlp",
         "--preset", "tiny", "--out", str(tmp_path / "mlp.pt")],
        capture_output=True, text=True, cwd=tmp_path, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert f"trained mlp on each episode's first 20 of {horizon} steps for" in done.stdout
    for bad in (["--agent", "nobody"], ["--agent", "lqr", "--noise", "-1"], ["--noise", "0.1"]):
        done = _cli("--variant", "cartpole-deterministic", "--preset", "tiny", *bad,
                    "--out", str(tmp_path / "x.npz"), tmp_path=tmp_path)  # fmt: skip
        assert done.returncode != 0
        assert "Traceback" not in done.stderr and len(done.stderr.strip().splitlines()) == 1


@pytest.fixture(scope="module")
def suite(load_benchmark):
    return load_benchmark("models")


@pytest.mark.parametrize("env_id", ["Hopper-v5", "Walker2d-v5"])
def test_the_healthy_ranges_are_the_envs_own(suite, env_id):
    env = gym.make(env_id).unwrapped
    (low, high), angle = suite.HEALTHY[env_id]
    assert tuple(env._healthy_z_range) == (low, high)
    assert tuple(env._healthy_angle_range) == (-angle, angle)


@pytest.mark.parametrize("name", ["idpend", "hopper", "hopper-noise", "walker"])
def test_a_falling_rows_criterion_is_its_envs_own_end(suite, name):
    """A real run succeeds exactly where the env did not end its episode early."""
    row = suite.ROWS[name]
    real = cp.rollout(row.make_env, row.policy(), np.arange(40) + suite.INSTANCE_OFFSET, 40)
    ok = cp.met(row.success, real)
    assert np.array_equal(ok, real.lengths == 40)
    assert 0 < ok.mean() <= 1


@pytest.fixture(scope="module")
def short_episodes():
    """InvertedPendulum-v5 under random actions: episodes of 1 to a dozen steps, padded."""
    data = cp.collect(gym.make(ENV, reset_noise_scale=0.2), 64, 12, seed=0)
    assert (data.lengths == 1).any() and (data.lengths < 12).mean() > 0.8
    return data


@pytest.mark.parametrize("kind", ["rvae", "rnn", "mlp"])
@pytest.mark.parametrize("training", [False, True])
def test_a_loss_ignores_what_lies_past_an_episodes_end(short_episodes, kind, training):
    """Whatever the padding holds, the loss is the same: nothing past the end is trained on
    (before issue 33 the RVAE's q(c | odd steps) of a one-step episode read the padding)."""
    from competency.models.train import _to_batch

    data = short_episodes
    model = cp.make_model(kind, data, seed=0).train(training)
    batch = _to_batch(data, torch.device("cpu"))
    T = data.horizon
    rng = np.random.default_rng(0)
    obs, actions = data.obs.copy(), data.actions.copy()
    past_obs = np.arange(T + 1)[None, :] > data.lengths[:, None]  # [E, T+1]
    past_act = np.arange(T)[None, :] >= data.lengths[:, None]  # [E, T]
    obs[past_obs] = rng.normal(0, 1e6, obs[past_obs].shape)  # far off every real state
    actions[past_act] = rng.uniform(-3, 3, actions[past_act].shape)
    other = batch._replace(obs=torch.as_tensor(obs), actions=torch.as_tensor(actions))
    losses = [
        model.loss(b, 1.0, torch.Generator().manual_seed(0))[0].item() for b in [batch, other]
    ]
    assert losses[0] == pytest.approx(losses[1], rel=1e-5, abs=1e-6)


def test_the_rvae_keeps_no_episode_prior_from_padding(short_episodes):
    """A one-step episode's empty part has q(c) = N(0, I), and the prior keeps only parts
    that hold a step."""
    from competency.models.train import _to_batch

    model = cp.make_model("rvae", short_episodes, seed=0).eval()
    batch = _to_batch(short_episodes, torch.device("cpu"))
    x, xd, steps = model._inputs(batch)
    first, second = model._episode_posteriors(model._features(x, xd)[0], steps)
    one = steps == 1
    assert torch.all(second[0][one] == 0) and torch.all(second[1][one] == 0)
    assert not torch.all(first[0][one] == 0)


@pytest.mark.parametrize("name", ["idpend", "hopper", "walker"])
def test_a_forecast_that_stands_up_again_after_a_fall_still_fails(suite, name):
    """Real runs as forecasts, each that fell made to wander back to its healthy start
    after the fall: the criterion still fails them, and holding them where the env would
    end them (`ended`) gives back the real runs' own padding, state for state."""
    from competency.types import Forecast

    row = suite.ROWS[name]
    T = 40
    real = cp.rollout(row.make_env, row.policy(), np.arange(40) + suite.INSTANCE_OFFSET, T)
    fell = real.lengths < T
    assert 0 < fell.mean() < 1
    obs = real.obs.copy()
    past = np.arange(T + 1)[None, :] > real.lengths[:, None]  # [B, T+1] after the end
    obs[past] = np.repeat(real.obs[:, :1], T + 1, 1)[past]  # upright again
    wander = Forecast(obs[:, None], np.asarray(real.actions)[:, None], "real")
    assert np.array_equal(cp.met(row.success, wander)[:, 0], ~fell)
    held = suite.ended(wander, row.ends)
    assert np.array_equal(held.obs[:, 0], real.obs)
    assert np.array_equal(held.actions[:, 0], real.actions)


def _upright(obs, actions):
    """[...] the pole within InvertedPendulum-v5's own 0.2 rad at every step."""
    return np.abs(obs[..., 1]).max(-1) < 0.2


FALLING_TASK = cp.Task(
    name="invpend-law",
    env_id=ENV,
    env_kwargs={},
    horizon=20,
    dt=0.04,
    success=cp.Criterion("upright", _upright, "the pole stays up for 0.8 s"),
    outcomes=(),
    agents={"law": lambda task, planner, options: Law()},
)


def test_models_train_on_the_agents_episodes_where_random_ones_end_early(tmp_path, tiny):
    from competency.data import load_trajectories
    from competency.experiment import Given, prepare
    from competency.stages import Stages

    task = dataclasses.replace(FALLING_TASK, horizon=30)  # longer than the preset's episodes
    stages = Stages(tmp_path, log=lambda line: None)
    setup = prepare(task, tiny, stages, kinds=("mlp",))
    random = load_trajectories(tmp_path / "invpend-law" / "data.npz")
    agent = load_trajectories(tmp_path / "invpend-law" / "agent-data.npz")
    # random actions drop the pole within a few steps; the law holds it up for longer
    assert random.lengths.mean() < 0.5 * agent.lengths.mean()
    assert agent.meta["agent"] == "law" and agent.meta["noise"] == cp.data.AGENT_NOISE
    # random episodes are the preset's length, the agent's run to the task's horizon
    assert random.horizon == tiny.collect_horizon and agent.horizon == 30
    assert setup.data_file == "agent-data.npz"
    assert setup.data.startswith("the agent law's episodes with exploration noise 0.1")
    said = f"lasted {random.lengths.mean():.1f} of {tiny.collect_horizon} steps on average, "
    assert said + f"the agent's {agent.lengths.mean():.1f} of 30)" in setup.data
    # the models train on the agent's episodes' first 20 steps, as long as the random ones
    from competency.models.base import Normaliser

    norm = Normaliser(agent.state_dim, agent.action_dim)
    norm.fit(agent.head(tiny.collect_horizon))
    trained = load_model(tmp_path / "invpend-law" / "mlp.pt").state_dict()
    (key,) = [k for k in trained if k.endswith("s_mean")]
    assert torch.equal(trained[key], norm.s_mean)
    norm.fit(agent)  # not on all 30 steps of them
    assert not torch.allclose(trained[key], norm.s_mean)
    # the model trained on the agent's episodes, not on the random ones
    redo = Stages(tmp_path, log=lambda line: None)
    again = prepare(task, tiny, redo, kinds=("mlp",), given=Given(data="random"))
    assert again.data == "random actions" and "invpend-law/mlp.pt" in redo.ran
    assert again.data_file == "data.npz"
    assert again.model_keys["mlp"] != setup.model_keys["mlp"]


def test_the_paper_variants_keep_random_actions(tmp_path, tiny):
    from competency.experiment import Given, prepare
    from competency.stages import Stages

    setup = prepare(
        "cartpole-stochastic", tiny, Stages(tmp_path, log=lambda line: None), kinds=("mlp",)
    )
    assert setup.data == "random actions"
    assert not (tmp_path / "cartpole-stochastic" / "agent-data.npz").exists()
    with pytest.raises(cp.UnknownNameError, match="unknown training data 'expert'"):
        prepare("cartpole-stochastic", tiny, Stages(tmp_path), given=Given(data="expert"))


def test_reproduce_says_what_a_falling_tasks_models_trained_on(tmp_path, tiny):
    from competency.reproduce import reproduce

    said = []
    kinds = ("mlp",)
    reproduce(tiny, tmp_path, variants=[FALLING_TASK], log=said.append, kinds=kinds)
    lines = [line for line in said if "world models trained on" in line]
    assert len(lines) == 1 and "invpend-law: world models trained on the agent law's" in lines[0]
    assert (tmp_path / "invpend-law" / "agent-data.npz").exists()
    from competency.store import read_manifest

    assert read_manifest(tmp_path / "invpend-law").data == "agent-data.npz"


def test_random_episodes_end_early_only_beside_an_agent_that_lasts_longer():
    from competency.experiment import EARLY, ends_early

    horizon = np.full(10, 20)
    assert not ends_early(horizon, horizon, 20)  # no end (or a time limit that cuts both alike)
    assert ends_early(np.full(10, 5), horizon, 20)
    assert not ends_early(horizon, np.full(10, 5), 20)  # the agent ends first: it succeeds early
    assert ends_early(np.full(10, 20 * EARLY - 1), horizon, 20)
    assert not ends_early(np.full(10, 20 * EARLY), horizon, 20)
    # the agent's episodes run to the task's horizon; compared within the random ones' 20 steps
    assert not ends_early(horizon, np.full(10, 60), 20)
    assert ends_early(np.full(10, 20 * EARLY - 1), np.full(10, 60), 20)


def test_a_learning_agents_episodes_cover_the_task_and_a_planning_ones_do_not(tiny):
    from competency.experiment import _collection

    task = dataclasses.replace(FALLING_TASK, horizon=30)
    _, whole, _ = _collection(task, tiny, 0, policy=Law(), key="k", whole=True)
    _, short, _ = _collection(task, tiny, 0, policy=Law(), key="k")  # a planning agent's
    assert (whole["horizon"], whole["episodes"]) == (30, tiny.n_episodes)
    assert (short["horizon"], short["episodes"]) == (tiny.collect_horizon, tiny.n_episodes)


def test_an_episodes_first_steps_are_what_a_shorter_collection_records():
    long, short = cp.collect(ENV, 6, 30, seed=0), cp.collect(ENV, 6, 4, seed=0)
    head = long.head(4)
    assert np.array_equal(head.obs, short.obs) and np.array_equal(head.actions, short.actions)
    assert np.array_equal(head.lengths, short.lengths) and head.lengths.max() == 4
    assert long.head(30) is long and long.head(99) is long
    with pytest.raises(InputError, match="must be >= 1, got 0"):
        long.head(0)


def test_a_collection_stage_shipped_to_a_worker_keeps_its_envs_id(tmp_path, tiny):
    """A Ray task gets the stage's writer through cloudpickle, which drops a Gymnasium env's
    spec (its id, and a MuJoCo env's reset_noise_scale): the writer makes its env there."""
    cloudpickle = pytest.importorskip("cloudpickle")
    from competency.data import load_trajectories
    from competency.experiment import _collection

    name, _, write = _collection(FALLING_TASK, tiny, 0)
    assert cloudpickle.loads(cloudpickle.dumps(gym.make(ENV))).spec is None  # what it avoids
    cloudpickle.loads(cloudpickle.dumps(write))(tmp_path / "data.npz")
    data = load_trajectories(tmp_path / "data.npz", env_id=ENV)  # refused for another id
    assert name == "invpend-law/data.npz" and data.n_episodes == tiny.n_episodes


# ---------------------------------------------------------------------------------------
# The forecasts' noise fitted to how the data's episodes end (competency.dispersion)


@pytest.fixture(scope="module")
def falling():
    """InvertedPendulum-v5 under its linear law with exploration noise: episodes that end."""
    data = cp.collect(gym.make(ENV, reset_noise_scale=0.2), 40, 20, seed=0, policy=Law(), noise=1.0)
    assert (data.lengths < 20).mean() > 0.1
    return data


def _trained(kind, data, seed=0):
    model = cp.make_model(kind, data, seed=seed)
    cp.train(model, data, epochs=1, seed=seed, progress=False)
    return model


@pytest.mark.parametrize("kind", ["mlp", "rvae"])
def test_the_scale_multiplies_every_draw_of_a_step(falling, kind):
    """One step from the same states with the same stream: the draws' deviations from the
    deterministic step are the scale times those of the model as trained."""
    model = _trained(kind, falling)
    s0 = torch.as_tensor(falling.obs[:16, 0])
    a = torch.zeros(16, 1)

    def deviation():
        g = torch.Generator().manual_seed(3)
        state = model.init_state(s0, torch.Generator().manual_seed(4))
        mean = model.step(state, a, None)[1]
        return model.step(state, a, g)[1] - mean

    as_trained = deviation()
    set_noise_scale(model, 1.0)
    assert torch.equal(deviation(), as_trained)  # a scale of 1 changes no bit
    set_noise_scale(model, 0.5)
    if kind == "mlp":
        torch.testing.assert_close(deviation(), 0.5 * as_trained, rtol=1e-4, atol=1e-6)
    else:  # the step latent moves the decoder's mean too, but the draws shrink
        assert deviation().abs().mean() < 0.7 * as_trained.abs().mean()
    set_noise_scale(model, None)
    assert model.noise_scale is None and torch.equal(deviation(), as_trained)


def test_the_fit_keeps_the_scale_whose_forecasts_end_as_the_episodes_did(falling, tmp_path):
    model = _trained("mlp", falling)
    fit = fit_dispersion(model, falling, Law(), seed=0)
    assert fit.reason == "" and set(fit.gaps) == set(SCALES)
    best = min(fit.gaps, key=fit.gaps.get)
    # the smallest gap's scale, where resampled episodes say it beats the model as trained
    assert fit.scale == (best if fit.beats >= SURE else 1.0) and scale_of(model) == fit.scale
    assert 0 <= fit.beats <= 1
    assert all(0 <= g <= 1 for g in fit.gaps.values())
    # the same seed gives the same fit; the checkpoint keeps the scale
    again = _trained("mlp", falling)
    assert fit_dispersion(again, falling, Law(), seed=0) == fit
    model.save(tmp_path / "m.pt")
    loaded = load_model(tmp_path / "m.pt")
    assert float(loaded.noise_scale) == fit.scale
    s0 = falling.obs[:4, 0]
    a, b = (cp.forecast(m, Law(), s0, 10, 5, seed=1) for m in (model, loaded))
    assert np.array_equal(a.obs, b.obs)


def test_an_ensemble_gets_one_scale_in_every_member(falling):
    model = cp.make_model("mlp-x2", falling, seed=0)
    cp.train(model, falling, epochs=1, seed=0, progress=False)
    fit = fit_dispersion(model, falling, Law(), seed=0, scales=(0.5, 1.0))
    assert [float(m.noise_scale) for m in model.members] == [fit.scale] * 2


def test_data_that_never_end_leave_the_model_as_trained():
    data = cp.collect("Pendulum-v1", 8, 10, seed=0)
    model = _trained("mlp", data)
    fit = fit_dispersion(model, data)
    assert fit.reason == "no episode of the data ended before the horizon" and not fit.gaps
    assert model.noise_scale is None and np.isnan(fit.scale)
    rnn = _trained("rnn", data)
    assert fit_dispersion(rnn, data).reason == "the rnn model draws no noise"


def test_bad_fits_are_one_line_errors(falling):
    model = _trained("mlp", falling)
    with pytest.raises(InputError, match="collected by the agent 'law': give that policy"):
        fit_dispersion(model, falling)
    random = cp.collect(gym.make(ENV), 8, 10, seed=0)
    with pytest.raises(InputError, match="random actions, not an agent's: give no policy"):
        fit_dispersion(_trained("mlp", random), random, Law())
    with pytest.raises(InputError, match="finite, > 0 and hold 1"):
        fit_dispersion(model, falling, Law(), scales=(0.0, 1.0))
    with pytest.raises(InputError, match="samples and episodes must be >= 1"):
        fit_dispersion(model, falling, Law(), samples=0)
    with pytest.raises(InputError, match="samples and episodes must be >= 1"):
        fit_dispersion(model, falling, Law(), episodes=0)
    other = cp.collect("Pendulum-v1", 4, 5, seed=0)
    with pytest.raises(InputError, match="dims 3/1, the mlp model 4/1: not its training data"):
        fit_dispersion(model, other)


def test_random_action_data_are_fitted_under_random_actions():
    random = cp.collect(gym.make(ENV, reset_noise_scale=0.2), 24, 12, seed=0)
    model = _trained("mlp", random)
    fit = fit_dispersion(model, random, scales=(0.5, 1.0, 2.0))
    assert fit.reason == "" and len(fit.gaps) == 3 and scale_of(model) == fit.scale


def test_the_training_stage_fits_a_falling_tasks_models_and_not_the_papers(tmp_path, tiny):
    from competency.experiment import prepare
    from competency.stages import Stages

    stages = Stages(tmp_path, log=lambda line: None)
    # starts spread so wide that the law drops the pole from some (15% of the agent's episodes)
    wide = dataclasses.replace(
        FALLING_TASK, name="invpend-wide", env_kwargs={"reset_noise_scale": 0.3}
    )
    falls = prepare(wide, tiny, stages, kinds=("mlp", "rnn"))
    assert falls.data_file == "agent-data.npz"
    assert float(falls.models["mlp"].noise_scale) in SCALES
    assert falls.models["rnn"].noise_scale is None  # deterministic: nothing to scale
    paper = prepare("cartpole-stochastic", tiny, stages, kinds=("mlp",))
    assert paper.models["mlp"].noise_scale is None  # its episodes run to the horizon


def test_cli_train_fits_the_noise_of_random_data_that_end_and_says_why_not_of_an_agents(
    tmp_path, falling
):
    random = cp.collect(gym.make(ENV, reset_noise_scale=0.2), 24, 12, seed=0)
    for name, data in (("random", random), ("agent", falling)):
        cp.save_trajectories(data, tmp_path / f"{name}.npz")
        done = subprocess.run(
            [sys.executable, "-m", "competency.cli", "train", f"{name}.npz", "--model", "mlp",
             "--preset", "tiny", "--out", f"{name}.pt"],
            capture_output=True, text=True, cwd=tmp_path, timeout=300,
        )  # fmt: skip
        assert done.returncode == 0, done.stderr
        noise_scale = load_model(tmp_path / f"{name}.pt").noise_scale
        if name == "random":
            assert "forecasts' noise scale" in done.stdout and float(noise_scale) in SCALES
        else:
            assert "the agent 'law' that collected them is needed" in done.stdout
            assert noise_scale is None


def test_mixed_data_are_fitted_part_by_part_and_a_cap_forecasts_fewer_episodes(falling):
    mixed = cp.collect(
        gym.make(ENV, reset_noise_scale=0.2), 30, 20, 0, policy=Law(), noise=1.0, mix=0.5
    )
    model = _trained("mlp", mixed)
    fit = fit_dispersion(model, mixed, Law(), seed=0, scales=(0.5, 1.0))
    assert fit.reason == "" and len(fit.gaps) == 2
    # at most `episodes` of them are forecast: the same data, fewer episodes, other gaps
    capped = fit_dispersion(model, mixed, Law(), seed=0, scales=(0.5, 1.0), episodes=8)
    assert capped.gaps != fit.gaps
    # a cap above the data's size forecasts them all: the same fit
    assert fit_dispersion(model, mixed, Law(), seed=0, scales=(0.5, 1.0), episodes=30) == fit
