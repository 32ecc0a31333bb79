"""Pusher: Gymnasium's Reacher arm with a ball to push to a target, on MuJoCo (paper IV-B).

Our own MJCF model (below): the Reacher arm (two links of 0.1 m, fingertip at 0.21 m,
joint damping 1, armature 1, elbow range +-3 rad, motors of gear 200 as in Gymnasium's
``reacher.xml``), a ball on planar slide joints with damping and dry friction so that it
rolls and stops, a square arena bounded by the ball's joint limits (a limit is a constraint
on the ball's coordinate, so a ball hit at 10 m/s stops at the wall instead of tunnelling
through a wall geom, which it did at this time step), and a target that is a site: a task
parameter the ball never collides with and the observation never shows.

Time: semi-implicit Euler at 0.02 s (four times cheaper than Reacher's RK4 and as stable
here: joint damping is integrated implicitly), 5 MuJoCo steps per env step, so dt = 0.1 s
and an episode of 150 steps is the paper's 15 s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from mujoco import rollout

from competency.envs.batch import BatchBase
from competency.envs.hidden import NoiseBlocks, config_record, draw, hidden_range
from competency.errors import InputError
from competency.types import Params

PUSHER_XML = """
<mujoco model="competency-pusher">
  <compiler angle="radian" inertiafromgeom="true"/>
  <default>
    <joint armature="1" damping="1" limited="true"/>
    <geom contype="0" conaffinity="0" friction="1 0.1 0.1" rgba="0.7 0.7 0 1"/>
  </default>
  <option gravity="0 0 -9.81" integrator="Euler" timestep="{timestep}"/>
  <worldbody>
    <geom name="ground" type="plane" pos="0 0 0" size="1 1 10" rgba="0.9 0.9 0.9 1"/>
    <geom name="wallS" type="box" pos="0 -{wall} .01" size="{outer} .01 .02"/>
    <geom name="wallN" type="box" pos="0 {wall} .01" size="{outer} .01 .02"/>
    <geom name="wallW" type="box" pos="-{wall} 0 .01" size=".01 {outer} .02"/>
    <geom name="wallE" type="box" pos="{wall} 0 .01" size=".01 {outer} .02"/>
    <geom name="root" type="cylinder" fromto="0 0 0 0 0 0.02" size=".011"/>
    <body name="body0" pos="0 0 .01">
      <geom name="link0" type="capsule" fromto="0 0 0 {link} 0 0" size="{arm_radius}"
            contype="1"/>
      <joint name="joint0" type="hinge" axis="0 0 1" pos="0 0 0" limited="false"/>
      <body name="body1" pos="{link} 0 0">
        <joint name="joint1" type="hinge" axis="0 0 1" pos="0 0 0" range="-{elbow} {elbow}"/>
        <geom name="link1" type="capsule" fromto="0 0 0 {link} 0 0" size="{arm_radius}"
              contype="1"/>
        <body name="fingertip" pos="{tip} 0 0">
          <geom name="fingertip" type="sphere" pos="0 0 0" size="{arm_radius}" contype="1"/>
        </body>
      </body>
    </body>
    <body name="ball" pos="0 0 .01">
      <joint name="ball_x" type="slide" axis="1 0 0" range="-{reach} {reach}" armature="0"
             damping="{ball_damping}" frictionloss="{ball_friction}" solreflimit="0.04 1"/>
      <joint name="ball_y" type="slide" axis="0 1 0" range="-{reach} {reach}" armature="0"
             damping="{ball_damping}" frictionloss="{ball_friction}" solreflimit="0.04 1"/>
      <geom name="ball" type="sphere" size="{ball_radius}" contype="1" conaffinity="1"
            density="{ball_density}" rgba="0.9 0.5 0.1 1"/>
    </body>
    <site name="target" pos=".1 -.1 .01" size=".02" rgba="0.9 0.2 0.2 0.5"/>
  </worldbody>
  <actuator>
    <motor joint="joint0" ctrllimited="true" ctrlrange="-1.0 1.0" gear="200.0"/>
    <motor joint="joint1" ctrllimited="true" ctrlrange="-1.0 1.0" gear="200.0"/>
  </actuator>
</mujoco>
"""

NOISE_BLOCK = 128
"""Standard normals (64 steps of two) drawn at a time per noisy episode, so that the scalar
env and the batched twin consume an episode's random stream identically."""


@dataclass(frozen=True)
class PusherParams:
    """Every constant and threshold of the Pusher, once."""

    timestep: float = 0.02
    """MuJoCo's step, s."""
    frame_skip: int = 5
    """MuJoCo steps per env step: dt = 0.1 s."""
    horizon: int = 150
    """Env steps of an episode: 15 s."""
    link: float = 0.1
    """Length of each of the two links, m (the fingertip sits `tip` past the elbow)."""
    tip: float = 0.11
    """Elbow to fingertip, m."""
    arm_radius: float = 0.01
    """Radius of the links' capsules and of the fingertip, m."""
    elbow_limit: float = 3.0
    """The elbow's range is +-elbow_limit rad."""
    arena: float = 0.3
    """Half-width of the square arena (its walls), m."""
    ball_radius: float = 0.02
    """m."""
    ball_density: float = 1000.0
    """kg/m^3 (a 34 g ball)."""
    ball_damping: float = 0.4
    """Viscous damping of the ball's slide joints, N s/m (it slows with a 0.34 s constant)."""
    ball_friction: float = 0.01
    """Dry friction of the ball's slide joints, N (it stops)."""
    ball_start: tuple[float, float] = (0.08, 0.16)
    """The ball starts at rest at a uniform angle and a radius in this range, m."""
    target_region: tuple[float, float] = (0.05, 0.2)
    """The target lies at a uniform angle and a radius in this range, m."""
    success_radius: float = 0.08
    """Success: the ball's centre within this distance of the target, m ..."""
    success_speed: float = 0.1
    """... and slower than this, m/s, at some step of the episode."""
    stuck_margin: float = 0.05
    """The elbow counts as stuck within this many rad of its limit."""

    @property
    def dt(self) -> float:
        return self.timestep * self.frame_skip

    @property
    def reach(self) -> float:
        """How far the ball's centre can go from the middle along x or y, m."""
        return self.arena - self.ball_radius

    def xml(self) -> str:
        """The MJCF model of these parameters: the arm's geometry, the ball and the arena
        come from here alone, so MuJoCo and the forward kinematics (`observe`) and the
        contact outcome agree."""
        return PUSHER_XML.format(
            timestep=self.timestep,
            link=self.link,
            tip=self.tip,
            arm_radius=self.arm_radius,
            elbow=self.elbow_limit,
            reach=self.reach,
            ball_radius=self.ball_radius,
            ball_density=self.ball_density,
            ball_damping=self.ball_damping,
            ball_friction=self.ball_friction,
            wall=self.arena + 0.01,
            outer=self.arena + 0.02,
        )


def check_target(target: Any, p: PusherParams) -> np.ndarray:
    """``target [K, 2]`` as floats, or a one-line error when one lies outside the arena."""
    t = np.asarray(target, dtype=np.float64)
    t = t[None] if t.ndim == 1 else t
    if t.ndim != 2 or t.shape[1] != 2 or not np.all(np.isfinite(t)):
        raise InputError(f"a Pusher target is (x, y), got {np.asarray(target).tolist()}")
    if np.any(np.abs(t) > p.reach):
        bad = t[np.abs(t).max(1) > p.reach][0]
        raise InputError(
            f"target ({bad[0]:g}, {bad[1]:g}) lies outside the arena: |x|, |y| <= {p.reach:g} m"
        )
    return t


def joint_state(obs: Any, p: PusherParams) -> tuple[np.ndarray, np.ndarray]:
    """``qpos, qvel [K, 4]`` from observations ``[K, 12]`` (the inverse of `observe`; the
    fingertip is redundant), or a one-line error for a state the arena cannot hold."""
    o = np.asarray(obs, dtype=np.float64)
    o = o[None] if o.ndim == 1 else o
    if o.ndim != 2 or o.shape[1] != 12 or not np.all(np.isfinite(o)):
        raise InputError(
            f"a Pusher state is the 12 finite numbers of its observation, got shape "
            f"{list(np.asarray(obs).shape)}"
        )
    q0, q1 = np.arctan2(o[:, 3], o[:, 2]), np.arctan2(o[:, 6], o[:, 5])
    if np.any(np.abs(o[:, 8:10]) > p.arena):  # a ball pressed into a wall is still inside
        raise InputError(f"a Pusher state has its ball outside the arena (|x|, |y| <= {p.arena:g})")
    qpos = np.stack([q0, q1, o[:, 8], o[:, 9]], 1)
    qvel = o[:, [4, 7, 10, 11]]
    return qpos, qvel


class Episode:
    """One episode's random stream: arm, ball and target, the hidden factors, then noise.

    The scalar env and the batched twin both draw through this, in this order, so a reset
    seed fixes an episode whichever of the two runs it.
    """

    def __init__(
        self,
        rng: np.random.Generator,
        p: PusherParams,
        noise: tuple[float, float],
        strength: tuple[float, float],
    ):
        self.rng = rng
        arm = (rng.uniform(-np.pi, np.pi), rng.uniform(-2.5, 2.5))
        ang, rad = rng.uniform(-np.pi, np.pi), rng.uniform(*p.ball_start)
        t_ang, t_rad = rng.uniform(-np.pi, np.pi), rng.uniform(*p.target_region)
        self.noise, self.strength = draw(rng, noise), draw(rng, strength)
        self.qpos = np.array([arm[0], arm[1], rad * math.cos(ang), rad * math.sin(ang)])
        self.qvel = np.zeros(4)
        self.target = np.array([t_rad * math.cos(t_ang), t_rad * math.sin(t_ang)])
        self._noise = NoiseBlocks(rng, NOISE_BLOCK, 2)

    def normal(self) -> np.ndarray:
        """The next two standard normals of this episode's action noise."""
        return self._noise.next()


def observe(qpos: np.ndarray, qvel: np.ndarray, p: PusherParams | None = None) -> np.ndarray:
    """``[K, 12]`` observations from joint states ``qpos, qvel [K, 4]``; the fingertip by the
    arm's forward kinematics."""
    p = p or PusherParams()
    q0, q1 = qpos[:, 0], qpos[:, 1]
    tip_x = p.link * np.cos(q0) + p.tip * np.cos(q0 + q1)
    tip_y = p.link * np.sin(q0) + p.tip * np.sin(q0 + q1)
    return np.stack(
        [
            tip_x,
            tip_y,
            np.cos(q0),
            np.sin(q0),
            qvel[:, 0],
            np.cos(q1),
            np.sin(q1),
            qvel[:, 1],
            qpos[:, 2],
            qpos[:, 3],
            qvel[:, 2],
            qvel[:, 3],
        ],
        1,
    ).astype(np.float32)


class PusherEnv(gym.Env):
    """## Description
    A planar two-link arm (Gymnasium's Reacher) pushes a ball towards a target.

    ## Action Space
    ``Box(-1, 1, (2,))``: the two joint torques (gear 200). With ``action_noise`` the
    motors get ``clip(a + eps, -1, 1)``, ``eps ~ N(0, (2 f)^2)`` per component; with
    ``strength`` below 1 they get that fraction of it.

    ## Observation Space
    ``Box(-inf, inf, (12,))``, the paper's 12 numbers: fingertip (x, y); cos, sin and rate
    of the upper arm angle; cos, sin and rate of the lower arm angle relative to the upper;
    ball (x, y, x_dot, y_dot).

    ## Rewards
    Minus the ball's distance to the target (the planner's task reward lives in the task).

    ## Starting State
    Arm angles uniform (shoulder in [-pi, pi], elbow in [-2.5, 2.5]) at rest; the ball at
    rest per `PusherParams.ball_start`; the target per `PusherParams.target_region`.
    ``options={"state": obs12, "target": (x, y)}`` starts from a given state and target
    (the hidden factors are still drawn from the seed).

    ## Episode End
    Truncated at ``PusherParams.horizon`` steps (15 s) by the registered ``TimeLimit``.

    ## Arguments
    ``params``; ``action_noise``: a fraction of the action range or a ``(low, high)`` range
    drawn per episode; ``strength``: a fraction in (0, 1] or a range drawn per episode.
    Hidden draws come from the env's seeded rng, so a reset seed fixes an episode.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        params: PusherParams | None = None,
        action_noise: float | tuple[float, float] = 0.0,
        strength: float | tuple[float, float] = 1.0,
        render_mode: str | None = None,
    ):
        self.params = params or PusherParams()
        self.noise = hidden_range("action_noise", action_noise, 0.0, 1.0)
        self.strength = hidden_range("strength", strength, 0.0, 1.0, open_low=True)
        self.model = mujoco.MjModel.from_xml_string(self.params.xml())
        self.data = mujoco.MjData(self.model)
        self._target_site = self.model.site("target").id
        self._tip = self.model.body("fingertip").id
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, (12,), np.float32)
        self.render_mode = render_mode
        self._episode: Episode | None = None
        self.target = np.zeros(2)

    @property
    def noise_frac(self) -> float:
        return self._episode.noise if self._episode else 0.0

    @property
    def strength_frac(self) -> float:
        return self._episode.strength if self._episode else 1.0

    def _obs(self) -> np.ndarray:
        q, v = self.data.qpos, self.data.qvel
        tip = self.data.xpos[self._tip, :2]
        return np.array(
            [
                tip[0],
                tip[1],
                math.cos(q[0]),
                math.sin(q[0]),
                v[0],
                math.cos(q[1]),
                math.sin(q[1]),
                v[1],
                q[2],
                q[3],
                v[2],
                v[3],
            ],
            np.float32,
        )

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        e = self._episode = Episode(self.np_random, self.params, self.noise, self.strength)
        qpos, qvel, self.target = e.qpos, e.qvel, e.target
        if options and options.get("state") is not None:
            qpos, qvel = (x[0] for x in joint_state(options["state"], self.params))
        if options and options.get("target") is not None:
            self.target = check_target(options["target"], self.params)[0]
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:], self.data.qvel[:] = qpos, qvel
        self.model.site_pos[self._target_site, :2] = self.target
        mujoco.mj_forward(self.model, self.data)
        return self._obs(), {"target": self.target.copy()}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._episode is None:
            raise RuntimeError("call reset() before step()")
        a = np.clip(np.asarray(action, np.float64).reshape(2), -1.0, 1.0)
        if self._episode.noise > 0:
            a = np.clip(a + 2.0 * self._episode.noise * self._episode.normal(), -1.0, 1.0)
        self.data.ctrl[:] = self._episode.strength * a
        mujoco.mj_step(self.model, self.data, nstep=self.params.frame_skip)
        mujoco.mj_kinematics(self.model, self.data)  # body positions of the new qpos
        obs = self._obs()
        reward = -float(np.linalg.norm(obs[8:10] - self.target))
        return obs, reward, False, False, {"target": self.target.copy()}

    def batched(self, num_envs: int) -> PusherBatch:
        """The vectorised twin with this env's settings (used by `collect` and `rollout`)."""
        return PusherBatch(num_envs, self.params, self.noise, self.strength)

    def config(self) -> dict[str, Any]:
        """What recreates this env: recorded in data files and checkpoints."""
        return config_record(self.params, action_noise=self.noise, strength=self.strength)


class PusherBatch(BatchBase):
    """K Pusher episodes stepped together with ``mujoco.rollout`` on two threads; the same
    draws, in the same order, as K scalar envs with the same seeds.

    Implements the `competency.envs.BatchedEnv` protocol; its task parameter is the
    target, ``task_params() == {"target": [K, 2]}``.
    """

    name = "Pusher"
    takes = ("target",)
    SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS

    def __init__(
        self,
        num_envs: int,
        params: PusherParams,
        noise: tuple[float, float],
        strength: tuple[float, float],
        threads: int = 2,
    ):
        self.num_envs, self.p = num_envs, params
        self.noise, self.strength = noise, strength
        self.state_dim, self.action_dim = 12, 2
        self.model = mujoco.MjModel.from_xml_string(params.xml())
        self.datas = [mujoco.MjData(self.model) for _ in range(threads)]
        self.nq, self.nv = self.model.nq, self.model.nv
        self.state = np.zeros((num_envs, mujoco.mj_stateSize(self.model, self.SPEC)))
        self.targets = np.zeros((num_envs, 2))
        self._episodes: list[Episode] = []

    def _start(self, seeds: np.ndarray, states: np.ndarray | None, params: Params) -> np.ndarray:
        """Each episode drawn from its seed as the scalar env draws it; ``states [K, 12]``
        and ``{"target": [K, 2]}`` replace the states and targets drawn."""
        K = self.num_envs
        eps = [
            Episode(seeding.np_random(int(s))[0], self.p, self.noise, self.strength) for s in seeds
        ]
        self._episodes = eps
        self._frac = np.array([e.noise for e in eps])
        self._noisy = np.flatnonzero(self._frac > 0)
        self._strength = np.array([e.strength for e in eps])
        qpos, qvel = np.stack([e.qpos for e in eps]), np.stack([e.qvel for e in eps])
        self.targets = np.stack([e.target for e in eps])
        if states is not None:
            qpos, qvel = joint_state(np.asarray(states).reshape(K, 12), self.p)
        if params.get("target") is not None:
            targets = check_target(params["target"], self.p)
            if len(targets) != K:
                raise InputError(f"need {K} Pusher targets, got {len(targets)}")
            self.targets = targets
        d = self.datas[0]
        mujoco.mj_resetData(self.model, d)
        mujoco.mj_getState(self.model, d, self.state[0], self.SPEC)
        self.state[:] = self.state[0]
        self.state[:, 1 : 1 + self.nq] = qpos  # the state is [time, qpos, qvel, ...]
        self.state[:, 1 + self.nq : 1 + self.nq + self.nv] = qvel
        return self._obs()

    def task_params(self) -> dict[str, np.ndarray]:
        """The episodes' task parameters: ``{"target": [K, 2]}``."""
        return {"target": self.targets.astype(np.float32)}

    def _obs(self) -> np.ndarray:
        qpos = self.state[:, 1 : 1 + self.nq]
        return observe(qpos, self.state[:, 1 + self.nq : 1 + self.nq + self.nv], self.p)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a = np.clip(np.asarray(actions, np.float64).reshape(self.num_envs, 2), -1.0, 1.0)
        if len(self._noisy):  # each episode's own stream, as the scalar env draws it
            eps = np.stack([self._episodes[k].normal() for k in self._noisy])
            a[self._noisy] = np.clip(
                a[self._noisy] + 2.0 * self._frac[self._noisy, None] * eps, -1.0, 1.0
            )
        ctrl = np.repeat((self._strength[:, None] * a)[:, None], self.p.frame_skip, 1)
        out, _ = rollout.rollout(
            self.model, self.datas, self.state, ctrl, nstep=self.p.frame_skip, persistent_pool=True
        )
        self.state = out[:, -1]
        return self._obs(), np.zeros(self.num_envs, bool)
