"""CartPole with a continuous force: the scalar Gymnasium env and its batched twin, one core.

The physics is Gymnasium's ``CartPole-v1`` (same equations, constants and explicit Euler
step); only the action differs: a force ``force_mag * a`` for ``a`` in [-1, 1] instead of
a bang-bang push.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding

from competency.envs.batch import BatchBase
from competency.envs.hidden import NoiseBlocks, config_record, draw, hidden_range
from competency.errors import InputError
from competency.types import Params

NOISE_BLOCK = 256
"""Standard normals drawn at a time per episode, so that the scalar env and the batched twin
consume an episode's random stream identically."""


@dataclass(frozen=True)
class CartPoleParams:
    """Every constant and threshold of CartPole, once.

    The starting-state half-widths ``init_high`` are the task's (Gymnasium's are 0.05 for
    every component): wide enough that the agent's true success probability spreads over
    (0, 1) across starting states (measured in ``tests/test_evaluate.py`` and docs/tasks.md).
    """

    gravity: float = 9.8
    """m/s^2."""
    masscart: float = 1.0
    """kg."""
    masspole: float = 0.1
    """kg."""
    length: float = 0.5
    """Half the pole's length, m (Gymnasium's convention)."""
    force_mag: float = 10.0
    """Force in N at action 1."""
    tau: float = 0.02
    """Seconds per step (explicit Euler)."""
    x_threshold: float = 2.4
    """The cart must stay within +-x_threshold m."""
    theta_threshold: float = 12 * 2 * math.pi / 360
    """The pole must stay within +-12 degrees of upright (radians)."""
    init_high: tuple[float, float, float, float] = (2.0, 2.0, 0.15, 1.0)
    """Starting state uniform in [-init_high, init_high] for (x, x_dot, theta, theta_dot)."""
    horizon: int = 200
    """Steps of an episode (4 s)."""

    @property
    def total_mass(self) -> float:
        return self.masspole + self.masscart

    @property
    def polemass_length(self) -> float:
        return self.masspole * self.length


def cartpole_step(state: np.ndarray, force: np.ndarray, p: CartPoleParams) -> np.ndarray:
    """One Euler step of K carts at once.

    Args:
        state: ``[K, 4]`` float64 (x, x_dot, theta, theta_dot).
        force: ``[K]`` newtons.
        p: physical constants.

    Returns:
        ``[K, 4]`` the next states.
    """
    x, x_dot, theta, theta_dot = state.T
    costheta, sintheta = np.cos(theta), np.sin(theta)
    temp = (force + p.polemass_length * theta_dot**2 * sintheta) / p.total_mass
    thetaacc = (p.gravity * sintheta - costheta * temp) / (
        p.length * (4.0 / 3.0 - p.masspole * costheta**2 / p.total_mass)
    )
    xacc = temp - p.polemass_length * thetaacc * costheta / p.total_mass
    return np.stack(
        [
            x + p.tau * x_dot,
            x_dot + p.tau * xacc,
            theta + p.tau * theta_dot,
            theta_dot + p.tau * thetaacc,
        ],
        axis=1,
    )


def within_bounds(obs: np.ndarray, p: CartPoleParams) -> np.ndarray:
    """``[...]`` bool: the cart and pole inside the thresholds, for obs ``[..., 4]``."""
    return (np.abs(obs[..., 0]) <= p.x_threshold) & (np.abs(obs[..., 2]) <= p.theta_threshold)


class _Episode:
    """One episode's random stream: starting state, hidden noise level, then noise blocks.

    The scalar env and the batched twin both draw through this, in this order, so a reset
    seed fixes an episode whichever of the two runs it.
    """

    def __init__(self, rng: np.random.Generator, p: CartPoleParams, noise: tuple[float, float]):
        self.rng = rng
        high = np.asarray(p.init_high, dtype=np.float64)
        self.s0 = rng.uniform(-high, high)
        self.noise_frac = draw(rng, noise)
        self._noise = NoiseBlocks(rng, NOISE_BLOCK)

    def normal(self) -> float:
        return float(self._noise.next()[0])


class CartPoleContinuousEnv(gym.Env):
    """## Description
    Gymnasium's CartPole (Barto, Sutton and Anderson) with a continuous force: a pole on a
    cart that moves along a frictionless track; the agent pushes the cart left or right.

    ## Action Space
    ``Box(-1, 1, (1,))``: the force is ``force_mag * a`` newtons (10 N at ``a = 1``). With
    ``action_noise`` the force acts on ``clip(a + eps, -1, 1)``, ``eps ~ N(0, (2 f)^2)``:
    Gaussian noise whose std is the fraction ``f`` of the action range (2).

    ## Observation Space
    ``Box(-inf, inf, (4,))``: cart position (m), cart velocity (m/s), pole angle (rad, 0 is
    upright), pole angular velocity (rad/s). Unbounded: with ``terminate=False`` an episode
    runs past the fall and the pole may spin.

    ## Rewards
    +1 for every step with the cart within +-2.4 m and the pole within +-12 degrees.

    ## Starting State
    Uniform in ``[-init_high, init_high]`` of `CartPoleParams` (wider than Gymnasium's 0.05),
    or exactly ``options["state"]`` when given (the hidden noise level is still drawn).

    ## Episode End
    Terminated when the cart or pole leaves the thresholds (unless ``terminate=False``);
    truncated by the registered ``TimeLimit`` at ``CartPoleParams.horizon`` steps.

    ## Arguments
    ``params``: a `CartPoleParams`. ``action_noise``: a fraction, or a ``(low, high)`` range
    from which each episode draws its fraction uniformly and does not show it.
    ``terminate``: end the episode at the fall.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        params: CartPoleParams | None = None,
        action_noise: float | tuple[float, float] = 0.0,
        terminate: bool = True,
        render_mode: str | None = None,
    ):
        self.params = params or CartPoleParams()
        self.noise = hidden_range("action_noise", action_noise, 0.0, 1.0)
        self.terminate = terminate
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, (4,), np.float32)
        self.render_mode = render_mode
        self._episode: _Episode | None = None
        self.state: np.ndarray | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._episode = _Episode(self.np_random, self.params, self.noise)
        state = self._episode.s0
        if options and options.get("state") is not None:
            state = _check_state(options["state"])
        self.state = np.asarray(state, dtype=np.float64)
        return self.state.astype(np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._episode is None or self.state is None:
            raise RuntimeError("call reset() before step()")
        a = float(np.clip(np.asarray(action, dtype=np.float64).reshape(-1)[0], -1.0, 1.0))
        if self._episode.noise_frac > 0:
            a = min(1.0, max(-1.0, a + 2.0 * self._episode.noise_frac * self._episode.normal()))
        force = np.array([self.params.force_mag * a])
        self.state = cartpole_step(self.state[None], force, self.params)[0]
        inside = bool(within_bounds(self.state, self.params))
        obs = self.state.astype(np.float32)
        return obs, float(inside), self.terminate and not inside, False, {}

    def batched(self, num_envs: int) -> CartPoleBatch:
        """The vectorised twin with this env's parameters (used by `collect` and `rollout`)."""
        return CartPoleBatch(num_envs, self.params, self.noise, self.terminate)

    def config(self) -> dict[str, Any]:
        """What recreates this env: recorded in data files and checkpoints."""
        return config_record(self.params, action_noise=self.noise, terminate=self.terminate)


def _check_state(state: Any) -> np.ndarray:
    s = np.asarray(state, dtype=np.float64).reshape(-1)
    if s.shape != (4,) or not np.all(np.isfinite(s)):
        raise InputError(f"a CartPole state is 4 finite numbers, got {np.asarray(state).tolist()}")
    return s


class CartPoleBatch(BatchBase):
    """K CartPole episodes stepped together, identical to K scalar envs with the same seeds.

    Implements the `competency.envs.BatchedEnv` protocol; it takes no task parameters.
    """

    name = "CartPole"

    def __init__(
        self,
        num_envs: int,
        params: CartPoleParams,
        noise: tuple[float, float],
        terminate: bool = True,
    ):
        self.num_envs = num_envs
        self.params = params
        self.noise = noise
        self.terminate = terminate
        self.state_dim, self.action_dim = 4, 1
        self._episodes: list[_Episode] = []
        self._noise = np.zeros((num_envs, NOISE_BLOCK))
        self._i = 0
        self.state = np.zeros((num_envs, 4))

    def _start(self, seeds: np.ndarray, states: np.ndarray | None, params: Params) -> np.ndarray:
        """Each episode drawn from its seed as the scalar env draws it; ``states [K, 4]``
        replace the starting states drawn."""
        self._episodes = [
            _Episode(seeding.np_random(int(s))[0], self.params, self.noise) for s in seeds
        ]
        self.state = np.stack([e.s0 for e in self._episodes])
        if states is not None:
            self.state = np.asarray(states, dtype=np.float64).reshape(self.num_envs, 4).copy()
        self._frac = np.array([e.noise_frac for e in self._episodes])
        self._noisy = np.flatnonzero(self._frac > 0)
        self._i = NOISE_BLOCK
        return self.state.astype(np.float32)

    def task_params(self) -> dict[str, np.ndarray]:
        """CartPole's task has no parameters."""
        return {}

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Apply ``actions [K, 1]``; returns next obs ``[K, 4]`` and done ``[K]``."""
        a = np.clip(np.asarray(actions, dtype=np.float64).reshape(self.num_envs), -1.0, 1.0)
        if len(self._noisy):
            if self._i == NOISE_BLOCK:  # one block per noisy episode, as the scalar env draws
                for k in self._noisy:
                    self._noise[k] = self._episodes[k].rng.standard_normal(NOISE_BLOCK)
                self._i = 0
            a = np.clip(a + 2.0 * self._frac * self._noise[:, self._i], -1.0, 1.0)
            self._i += 1
        self.state = cartpole_step(self.state, self.params.force_mag * a, self.params)
        done = (
            ~within_bounds(self.state, self.params)
            if self.terminate
            else (np.zeros(self.num_envs, bool))
        )
        return self.state.astype(np.float32), done
