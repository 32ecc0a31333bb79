"""A linear-quadratic regulator for CartPole: the task's default agent (fast enough to
assess on a CPU; the paper's MPC agent is `competency.policies.mpc`).

The gain comes from the discrete-time Riccati equation of the dynamics linearised about
the upright equilibrium, by finite differences of the env's own step (one physics path).
The force saturates at +-``force_mag``, so the regulator fails from the wide starting
states: that is what makes its success probability vary across starting conditions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg
import torch
from torch import Tensor

from competency.envs.cartpole import CartPoleParams, cartpole_step


@dataclass(frozen=True)
class LQRConfig:
    """Cost weights of the regulator."""

    q: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    """State cost on (x, x_dot, theta, theta_dot)."""
    r: float = 30.0
    """Cost on the action (in units of the [-1, 1] action)."""


def linearise(params: CartPoleParams, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """``A [4, 4]``, ``B [4, 1]`` of ``s' = A s + B a`` about upright, action in [-1, 1]."""
    zero = np.zeros((1, 4))
    A = np.stack(
        [
            (
                cartpole_step(zero + eps * np.eye(4)[i], np.zeros(1), params)
                - cartpole_step(zero - eps * np.eye(4)[i], np.zeros(1), params)
            )[0]
            / (2 * eps)
            for i in range(4)
        ],
        axis=1,
    )
    f = params.force_mag
    B = (
        (
            cartpole_step(zero, np.array([f * eps]), params)
            - cartpole_step(zero, np.array([-f * eps]), params)
        )[0]
        / (2 * eps)
    )[:, None]
    return A, B


class CartPoleLQR:
    """``a = clip(-K s, -1, 1)`` with the infinite-horizon discrete LQR gain K."""

    name = "lqr"
    deterministic = True

    def __init__(self, params: CartPoleParams | None = None, config: LQRConfig | None = None):
        self.params = params or CartPoleParams()
        self.config = config or LQRConfig()
        A, B = linearise(self.params)
        Q, R = np.diag(self.config.q), np.array([[self.config.r]])
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
        self.gain = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)  # [1, 4]
        self._gain = torch.as_tensor(self.gain, dtype=torch.float32)

    def reset(self, s0: Tensor, task: Any = None) -> None:
        return None

    def act(self, carry: None, obs: Tensor) -> tuple[None, Tensor]:
        if self._gain.device != obs.device or self._gain.dtype != obs.dtype:
            # moved once: a copy from the host at every step would wait on a GPU's queue
            self._gain = self._gain.to(obs.device, obs.dtype)
        return None, (-obs @ self._gain.T).clamp(-1.0, 1.0)
