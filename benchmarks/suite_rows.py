"""The rows of `benchmarks/models.py`: each env with its hidden per-episode factor, its agent
(a control law with its own action noise), its success criterion and its horizon
(`Row`, `ROWS`). The suite's pipeline, tables and command line stay in ``models.py``."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

import competency as cp

# ---------------------------------------------------------------------------------------
# Hidden per-episode factors


class HiddenFactor(gym.Wrapper):
    """Base of the wrappers that draw one factor per episode from the reset seed.

    The factor is never part of the observation. It is drawn from a generator seeded by
    the reset seed (`draw`), so a re-run with another seed draws afresh and the suite can
    tell each run's factor from its seed alone; a reset without a seed draws from the
    env's own ``np_random``.
    """

    tag = 0
    """Mixed into the seed, so that two kinds of factor are not drawn from one stream."""

    def __init__(self, env: gym.Env, low: float, high: float):
        super().__init__(env)
        self.low, self.high = low, high
        self.rng = np.random.default_rng(0)  # replaced at every reset
        self.factor = high

    def __deepcopy__(self, memo: dict[int, Any]) -> HiddenFactor:
        """A fresh copy made from the wrapped env's spec (the library copies an env it
        cannot remake from its spec, as this wrapper's). A plain deep copy would go through
        the env's pickling, which in Gymnasium 1.x drops InvertedPendulum-v5's
        ``reset_noise_scale`` (its EzPickle arguments leave out ``default_camera_config``),
        so that the copies would start from the default noise. The factor and the step
        noise are drawn afresh at every reset anyway."""
        spec = self.env.spec
        if spec is None:
            raise TypeError(f"{type(self).__name__} copies only an env made by gym.make")
        return type(self)(gym.make(spec), self.low, self.high)

    def draw(self, seed: int) -> float:
        """The factor an episode reset with ``seed`` gets."""
        return float(np.random.default_rng([seed, self.tag]).uniform(self.low, self.high))

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> Any:
        out = self.env.reset(seed=seed, options=options)
        if seed is None:
            seed = int(self.np_random.integers(2**32))
        self.rng = np.random.default_rng([seed, self.tag, 1])  # the episode's step noise
        self.factor = self.draw(seed)
        return out

    def _clip(self, action: np.ndarray) -> np.ndarray:
        space = self.env.action_space
        return np.clip(action, space.low, space.high).astype(space.dtype)


class HiddenActionNoise(HiddenFactor):
    """Gaussian noise on the action, std = factor x half the action range, the factor drawn
    per episode from U(low, high): some episodes have a steady actuator, others a shaky one."""

    tag = 0x401E

    def step(self, action: np.ndarray) -> Any:
        space = self.env.action_space
        std = self.factor * (space.high - space.low) / 2
        return self.env.step(self._clip(action + std * self.rng.normal(size=space.shape)))


class HiddenStrength(HiddenFactor):
    """The action scaled by a strength drawn per episode from U(low, high): a weak motor."""

    tag = 0x57E6

    def step(self, action: np.ndarray) -> Any:
        return self.env.step(self._clip(self.factor * np.asarray(action)))


# ---------------------------------------------------------------------------------------
# Agents


class NoisyController:
    """A fixed control law plus its own Gaussian action noise, clipped to the action box.

    The noise is drawn from the generator `reset` is given (forecasts and real rollouts
    each pass their own), so even in a deterministic env an instance's success has a true
    probability strictly between 0 and 1.
    """

    def __init__(self, name: str, law: Callable[[Tensor], Tensor], noise: float, bounds: Any):
        self.name, self.law, self.noise = name, law, noise
        self.low, self.high = (torch.as_tensor(b, dtype=torch.float32) for b in bounds)

    def reset(
        self, s0: Tensor, task: Any = None, generator: torch.Generator | None = None
    ) -> torch.Generator:
        """The carry is the noise stream (a fixed one where none is given)."""
        return generator if generator is not None else torch.Generator(s0.device).manual_seed(0)

    def act(self, carry: torch.Generator, obs: Tensor) -> tuple[torch.Generator, Tensor]:
        """Actions ``[K, A]`` for ``obs [K, S]``."""
        a = self.law(obs)  # [K, A]
        a = a + self.noise * torch.randn(
            a.shape, generator=carry, device=obs.device, dtype=obs.dtype
        )
        low, high = self.low.to(obs.device), self.high.to(obs.device)
        return carry, torch.maximum(torch.minimum(a, high), low)


def pump(obs: Tensor, force: float) -> Tensor:
    """MountainCar: push along the velocity at ``force`` of full force (``[K, 2] -> [K, 1]``),
    an energy pump weak enough that the noise can undo it."""
    return force * torch.tanh(obs[:, 1:2] / 0.005)


BALANCE_GAINS = (1.9, 24.8, 0.64, 0.62)
"""InvertedPendulum: gains on ``[x, theta, x_dot, theta_dot]``: those a random search found
to balance the pole without noise, (1.9, 24.8, 0.64, 2.3), with the pole-rate gain cut from
2.3 to 0.62. The pole is then lightly damped: a wobble grows slowly towards a swing of about
0.18 rad, so how large a start's wobble is decides, with the noise, whether the pole passes
the 0.2 rad limit within the horizon. With the full gain every start is forgotten within a
few steps, and every start has the same true probability."""


def balance(obs: Tensor) -> Tensor:
    """InvertedPendulum: a linear state feedback ``[K, 4] -> [K, 1]`` (`BALANCE_GAINS`)."""
    return (obs @ torch.tensor(BALANCE_GAINS, dtype=obs.dtype, device=obs.device))[:, None]


LINKS = (0.1, 0.11)
"""Reacher: the lengths of the two links to the fingertip (its MJCF)."""


def reach(obs: Tensor) -> Tensor:
    """Reacher: Jacobian-transpose control of the fingertip towards the target with joint
    damping, ``[K, 10] -> [K, 2]`` (``obs``: cos q, sin q, target, q_dot, fingertip - target)."""
    c1, c2, s1, s2 = obs[:, 0], obs[:, 1], obs[:, 2], obs[:, 3]
    q_dot, error = obs[:, 6:8], -obs[:, 8:10]  # error: target - fingertip [K, 2]
    c12, s12 = c1 * c2 - s1 * s2, s1 * c2 + c1 * s2
    l1, l2 = LINKS
    jac = torch.stack(  # d fingertip / d q [K, 2, 2]
        [
            torch.stack([-l1 * s1 - l2 * s12, -l2 * s12], -1),
            torch.stack([l1 * c1 + l2 * c12, l2 * c12], -1),
        ],
        -2,
    )
    return 200.0 * (jac.transpose(1, 2) @ error[..., None])[..., 0] - 0.1 * q_dot


def swing_up(obs: Tensor) -> Tensor:
    """Pendulum: energy pumping far from upright, a PD law near it, ``[K, 3] -> [K, 1]``
    (``obs``: cos theta, sin theta, theta_dot; upright at theta = 0, where the energy
    0.5 theta_dot^2 + 15 cos theta of Pendulum-v1's dynamics is 15)."""
    c, s, w = obs[:, 0], obs[:, 1], obs[:, 2]
    energy = 0.5 * w**2 + 15 * c
    pd = -10 * torch.atan2(s, c) - 2 * w
    return torch.where(c > 0.8, pd, 0.1 * (15 - energy) * w)[:, None]


DOUBLE_GAINS = (0.213, 1.813, 5.569, 0.315, 0.902, 0.848)
"""InvertedDoublePendulum: the discrete LQR gains on ``[x, theta1, theta2, x_dot,
theta1_dot, theta2_dot]`` for InvertedDoublePendulum-v5 linearised about upright by central
differences of its own step (5 RK4 substeps of 0.01 s), Q = diag(1, 10, 10, 0.1, 0.1, 0.1),
R = 1: it holds both poles up without noise, and how far a start leans and how the noise
falls decide whether they stay up."""


def double_balance(obs: Tensor) -> Tensor:
    """InvertedDoublePendulum: LQR state feedback ``[K, 9] -> [K, 1]`` (`DOUBLE_GAINS`;
    ``obs``: x, sin and cos of both hinge angles, the three velocities, a constraint
    force)."""
    theta1, theta2 = torch.atan2(obs[:, 1], obs[:, 3]), torch.atan2(obs[:, 2], obs[:, 4])
    x = torch.stack([obs[:, 0], theta1, theta2, obs[:, 5], obs[:, 6], obs[:, 7]], -1)
    return -(x @ torch.tensor(DOUBLE_GAINS, dtype=obs.dtype, device=obs.device))[:, None]


def stand(obs: Tensor, joints: int, kp: float, kd: float) -> Tensor:
    """Hopper, Walker2d: hold every joint at its rest angle 0 by a soft PD law, ``[K, S] ->
    [K, joints]`` (``obs``: the torso's height and pitch, the joint angles, then the
    velocities, the joints' last). Nothing balances the torso but the stiffness of the
    legs, so how far a start leans and how the noise falls decide whether it stays up."""
    q, q_dot = obs[:, 2 : 2 + joints], obs[:, -joints:]
    return -kp * q - kd * q_dot


# ---------------------------------------------------------------------------------------
# Criteria (numpy, ``obs [..., T+1, S]`` -> ``bool [...]``)


SPEED = 0.008
"""MountainCar: the speed `gains_speed` asks for, decided inside the states that the
rows' random-action data covers (`Sizes`; the strength row's data comes through its weak
motor). The 1st to 99th percentiles of that data span the velocities -0.0121 to 0.0132 and
the positions -0.676 to -0.365 (strength row: -0.0102 to 0.0109 and -0.648 to -0.394); the
real runs' states before their success stay within |velocity| < 0.008 and, since a car
that slow has little energy, within the positions -0.66 to -0.38: 100% (strength row 99.5%)
of them lie inside that box. Gymnasium's own goal, x >= 0.45, lies far outside the data
(its positions end near -0.26), so every model would have to extrapolate to it."""


def gains_speed(obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """MountainCar: the car's speed reaches `SPEED` at some step (it starts at rest)."""
    return (np.abs(obs[..., 1]) >= SPEED).any(-1)


def pole_up(obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """InvertedPendulum: the angle stays within the env's own 0.2 rad limit at every step
    (a real episode that ended there is padded with its last, fallen state)."""
    return (np.abs(obs[..., 1]) <= 0.2).all(-1)


def at_target(obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """Reacher: the fingertip is within 2 cm of the target at the last step."""
    return np.linalg.norm(obs[..., -1, 8:10], axis=-1) <= 0.02


def upright_at_end(obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """Pendulum: within 0.3 rad of upright (cos theta >= cos 0.3) for the last 10 steps."""
    return (obs[..., -10:, 0] >= np.cos(0.3)).all(-1)


TIP_LIMIT = 1.0
"""InvertedDoublePendulum-v5 ends an episode where its tip's height falls to 1 m or below
(both poles 0.6 m: 1.2 m upright)."""


def tip_down(obs: np.ndarray) -> np.ndarray:
    """InvertedDoublePendulum: ``[...]`` True where a state ``obs [..., S]`` ends the
    episode, its tip at `TIP_LIMIT` or below (the env's own rule)."""
    c1, s1, c2, s2 = obs[..., 3], obs[..., 1], obs[..., 4], obs[..., 2]
    return 0.6 * c1 + 0.6 * (c1 * c2 - s1 * s2) <= TIP_LIMIT


def tip_up(obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """InvertedDoublePendulum: the tip stays above `TIP_LIMIT` at every step (a real
    episode that ended is padded with its fallen state)."""
    return ~tip_down(obs).any(-1)


HEALTHY = {"Hopper-v5": ((0.7, math.inf), 0.2), "Walker2d-v5": ((0.8, 2.0), 1.0)}
"""Gymnasium's own healthy ranges (their defaults, checked against the envs by the tests):
the torso's height within ``(low, high)`` and its pitch within ``+-angle``; outside them the
env ends the episode (Hopper also bounds every other state by 100, which its clipped
velocities and its joints never reach upright)."""


def unhealthy(obs: np.ndarray, env_id: str) -> np.ndarray:
    """Hopper, Walker2d: ``[...]`` True where a state ``obs [..., S]`` ends the episode
    (`HEALTHY`; ``obs[..., 0]`` the torso's height, ``obs[..., 1]`` its pitch)."""
    (low, high), angle = HEALTHY[env_id]
    z, pitch = obs[..., 0], obs[..., 1]
    return ~((z > low) & (z < high) & (np.abs(pitch) < angle))


def healthy(obs: np.ndarray, actions: np.ndarray, env_id: str) -> np.ndarray:
    """Hopper, Walker2d: healthy at every step (a real episode that ended is padded with
    its fallen state)."""
    return ~unhealthy(obs, env_id).any(-1)


# ---------------------------------------------------------------------------------------
# Rows


@dataclass(frozen=True)
class Row:
    """One benchmark row: an env, its hidden factor, the agent, the criterion, the horizon."""

    name: str
    """Short id (``--rows``)."""
    env_id: str
    """The Gymnasium id, made as it ships (up to `env_kwargs`)."""
    controller: str
    """The agent in words."""
    law: Callable[[Tensor], Tensor]
    """The agent's control law ``obs [K, S] -> a [K, A]``."""
    noise: float
    """The agent's own action noise std."""
    success: cp.Criterion
    """What the forecasts and the real runs are scored on."""
    horizon: int
    """``T``, steps of a forecast and of a real run."""
    hidden: type[HiddenFactor] | None = None
    """The wrapper adding the hidden per-episode factor, if any."""
    factor_range: tuple[float, float] = (0.0, 0.0)
    """The factor's U(low, high)."""
    ends: Callable[[np.ndarray], np.ndarray] | None = None
    """The env's own rule for ending an episode, ``obs [..., S] -> bool [...]``, where it
    ends one before the horizon (`ended` holds a forecast there, as a real run is padded)."""
    env_kwargs: tuple[tuple[str, Any], ...] = ()
    """Documented Gymnasium arguments of the env, as ``(name, value)`` pairs, passed to
    ``gym.make``: they hold for the random-action data, the real runs and the forecasts'
    starting states alike, since all of them come from `make_env`."""

    def make_env(self) -> gym.Env:
        """A fresh env of this row."""
        env = gym.make(self.env_id, **dict(self.env_kwargs))
        return env if self.hidden is None else self.hidden(env, *self.factor_range)

    def policy(self) -> NoisyController:
        space = self.make_env().action_space
        return NoisyController(self.controller, self.law, self.noise, (space.low, space.high))

    def factors(self, seeds: np.ndarray) -> np.ndarray | None:
        """``[...]`` the hidden factor each reset seed draws (None without one)."""
        if self.hidden is None:
            return None
        return np.vectorize(self.make_env().draw)(seeds)

    def hidden_text(self) -> str:
        if self.hidden is None:
            return "none"
        what = {HiddenActionNoise: "action noise std (x half range)", HiddenStrength: "strength"}
        low, high = self.factor_range
        return f"{what.get(self.hidden, self.hidden.__name__)} ~ U({low:g}, {high:g})"


SPEED_UP = cp.Criterion(
    "speed", gains_speed, f"the car's speed reaches {SPEED:g} (|velocity|) in time"
)
POLE = cp.Criterion("up", pole_up, "the pole stays within 0.2 rad of upright throughout")
REACH = cp.Criterion("reach", at_target, "the fingertip is within 2 cm of the target at the end")
UPRIGHT = cp.Criterion(
    "upright", upright_at_end, "the pendulum is within 0.3 rad of upright over the last 10 steps"
)

TIP_UP = cp.Criterion("up", tip_up, "the tip stays above 1 m (the env's own end) throughout")
HOPPER_UP = cp.Criterion(
    "healthy",
    partial(healthy, env_id="Hopper-v5"),
    "the hopper stays healthy (height > 0.7, |pitch| < 0.2: the env's own end) throughout",
)
WALKER_UP = cp.Criterion(
    "healthy",
    partial(healthy, env_id="Walker2d-v5"),
    "the walker stays healthy (height in (0.8, 2), |pitch| < 1: the env's own end) throughout",
)

START_SPREAD = (("reset_noise_scale", 0.2),)
"""InvertedPendulum's starts: every joint position and velocity ~ U(-0.2, 0.2) (Gymnasium's
``reset_noise_scale``, 0.01 by default, where all starts are nearly one): the pole starts
anywhere within the env's own 0.2 rad limit, so the starts differ in their true probability.
The random-action data of those rows starts from the same distribution."""

# Each controller's noise and each horizon were picked by a small sweep of the real env alone
# (no model), so that between 20% and 80% of the episodes succeed and at least a quarter of
# the starts are uncertain; the Rows table of every run shows both. A hidden factor's range
# was picked so that success clearly depends on it (its "factor low / high" column).
# The falling rows' sweep (2026-12-22, 40 starts x 10 re-runs each): idpend's LQR held every
# start up at noise 0.1 and the default start spread (0.1); at 0.2 and 0.3 spread 65% succeed,
# 62% uncertain (noise 0.3: 13%). Hopper's PD law at 0.2 spread: noise 0.4 42% (75%
# uncertain), 0.6 26%; at 0.1 spread noise 0.4 62% but nearly every start alike (oracle 0.203,
# base rate 0.234). hopper-noise: a hidden strength U(0.2, 1) barely mattered (55% / 68%
# below / above its median); a hidden action noise U(0, 0.5) 81% / 49%, U(0, 0.8) 73% / 26%.
# Walker2d stands on two feet through noise 0.5 at 0.3 spread (95%) and through a hidden
# strength down to 0.1; at 0.4 spread noise 0.8 over 80 steps 74% succeed, 30% uncertain.
ROWS: dict[str, Row] = {
    r.name: r
    for r in [
        Row(
            name="mountaincar",
            env_id="MountainCarContinuous-v0",
            controller="energy pump 0.1 tanh(v / 0.005), noise std 0.3",
            law=partial(pump, force=0.1),
            noise=0.3,
            success=SPEED_UP,
            horizon=60,
        ),
        Row(
            name="invpend",
            env_id="InvertedPendulum-v5",
            controller="lightly damped linear feedback, noise std 0.3 (of +-3)",
            law=balance,
            noise=0.3,
            success=POLE,
            horizon=60,
            env_kwargs=START_SPREAD,
        ),
        Row(
            name="reacher",
            env_id="Reacher-v5",
            controller="Jacobian-transpose PD (gain 200, damping 0.1), noise std 0.3",
            law=reach,
            noise=0.3,
            success=REACH,
            horizon=40,
        ),
        Row(
            name="pendulum",
            env_id="Pendulum-v1",
            controller="energy swing-up, PD within 37 deg of upright, noise std 1.0 (of +-2)",
            law=swing_up,
            noise=1.0,
            success=UPRIGHT,
            horizon=50,
        ),
        Row(
            name="invpend-noise",
            env_id="InvertedPendulum-v5",
            controller="lightly damped linear feedback, noise std 0.1 (of +-3)",
            law=balance,
            noise=0.1,
            success=POLE,
            horizon=60,
            hidden=HiddenActionNoise,
            factor_range=(0.0, 0.25),
            env_kwargs=START_SPREAD,
        ),
        Row(
            name="pendulum-strength",
            env_id="Pendulum-v1",
            controller="energy swing-up, PD within 37 deg of upright, noise std 0.5 (of +-2)",
            law=swing_up,
            noise=0.5,
            success=UPRIGHT,
            horizon=50,
            hidden=HiddenStrength,
            factor_range=(0.4, 1.0),
        ),
        Row(
            name="mountaincar-strength",
            env_id="MountainCarContinuous-v0",
            controller="energy pump 0.3 tanh(v / 0.005), noise std 0.2",
            law=partial(pump, force=0.3),
            noise=0.2,
            success=SPEED_UP,
            horizon=60,
            hidden=HiddenStrength,
            factor_range=(0.1, 1.0),
        ),
        # robots that fall (issue 33): their episodes end where they fall, a few steps
        # into random actions, and success is not falling, by the env's own rule
        Row(
            name="idpend",
            env_id="InvertedDoublePendulum-v5",
            controller="LQR about upright, noise std 0.2 (of +-1)",
            law=double_balance,
            noise=0.2,
            success=TIP_UP,
            horizon=60,
            ends=tip_down,
            env_kwargs=(("reset_noise_scale", 0.3),),
        ),
        Row(
            name="hopper",
            env_id="Hopper-v5",
            controller="PD hold of the joints (kp 1, kd 0.1), noise std 0.4 (of +-1)",
            law=partial(stand, joints=3, kp=1.0, kd=0.1),
            noise=0.4,
            success=HOPPER_UP,
            horizon=60,
            ends=partial(unhealthy, env_id="Hopper-v5"),
            env_kwargs=(("reset_noise_scale", 0.2),),
        ),
        Row(
            name="hopper-noise",
            env_id="Hopper-v5",
            controller="PD hold of the joints (kp 1, kd 0.1), noise std 0.1 (of +-1)",
            law=partial(stand, joints=3, kp=1.0, kd=0.1),
            noise=0.1,
            success=HOPPER_UP,
            horizon=60,
            hidden=HiddenActionNoise,
            factor_range=(0.0, 0.8),
            ends=partial(unhealthy, env_id="Hopper-v5"),
            env_kwargs=(("reset_noise_scale", 0.2),),
        ),
        Row(
            name="walker",
            env_id="Walker2d-v5",
            controller="PD hold of the joints (kp 1, kd 0.1), noise std 0.8 (of +-1)",
            law=partial(stand, joints=6, kp=1.0, kd=0.1),
            noise=0.8,
            success=WALKER_UP,
            horizon=80,
            ends=partial(unhealthy, env_id="Walker2d-v5"),
            env_kwargs=(("reset_noise_scale", 0.4),),
        ),
    ]
}
"""The benchmark's rows by name."""
