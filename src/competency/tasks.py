"""Tasks: an env variant, its starting-state distribution and horizon, the success
criterion and other outcomes, and the agents that can attempt it.

Thresholds come from the env's `Params`; nothing here restates a constant.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from competency.envs import CARTPOLE_ID, register_envs
from competency.envs.cartpole import CartPoleParams, within_bounds
from competency.errors import InputError, unknown
from competency.models.base import WorldModel
from competency.outcomes import Criterion, Outcome
from competency.policies import CartPoleLQR, Policy
from competency.policies.mpc import MPCConfig, MPCPolicy, Reward


@dataclass(frozen=True)
class Task:
    """What the agent is asked to do, and how its outcomes are judged.

    Attributes:
        name: the variant's id (``"cartpole-stochastic"``).
        env_id: the Gymnasium id.
        env_kwargs: keyword arguments of ``gym.make`` for this variant.
        horizon: ``T``, steps of an episode.
        success: the criterion whose probability the evaluation scores (Brier).
        outcomes: numeric outcomes users can ask about.
        agents: agent name -> factory ``(task, planner, options) -> Policy``; the first is
            the default. ``planner`` is a planning `WorldModel` for agents that need one
            (MPC), ``options`` the agent's config (an `MPCConfig`) or None for its defaults.
        reward: ``reward(states[..., H, S], actions[..., H, A]) -> [..., H]`` torch per-step
            rewards for a planner.
        summary: one line for help texts.
    """

    name: str
    env_id: str
    env_kwargs: dict[str, Any]
    horizon: int
    success: Criterion
    outcomes: tuple[Outcome, ...]
    agents: dict[str, Callable[[Task, WorldModel | None, Any], Policy]] = field(
        default_factory=dict
    )
    reward: Reward | None = None
    summary: str = ""

    def make_env(self) -> gym.Env:
        """A fresh env of this variant."""
        register_envs()
        return gym.make(self.env_id, **self.env_kwargs)

    def make_agent(
        self, name: str | None = None, planner: WorldModel | None = None, options: Any = None
    ) -> Policy:
        """The agent ``name`` (default: the task's first agent).

        Args:
            name: a key of ``agents``.
            planner: the planning model of agents that plan (``"mpc"``).
            options: the agent's config (`MPCConfig` for ``"mpc"``); None for defaults.
        """
        name = name or next(iter(self.agents))
        if name not in self.agents:
            raise unknown(f"agent for {self.name}", name, self.agents)
        return self.agents[name](self, planner, options)

    @property
    def outcome_map(self) -> dict[str, Outcome]:
        return {o.name: o for o in self.outcomes}


PLANNING_AGENTS = frozenset({"mpc"})
"""Agents that need a planning model."""


def _mpc_agent(task: Task, planner: WorldModel | None, options: MPCConfig | None) -> MPCPolicy:
    if planner is None:
        raise InputError("the mpc agent needs a planning model (a trained rnn: --planner)")
    if planner.info.env_id != task.env_id:
        raise InputError(
            f"the planning model is of {planner.info.env_id}, the task runs {task.env_id}"
        )
    assert task.reward is not None
    return MPCPolicy(planner, task.reward, options)


def _cartpole_task(name: str, action_noise: tuple[float, float], summary: str) -> Task:
    p = CartPoleParams()
    seconds = p.horizon * p.tau

    def upright_reward(states: Tensor, actions: Tensor) -> Tensor:
        """``[..., H]`` per-step reward of ``states [..., H, 4]``: upright and centred while
        inside the thresholds, 0 from the first step outside (the episode has failed)."""
        x, theta = states[..., 0], states[..., 2]
        inside = (x.abs() <= p.x_threshold) & (theta.abs() <= p.theta_threshold)
        alive = torch.cumprod(inside.to(states.dtype), -1)
        return alive * (1 - 0.5 * (theta / p.theta_threshold) ** 2 - 0.1 * (x / p.x_threshold) ** 2)

    def upright(obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """``[...]`` every state of ``obs [..., T+1, 4]`` within the thresholds."""
        return within_bounds(obs, p).all(-1)

    def time_upright(obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """``[...]`` seconds until the last state before the first one outside the
        thresholds; T*tau when none is outside (a fall at the last step reads (T-1)*tau)."""
        inside = within_bounds(obs, p)  # [..., T+1]
        last_inside = np.where(
            inside.all(-1), inside.shape[-1] - 1, np.maximum(np.argmin(inside, -1) - 1, 0)
        )
        return last_inside * p.tau

    return Task(
        name=name,
        env_id=CARTPOLE_ID,
        env_kwargs={"action_noise": action_noise, "terminate": False},
        horizon=p.horizon,
        success=Criterion(
            "upright", upright, f"the pole stays up and the cart on the track for {seconds:.1f} s"
        ),
        outcomes=(Outcome("time_upright", time_upright, "s", "time the pole stays upright"),),
        agents={"lqr": lambda task, planner, options: CartPoleLQR(p, options), "mpc": _mpc_agent},
        reward=upright_reward,
        summary=summary,
    )


TASKS: dict[str, Task] = {
    t.name: t
    for t in (
        _cartpole_task("cartpole-deterministic", (0.0, 0.0), "CartPole, no noise"),
        _cartpole_task(
            "cartpole-stochastic",
            (0.0, 0.2),
            "CartPole, action noise std 0-20% of the action range per episode",
        ),
    )
}
"""Task variants by name."""


def get_task(name: str) -> Task:
    """The task variant ``name``, or an error listing the variants."""
    if name not in TASKS:
        raise unknown("variant", name, TASKS)
    return TASKS[name]
