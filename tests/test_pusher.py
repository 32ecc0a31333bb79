"""Pusher on MuJoCo: the env's physics, observation, batched twin, task and outcomes."""

import json
from dataclasses import replace

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import competency as cp
from competency.envs.pusher import PusherEnv

VARIANTS = {
    "deterministic": {},
    "stochastic": {"action_noise": (0.0, 0.2)},
    "partially-observable": {"strength": (0.5, 1.0)},
}


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_check_env_passes(variant):
    check_env(PusherEnv(**VARIANTS[variant]), skip_render_check=True)


def test_registered_with_gymnasium():
    env = gym.make("competency/Pusher-v0")
    assert env.spec.max_episode_steps == 150 and env.observation_space.shape == (12,)
    assert env.unwrapped.params.dt * 150 == pytest.approx(15.0)


def test_the_mjcf_geometry_comes_from_the_params():
    import mujoco

    from competency.envs.pusher import PusherParams, observe

    for p in (PusherParams(), PusherParams(link=0.12, tip=0.14, arm_radius=0.015)):
        m = mujoco.MjModel.from_xml_string(p.xml())
        d = mujoco.MjData(m)
        d.qpos[:2] = (0.7, -1.2)
        mujoco.mj_forward(m, d)
        fk = observe(d.qpos[None, :4], d.qvel[None, :4], p)[0, :2]
        np.testing.assert_allclose(d.xpos[m.body("fingertip").id, :2], fk, atol=1e-9)
        for geom in ("link0", "link1", "fingertip"):
            assert m.geom(geom).size[0] == pytest.approx(p.arm_radius)


def test_observation_is_the_papers_twelve_numbers_from_mujoco():
    env = PusherEnv()
    rng = np.random.default_rng(0)
    env.reset(seed=3)
    for _ in range(40):
        obs, *_ = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
    d, m = env.data, env.model
    tip = d.xpos[m.body("fingertip").id, :2]
    ball = d.xpos[m.body("ball").id, :2]
    q0, q1 = d.qpos[m.joint("joint0").qposadr[0]], d.qpos[m.joint("joint1").qposadr[0]]
    v = d.qvel
    expected = [
        *tip,
        np.cos(q0),
        np.sin(q0),
        v[0],
        np.cos(q1),
        np.sin(q1),
        v[1],
        *ball,
        v[m.joint("ball_x").dofadr[0]],
        v[m.joint("ball_y").dofadr[0]],
    ]
    np.testing.assert_allclose(obs, np.array(expected, np.float32), atol=1e-6)
    # the fingertip is 0.1 + 0.11 m of arm from the shoulder
    fk = [0.1 * np.cos(q0) + 0.11 * np.cos(q0 + q1), 0.1 * np.sin(q0) + 0.11 * np.sin(q0 + q1)]
    np.testing.assert_allclose(obs[:2], fk, atol=1e-6)


def test_the_arm_pushes_the_ball_which_rolls_stops_and_stays_in_the_arena():
    env = PusherEnv()
    p = env.params
    rng = np.random.default_rng(0)
    moved, worst = 0, 0.0
    for ep in range(10):
        obs, _ = env.reset(seed=ep)
        start = obs[8:10].copy()
        for _ in range(100):
            obs, *_ = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
            worst = max(worst, float(np.abs(obs[8:10]).max()))
        moved += np.linalg.norm(obs[8:10] - start) > 0.02
        for _ in range(50):  # let go: friction stops the ball
            obs, *_ = env.step(np.zeros(2, np.float32))
        assert np.hypot(*obs[10:12]) < 1e-3
        assert np.abs(obs[8:10]).max() <= p.reach + 1e-3  # back inside once at rest
    assert moved >= 8
    assert worst < p.arena + 0.2  # the limits are soft: a hard hit sinks in, never through


def test_target_is_a_hidden_task_parameter_that_nothing_collides_with():
    env = PusherEnv()
    _, info = env.reset(seed=1)
    r = np.hypot(*info["target"])
    assert env.params.target_region[0] <= r <= env.params.target_region[1]
    site = env.model.site("target").id
    np.testing.assert_allclose(env.model.site_pos[site, :2], info["target"])
    assert (
        env.model.nsite == 1
        and mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_GEOM, "target") == -1
    )


def test_a_seed_fixes_the_hidden_draws_and_the_episode():
    def run(seed):
        env = PusherEnv(action_noise=(0.0, 0.2), strength=(0.5, 1.0))
        env.reset(seed=seed)
        traj = [env.step(np.array([0.5, -0.5], np.float32))[0] for _ in range(30)]
        return np.stack(traj), env.noise_frac, env.strength_frac

    a, b, c = run(4), run(4), run(5)
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1:] == b[1:] and a[1:] != c[1:]
    assert 0.5 <= a[2] <= 1.0 and 0.0 <= a[1] <= 0.2


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"strength": 0.0}, "strength must lie in"),
        ({"strength": 1.5}, "strength must lie in"),
        ({"strength": (0.2, 1.2)}, "strength must lie in"),
        ({"action_noise": -0.01}, "action_noise must lie in"),
        ({"action_noise": (0.1, 0.05)}, "action_noise must lie in"),
    ],
)
def test_bad_hidden_parameters_are_refused(kwargs, match):
    with pytest.raises(cp.InputError, match=match):
        PusherEnv(**kwargs)


def test_batched_twin_equals_scalar_envs_for_the_same_seeds():
    kwargs = {"action_noise": (0.0, 0.2), "strength": (0.5, 1.0)}
    seeds = np.array([2, 9, 31])
    batch = PusherEnv(**kwargs).batched(len(seeds))
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (25, len(seeds), 2)).astype(np.float32)
    traj_b = [batch.reset(seeds)] + [batch.step(a)[0] for a in actions]
    for k, seed in enumerate(seeds):
        env = PusherEnv(**kwargs)
        traj = [env.reset(seed=int(seed))[0]] + [env.step(a)[0] for a in actions[:, k]]
        np.testing.assert_allclose(np.stack(traj), np.stack(traj_b)[:, k], atol=1e-6)
        np.testing.assert_allclose(batch.targets[k], env.target)


def test_collect_runs_on_the_pusher_through_its_twin():
    data = cp.collect("competency/Pusher-v0", n_episodes=6, horizon=10, seed=0)
    assert data.obs.shape == (6, 11, 12) and np.all(data.lengths == 10)
    assert data.meta["env_id"] == "competency/Pusher-v0"
    assert data.params["target"].shape == (6, 2)


def test_reset_to_a_given_state_and_target_in_the_env_and_its_twin():
    env = PusherEnv()
    obs0, _ = env.reset(seed=0)
    for _ in range(7):  # a state in motion
        obs, *_ = env.step(np.array([0.8, -0.6], np.float32))
    target = np.array([0.1, -0.15])
    again, info = PusherEnv().reset(seed=5, options={"state": obs, "target": target})
    np.testing.assert_allclose(again, obs, atol=1e-6)
    np.testing.assert_allclose(info["target"], target)
    batch = PusherEnv().batched(2)
    out = batch.reset(np.array([5, 6]), np.stack([obs, obs0]), {"target": np.stack([target] * 2)})
    np.testing.assert_allclose(out, np.stack([obs, obs0]), atol=1e-6)
    np.testing.assert_allclose(batch.task_params()["target"], np.stack([target] * 2), atol=1e-7)
    # the same state steps on identically in both
    a = np.array([0.3, 0.2], np.float32)
    np.testing.assert_allclose(batch.step(np.stack([a, a]))[0][0], env.step(a)[0], atol=1e-5)


@pytest.mark.parametrize(
    "options,match",
    [
        ({"target": (0.5, 0.0)}, "outside the arena"),
        ({"target": (0.1, np.nan)}, "a Pusher target is"),
        ({"state": np.zeros(5)}, "12 finite numbers"),
    ],
)
def test_bad_reset_options_are_refused(options, match):
    with pytest.raises(cp.InputError, match=match):
        PusherEnv().reset(seed=0, options=options)


def _still(T=10, ball=(0.1, 0.0)):
    """``[T+1, 12]`` a folded-out arm at rest pointing along +y, the ball at rest at ``ball``."""
    obs = np.zeros((T + 1, 12), np.float32)
    obs[:, 0:2] = (0.0, 0.21)  # fingertip
    obs[:, 2:4] = (0.0, 1.0)  # shoulder at +90 degrees
    obs[:, 5:7] = (1.0, 0.0)  # elbow straight
    obs[:, 8:10] = ball
    return obs


def test_pusher_outcomes_on_hand_made_trajectories():
    task = cp.get_task("pusher-deterministic")
    p, dt = cp.envs.PusherParams(), task.dt
    T = 10
    a = _still(T)  # ball rolls onto the target at step 6 and stops there
    a[:, 8] = np.minimum(0.1 + 0.02 * np.arange(T + 1), 0.2)
    a[:6, 10] = 0.2
    b = _still(T, ball=(0.0, 0.23))  # ball touches the fingertip; elbow at its limit twice
    b[3:5, 5:7] = (np.cos(2.99), np.sin(2.99))
    b[7, 10:12] = (0.6, 0.8)  # a 1 m/s kick
    obs = np.stack([a, b])
    acts = np.zeros((2, T, 2), np.float32)
    params = {"target": np.array([[0.2, 0.0], [0.2, 0.0]], np.float32)}
    out = {o.name: o(obs, acts, params) for o in task.outcomes}
    np.testing.assert_array_equal(task.success(obs, acts, params), [True, False])
    # inside the success radius from step 1 on, but too fast (0.2 m/s) until step 6
    np.testing.assert_allclose(out["time_to_target"], [6 * dt, np.inf])
    np.testing.assert_allclose(out["stuck_time"], [0.0, 2 * dt])
    np.testing.assert_allclose(out["first_contact"], [np.inf, 0.0])
    np.testing.assert_allclose(out["max_speed"], [0.2, 1.0], atol=1e-6)
    # the same criterion on a forecast [B, N, ...] takes the target [B, 2]
    fc = cp.Forecast(
        np.stack([obs, obs]).transpose(1, 0, 2, 3), np.zeros((2, 2, T, 2)), "x", params
    )
    np.testing.assert_array_equal(cp.probability(fc, task.success), [1.0, 0.0])
    assert p.success_radius < 0.1  # the first ball starts outside it


def test_the_planner_reward_takes_each_problems_target():
    task = cp.get_task("pusher-deterministic")
    states = torch.zeros(2, 3, 4, 12)
    states[..., 8:10] = torch.tensor([0.1, 0.0])
    target = torch.tensor([[0.1, 0.0], [-0.1, 0.0]])[:, None, None]
    r = task.reward(states, torch.zeros(2, 3, 4, 2), target=target)
    assert r.shape == (2, 3, 4) and bool((r[0] > r[1]).all())


def test_a_pusher_target_outside_the_arena_is_refused_by_forecast_and_env():
    env = PusherEnv()
    batch = env.batched(1)
    with pytest.raises(cp.InputError, match="outside the arena"):
        batch.reset(np.array([0]), params={"target": np.array([[0.0, 0.35]])})


def test_pusher_end_to_end_with_the_mpc_agent_on_the_tiny_preset(tiny, tmp_path):
    from competency.experiment import prepare, run_variant
    from competency.stages import Stages

    task = cp.get_task("pusher-partially-observable")
    preset = replace(tiny, n_instances=3, n_real=2, n_samples=2)
    stages = Stages(tmp_path, log=lambda line: None)
    result = run_variant(prepare(task, preset, stages), stages, outcomes=False)
    ev = result.evaluation
    assert ev.agent == "mpc" and ev.params["target"].shape == (3, 2)
    assert set(ev.scores) == {"rvae", "rnn", "mlp"}
    for s in ev.scores.values():
        assert s.probabilities.shape == (3,) and 0.0 <= s.brier <= 1.0
    # the real targets are the ones the seeds draw
    s0, params = task.instances(ev.instance_seeds)
    np.testing.assert_allclose(params["target"], ev.params["target"])
    np.testing.assert_allclose(s0, ev.s0)


@pytest.mark.parametrize(
    "call,match",
    [
        (
            lambda t, b: t.success(np.zeros((2, 5, 12)), np.zeros((2, 4, 2))),
            "needs the task parameter 'target'",
        ),
        (
            lambda t, b: t.outcome_map["time_to_target"](np.zeros((2, 5, 12)), np.zeros((2, 4, 2))),
            "needs the task parameter 'target'",
        ),
        (
            lambda t, b: b.reset(np.arange(2), params={"goal": np.zeros((2, 2))}),
            "Pusher takes no task parameters besides 'target', got 'goal'",
        ),
        (lambda t, b: b.reset(np.arange(2), params={"target": np.zeros((2, 3))}), "is \\(x, y\\)"),
        (lambda t, b: b.reset(np.arange(2), params={"target": np.zeros((3, 2))}), "need 2 Pusher"),
    ],
)
def test_missing_or_malformed_targets_are_named(call, match):
    task = cp.get_task("pusher-stochastic")
    with pytest.raises(cp.InputError, match=match):
        call(task, PusherEnv().batched(2))


def test_a_forecast_without_its_targets_is_refused_by_the_planner(tiny):
    task = cp.get_task("pusher-deterministic")
    data = cp.collect(task.make_env(), 8, 5, seed=0)
    planner = cp.make_model("rnn", data, tiny.planner)
    agent = task.make_agent("mpc", planner, cp.policies.mpc.MPCConfig(2, 4))
    s0, params = task.instances([0])
    with pytest.raises(cp.InputError, match="reward needs the task parameter 'target'"):
        cp.forecast(planner, agent, s0, horizon=2, n_samples=1)
    fc = cp.forecast(planner, agent, s0, horizon=2, n_samples=1, params=params)
    assert fc.params["target"].shape == (1, 2)


def test_the_planner_trains_with_its_own_settings(tiny, tmp_path, monkeypatch):
    from competency import experiment
    from competency.stages import Stages

    trained = {}

    def spy(model, data, config, **kw):  # experiment passes the settings as config=
        trained[model.kind, config.epochs] = trained.get((model.kind, config.epochs), 0) + 1
        return cp.train(model, data, config, **kw)

    monkeypatch.setattr(experiment, "train", spy)
    preset = replace(tiny, planner_train=replace(tiny.train, epochs=1))
    stages = Stages(tmp_path, log=lambda line: None)
    experiment.prepare(cp.get_task("pusher-deterministic"), preset, stages, kinds=("mlp",))
    assert trained == {("mlp", tiny.train.epochs): 1, ("rnn", 1): 1}
    key = json.loads((tmp_path / "pusher-deterministic" / "planner.pt.stage.json").read_text())
    assert key["config"]["train"]["epochs"] == 1
