"""Pusher: Gymnasium's Reacher arm with a ball to push to a target, on MuJoCo (paper IV-B).

Our own MJCF model (below): the Reacher arm (two links of 0.1 m, fingertip at 0.21 m,
joint damping 1, armature 1, elbow range +-3 rad, motors of gear 200 as in Gymnasium's
``reacher.xml``), a ball on planar slide joints with damping and dry friction so that it
rolls and stops, 10 cm thick walls around a 0.6 m square arena (contacts are soft: a ball
hit at several m/s sinks a few cm into a wall, but never through it), and a target that is
a site: a task parameter the ball never collides with and the observation never shows.

Work in progress (issue 4): the scalar env and its checks are here; the batched twin, the
task (success, reward, outcomes) and the variants' registry entries are next.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from mujoco import rollout

from competency.envs.hidden import draw, hidden_range
from competency.errors import InputError

PUSHER_XML = """
<mujoco model="competency-pusher">
  <compiler angle="radian" inertiafromgeom="true"/>
  <default>
    <joint armature="1" damping="1" limited="true"/>
    <geom contype="0" conaffinity="0" friction="1 0.1 0.1" rgba="0.7 0.7 0 1"/>
  </default>
  <option gravity="0 0 -9.81" integrator="RK4" timestep="0.01"/>
  <worldbody>
    <geom name="ground" type="plane" pos="0 0 0" size="1 1 10" rgba="0.9 0.9 0.9 1"/>
    <geom name="wallS" type="box" pos="0 -{wall} .01" size="{outer} .05 .02" conaffinity="1"/>
    <geom name="wallN" type="box" pos="0 {wall} .01" size="{outer} .05 .02" conaffinity="1"/>
    <geom name="wallW" type="box" pos="-{wall} 0 .01" size=".05 {outer} .02" conaffinity="1"/>
    <geom name="wallE" type="box" pos="{wall} 0 .01" size=".05 {outer} .02" conaffinity="1"/>
    <geom name="root" type="cylinder" fromto="0 0 0 0 0 0.02" size=".011"/>
    <body name="body0" pos="0 0 .01">
      <geom name="link0" type="capsule" fromto="0 0 0 0.1 0 0" size=".01" contype="1"/>
      <joint name="joint0" type="hinge" axis="0 0 1" pos="0 0 0" limited="false"/>
      <body name="body1" pos="0.1 0 0">
        <joint name="joint1" type="hinge" axis="0 0 1" pos="0 0 0" range="-3.0 3.0"/>
        <geom name="link1" type="capsule" fromto="0 0 0 0.1 0 0" size=".01" contype="1"/>
        <body name="fingertip" pos="0.11 0 0">
          <geom name="fingertip" type="sphere" pos="0 0 0" size=".01" contype="1"/>
        </body>
      </body>
    </body>
    <body name="ball" pos="0 0 .01">
      <joint name="ball_x" type="slide" axis="1 0 0" limited="false" armature="0"
             damping="{ball_damping}" frictionloss="{ball_friction}"/>
      <joint name="ball_y" type="slide" axis="0 1 0" limited="false" armature="0"
             damping="{ball_damping}" frictionloss="{ball_friction}"/>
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


@dataclass(frozen=True)
class PusherParams:
    """Every constant of the Pusher, once."""

    frame_skip: int = 5
    """MuJoCo steps (0.01 s each) per env step: dt = 0.05 s."""
    horizon: int = 300
    """Env steps of an episode: 15 s."""
    arena: float = 0.3
    """Half-width of the square arena (the walls' inner faces), m."""
    ball_radius: float = 0.02
    """m."""
    ball_density: float = 1000.0
    """kg/m^3 (a 34 g ball)."""
    ball_damping: float = 0.05
    """Viscous damping of the ball's slide joints, N s/m."""
    ball_friction: float = 0.01
    """Dry friction of the ball's slide joints, N (it stops)."""
    ball_start: tuple[float, float] = (0.08, 0.16)
    """The ball starts at rest at a uniform angle and a radius in this range, m."""
    target_region: tuple[float, float] = (0.05, 0.2)
    """The target lies at a uniform angle and a radius in this range, m."""

    @property
    def dt(self) -> float:
        return 0.01 * self.frame_skip

    def xml(self) -> str:
        # walls 10 cm thick, their inner faces at +-arena: a fast ball cannot tunnel through
        return PUSHER_XML.format(
            ball_radius=self.ball_radius,
            ball_density=self.ball_density,
            ball_damping=self.ball_damping,
            ball_friction=self.ball_friction,
            wall=self.arena + 0.05,
            outer=self.arena + 0.1,
        )


@dataclass(frozen=True)
class Episode:
    """One episode's draws: the arm and ball joints, the target, the hidden factors."""

    qpos: np.ndarray
    target: np.ndarray
    noise: float
    strength: float


def draw_episode(
    rng: np.random.Generator,
    p: PusherParams,
    noise: tuple[float, float],
    strength: tuple[float, float],
) -> Episode:
    """Draw an episode from ``rng`` in a fixed order, shared by the env and its twin."""
    arm = (rng.uniform(-np.pi, np.pi), rng.uniform(-2.5, 2.5))
    ang, rad = rng.uniform(-np.pi, np.pi), rng.uniform(*p.ball_start)
    t_ang, t_rad = rng.uniform(-np.pi, np.pi), rng.uniform(*p.target_region)
    frac, arm_strength = draw(rng, noise), draw(rng, strength)
    qpos = np.array([arm[0], arm[1], rad * math.cos(ang), rad * math.sin(ang)])
    target = np.array([t_rad * math.cos(t_ang), t_rad * math.sin(t_ang)])
    return Episode(qpos, target, frac, arm_strength)


def observe(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """``[K, 12]`` observations from joint states ``qpos, qvel [K, 4]``; the fingertip by the
    arm's forward kinematics (link 0.1 m, fingertip 0.11 m past the elbow)."""
    q0, q1 = qpos[:, 0], qpos[:, 1]
    tip_x = 0.1 * np.cos(q0) + 0.11 * np.cos(q0 + q1)
    tip_y = 0.1 * np.sin(q0) + 0.11 * np.sin(q0 + q1)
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
        self.target = np.zeros(2)
        self.noise_frac, self.strength_frac = 0.0, 1.0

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
        rng, p = self.np_random, self.params
        arm = np.array([rng.uniform(-np.pi, np.pi), rng.uniform(-2.5, 2.5)])
        ang, rad = rng.uniform(-np.pi, np.pi), rng.uniform(*p.ball_start)
        t_ang, t_rad = rng.uniform(-np.pi, np.pi), rng.uniform(*p.target_region)
        self.noise_frac = (
            float(rng.uniform(*self.noise)) if self.noise[1] > self.noise[0] else self.noise[0]
        )
        self.strength_frac = (
            float(rng.uniform(*self.strength))
            if self.strength[1] > self.strength[0]
            else self.strength[0]
        )
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = [arm[0], arm[1], rad * math.cos(ang), rad * math.sin(ang)]
        self.target = np.array([t_rad * math.cos(t_ang), t_rad * math.sin(t_ang)])
        self.model.site_pos[self._target_site, :2] = self.target
        mujoco.mj_forward(self.model, self.data)
        return self._obs(), {"target": self.target.copy()}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = np.clip(np.asarray(action, np.float64).reshape(2), -1.0, 1.0)
        if self.noise_frac > 0:
            a = np.clip(a + 2.0 * self.noise_frac * self.np_random.standard_normal(2), -1, 1)
        self.data.ctrl[:] = self.strength_frac * a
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
        return {
            "params": asdict(self.params),
            "action_noise": list(self.noise),
            "strength": list(self.strength),
        }


class PusherBatch:
    """K Pusher episodes stepped together with ``mujoco.rollout`` on two threads; the same
    draws, in the same order, as K scalar envs with the same seeds.

    Implements the `competency.envs.BatchedEnv` protocol.
    """

    SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS

    def __init__(
        self,
        num_envs: int,
        params: PusherParams,
        noise: tuple[float, float],
        strength: tuple[float, float],
        threads: int = 2,
    ):
        self.num_envs, self.params = num_envs, params
        self.noise, self.strength = noise, strength
        self.state_dim, self.action_dim = 12, 2
        self.model = mujoco.MjModel.from_xml_string(params.xml())
        self.datas = [mujoco.MjData(self.model) for _ in range(threads)]
        self.nq, self.nv = self.model.nq, self.model.nv
        self.state = np.zeros((num_envs, mujoco.mj_stateSize(self.model, self.SPEC)))
        self.targets = np.zeros((num_envs, 2))

    def reset(self, seeds: np.ndarray, states: np.ndarray | None = None) -> np.ndarray:
        if states is not None:
            raise InputError("Pusher episodes start from reset seeds, not from given states")
        rngs = [seeding.np_random(int(s))[0] for s in seeds]
        eps = [draw_episode(r, self.params, self.noise, self.strength) for r in rngs]
        self._rngs = rngs
        self._frac = np.array([e.noise for e in eps])
        self._strength = np.array([e.strength for e in eps])
        self.targets = np.stack([e.target for e in eps])
        d = self.datas[0]
        for k, e in enumerate(eps):
            mujoco.mj_resetData(self.model, d)
            d.qpos[:] = e.qpos
            mujoco.mj_getState(self.model, d, self.state[k], self.SPEC)
        return self._obs()

    def _obs(self) -> np.ndarray:
        qpos = self.state[:, 1 : 1 + self.nq]  # the state is [time, qpos, qvel, ...]
        return observe(qpos, self.state[:, 1 + self.nq : 1 + self.nq + self.nv])

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a = np.clip(np.asarray(actions, np.float64).reshape(self.num_envs, 2), -1.0, 1.0)
        noisy = np.flatnonzero(self._frac > 0)
        if len(noisy):  # each episode's own stream, as the scalar env draws it
            eps = np.stack([self._rngs[k].standard_normal(2) for k in noisy])
            a[noisy] = np.clip(a[noisy] + 2.0 * self._frac[noisy, None] * eps, -1.0, 1.0)
        ctrl = np.repeat((self._strength[:, None] * a)[:, None], self.params.frame_skip, 1)
        out, _ = rollout.rollout(
            self.model,
            self.datas,
            self.state,
            ctrl,
            nstep=self.params.frame_skip,
            persistent_pool=True,
        )
        self.state = out[:, -1]
        return self._obs(), np.zeros(self.num_envs, bool)
