"""Tasks: an env variant, its starting-state distribution and horizon, the success
criterion and other outcomes, and the agents that can attempt it.

Thresholds come from the env's `Params`; nothing here restates a constant.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from competency.envs import CARTPOLE_ID, PUSHER_ID, make_batched, register_envs
from competency.envs.cartpole import CartPoleParams, within_bounds
from competency.envs.pusher import PusherParams, check_target
from competency.errors import InputError, unknown
from competency.models.base import WorldModel
from competency.outcomes import Criterion, Outcome
from competency.policies import CartPoleLQR, Policy
from competency.policies.mpc import DEFAULT_SIGMA, MPCConfig, MPCPolicy, Reward
from competency.types import Params

PLANNING_AGENTS = frozenset({"mpc"})
"""Agents that need a planning model."""


class AgentSizes(Protocol):
    """What a run's sizes say of its agent: a `competency.presets.Preset` is one (a task
    needs only these two of its fields, not the configuration layer)."""

    @property
    def agent(self) -> str | None:
        """The agent to assess where the task has it (None: the task's first)."""
        ...

    @property
    def mpc(self) -> MPCConfig:
        """The planner's settings of a planning agent."""
        ...


@dataclass(frozen=True)
class Task:
    """What the agent is asked to do, and how its outcomes are judged.

    Attributes:
        name: the variant's id (``"cartpole-stochastic"``).
        env_id: the Gymnasium id.
        env_kwargs: keyword arguments of ``gym.make`` for this variant.
        horizon: ``T``, steps of an episode.
        dt: seconds per step.
        success: the criterion whose probability the evaluation scores (Brier).
        outcomes: numeric outcomes users can ask about.
        agents: agent name -> factory ``(task, planner, options) -> Policy``; the first is
            the default. ``planner`` is a planning `WorldModel` for agents that need one
            (MPC), ``options`` the agent's config (an `MPCConfig`) or None for its defaults.
        reward: ``reward(states[k, M, H, S], actions[k, M, H, A], **params) -> [k, M, H]``
            torch per-step rewards for a planner (task parameters arrive ``[k, 1, 1, P]``).
        check_params: refuses task parameters the task cannot hold (a target outside the
            arena) with a one-line error; returns them checked.
        planner_sigma: the planner's sampling std where its config leaves it open
            (PDDM's 0.9 suits CartPole; the Pusher's gear-200 arm needs gentler candidates).
        summary: one line for help texts.
        standards: what the reports score the self-confidence of one instance's outcomes
            against (`competency.outcomes.parse_standard`, FaMSeC's outcome assessment).
        state_names: each state dimension's name and unit, for maps and their rules
            (``s[i]`` where missing).
    """

    name: str
    env_id: str
    env_kwargs: dict[str, Any]
    horizon: int
    dt: float
    success: Criterion
    outcomes: tuple[Outcome, ...]
    agents: dict[str, Callable[[Task, WorldModel | None, Any], Policy]] = field(
        default_factory=dict
    )
    reward: Reward | None = None
    check_params: Callable[[Params], Params] | None = None
    planner_sigma: float = DEFAULT_SIGMA
    summary: str = ""
    standards: tuple[str, ...] = ()
    state_names: tuple[str, ...] = ()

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
        return self.agents[name](self, planner, self.agent_config(name, options))

    def agent_name(self, preset: AgentSizes, name: str | None = None) -> str:
        """The agent a run with ``preset`` assesses: ``name``, else the preset's (where this
        task has it), else the task's first. Every command decides it here."""
        if name is None:
            name = preset.agent if preset.agent in self.agents else next(iter(self.agents))
        if name not in self.agents:
            raise unknown(f"agent for {self.name}", name, self.agents)
        return name

    def agent_config(self, name: str, options: Any = None) -> Any:
        """The config agent ``name`` runs with: for a planning agent ``options`` (default
        `MPCConfig()`) with the sampling std this task fills in where it is left open."""
        if name not in PLANNING_AGENTS:
            return options
        options = options or MPCConfig()
        return options if options.sigma is not None else replace(options, sigma=self.planner_sigma)

    def build_agent(
        self, preset: AgentSizes, planner: WorldModel | None = None, name: str | None = None
    ) -> Policy:
        """The agent of a run with ``preset`` (`agent_name`), with the preset's planner
        settings if it plans; ``planner`` is its planning model."""
        name = self.agent_name(preset, name)
        return self.make_agent(name, planner, preset.mpc if name in PLANNING_AGENTS else None)

    def instances(self, seeds: np.ndarray | list[int]) -> tuple[np.ndarray, Params]:
        """The starting states ``[K, S]`` and task parameters (name -> ``[K, P]``) that the
        reset seeds ``[K]`` draw (the instances of an evaluation)."""
        seeds = np.asarray(seeds, dtype=np.int64)
        if seeds.ndim != 1 or len(seeds) == 0 or seeds.min() < 0 or seeds.max() >= 2**32:
            raise InputError("instances are reset seeds in [0, 2^32)")
        batch = make_batched(self.make_env(), len(seeds))
        return batch.reset(seeds), batch.task_params()

    @property
    def outcome_map(self) -> dict[str, Outcome]:
        return {o.name: o for o in self.outcomes}


def _mpc_agent(task: Task, planner: WorldModel | None, options: MPCConfig | None) -> MPCPolicy:
    if planner is None:
        raise InputError("the mpc agent needs a planning model (a trained rnn: --planner)")
    if planner.info.env_id != task.env_id:
        raise InputError(
            f"the planning model is of {planner.info.env_id}, the task runs {task.env_id}"
        )
    if task.reward is None:
        raise InputError(f"the mpc agent plans with the task's reward; {task.name} has none")
    return MPCPolicy(planner, task.reward, task.agent_config("mpc", options))


@dataclass(frozen=True)
class UprightReward:
    """CartPole's planner reward, ``[..., H]`` per step of ``states [..., H, 4]``: upright
    and centred while inside the thresholds, 0 from the first step outside (the episode
    has failed)."""

    params: CartPoleParams = field(default_factory=CartPoleParams)
    angle: float = 0.5
    """Weight of the squared angle, in units of the angle threshold."""
    position: float = 0.1
    """Weight of the squared cart position, in units of the track's half-length."""

    def __call__(self, states: Tensor, actions: Tensor) -> Tensor:
        p = self.params
        x, theta = states[..., 0], states[..., 2]
        inside = (x.abs() <= p.x_threshold) & (theta.abs() <= p.theta_threshold)
        alive = torch.cumprod(inside.to(states.dtype), -1)
        tilt = self.angle * (theta / p.theta_threshold) ** 2
        return alive * (1 - tilt - self.position * (x / p.x_threshold) ** 2)


@dataclass(frozen=True)
class PushReward:
    """The Pusher's planner reward, ``[k, M, H]`` for ``states [k, M, H, 12]`` and ``target
    [k, 1, 1, 2]``: the ball near the target, the fingertip near the ball, the ball slow
    once near the target, and a torque cost (without it the planner keeps the elbow pressed
    into its limit; see docs/tasks.md, Agents)."""

    params: PusherParams = field(default_factory=PusherParams)
    to_ball: float = 0.2
    """Weight of the fingertip's distance to the ball, per metre of the ball's to the target."""
    slow: float = 0.1
    """Weight of the ball's speed near the target."""
    torque: float = 0.1
    """Weight of the squared torques."""

    def __call__(self, states: Tensor, actions: Tensor, target: Tensor) -> Tensor:
        p = self.params
        ball, tip, vel = states[..., 8:10], states[..., 0:2], states[..., 10:12]
        to_target = torch.linalg.vector_norm(ball - target, dim=-1)
        to_ball = torch.linalg.vector_norm(tip - ball, dim=-1)
        slow = torch.linalg.vector_norm(vel, dim=-1) * torch.exp(-to_target / p.success_radius)
        return -(
            to_target
            + self.to_ball * to_ball
            + self.slow * slow
            + self.torque * (actions**2).sum(-1)
        )


def _cartpole_task(name: str, action_noise: tuple[float, float], summary: str) -> Task:
    p = CartPoleParams()
    seconds = p.horizon * p.tau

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
        dt=p.tau,
        success=Criterion(
            "upright", upright, f"the pole stays up and the cart on the track for {seconds:.1f} s"
        ),
        outcomes=(Outcome("time_upright", time_upright, "s", "time the pole stays upright"),),
        agents={"lqr": lambda task, planner, options: CartPoleLQR(p, options), "mpc": _mpc_agent},
        reward=UprightReward(p),
        summary=summary,
        standards=(f"time_upright>={0.75 * seconds:g}",),
        state_names=(
            "cart position (m)",
            "cart velocity (m/s)",
            "pole angle (rad)",
            "pole angular velocity (rad/s)",
        ),  # fmt: skip
    )


def _first_time(hit: np.ndarray, dt: float) -> np.ndarray:
    """``[...]`` seconds to the first True of ``hit [..., T+1]``; inf where there is none."""
    return np.where(hit.any(-1), np.argmax(hit, -1) * dt, np.inf)


def _segment_distance(point: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from ``point [..., 2]`` to the segment ``a``-``b`` (``[..., 2]`` each)."""
    ab, ap = b - a, point - a
    u = np.clip((ap * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    return np.linalg.norm(ap - u[..., None] * ab, axis=-1)


def _pusher_task(
    name: str, action_noise: tuple[float, float], strength: tuple[float, float], summary: str
) -> Task:
    """The Pusher task of `competency.envs.pusher`: push the ball to the target and stop it
    there. The observation is ``[tip x, y, cos q0, sin q0, q0', cos q1, sin q1, q1', ball x,
    y, x', y']``; the target is the task parameter ``target [K, 2]``."""
    p = PusherParams()
    seconds, dt = p.horizon * p.dt, p.dt

    def at_target(obs: np.ndarray, target: np.ndarray) -> np.ndarray:
        """``[..., T+1]`` the ball within ``success_radius`` of the target and slower than
        ``success_speed``."""
        near = np.linalg.norm(obs[..., 8:10] - target, axis=-1) <= p.success_radius
        return near & (np.linalg.norm(obs[..., 10:12], axis=-1) <= p.success_speed)

    def reaches(obs: np.ndarray, actions: np.ndarray, target: np.ndarray) -> np.ndarray:
        """``[...]`` the ball rests at the target at some step of the episode."""
        return at_target(obs, target).any(-1)

    def time_to_target(obs: np.ndarray, actions: np.ndarray, target: np.ndarray) -> np.ndarray:
        """``[...]`` seconds until the ball first rests at the target (inf: never)."""
        return _first_time(at_target(obs, target), dt)

    def stuck_time(obs: np.ndarray, actions: np.ndarray, **_: np.ndarray) -> np.ndarray:
        """``[...]`` seconds the elbow spends within ``stuck_margin`` of its joint limit,
        where the arm folds onto itself and its torque cannot bend it further."""
        elbow = np.abs(np.arctan2(obs[..., 1:, 6], obs[..., 1:, 5]))
        return (elbow >= p.elbow_limit - p.stuck_margin).sum(-1) * dt

    def first_contact(obs: np.ndarray, actions: np.ndarray, **_: np.ndarray) -> np.ndarray:
        """``[...]`` seconds to the first step at which the ball touches the arm (its centre
        within ball radius + arm radius + 5 mm of either link; inf: never)."""
        ball = obs[..., 8:10]
        elbow = p.link * obs[..., 2:4]
        gap = np.minimum(
            _segment_distance(ball, np.zeros_like(elbow), elbow),
            _segment_distance(ball, elbow, obs[..., 0:2]),
        )
        return _first_time(gap <= p.ball_radius + p.arm_radius + 0.005, dt)

    def max_speed(obs: np.ndarray, actions: np.ndarray, **_: np.ndarray) -> np.ndarray:
        """``[...]`` the ball's top speed in the episode, m/s."""
        return np.linalg.norm(obs[..., 10:12], axis=-1).max(-1)

    return Task(
        name=name,
        env_id=PUSHER_ID,
        env_kwargs={"action_noise": action_noise, "strength": strength},
        horizon=p.horizon,
        dt=p.dt,
        success=Criterion(
            "reaches",
            reaches,
            f"the ball comes to rest within {100 * p.success_radius:.0f} cm of the target "
            f"within {seconds:.0f} s",
        ),
        outcomes=(
            Outcome("time_to_target", time_to_target, "s", "time for the ball to reach the target"),
            Outcome("stuck_time", stuck_time, "s", "time the elbow is stuck at its limit"),
            Outcome("first_contact", first_contact, "s", "time of the first arm-ball contact"),
            Outcome("max_speed", max_speed, "m/s", "the ball's top speed"),
        ),
        agents={"mpc": _mpc_agent},
        reward=PushReward(p),
        check_params=lambda params: {
            **params,
            "target": check_target(params["target"], p).astype(np.float32),
        },
        planner_sigma=0.3,  # gentler candidates for the gear-200 arm (docs/tasks.md, Agents)
        summary=summary,
        standards=(f"time_to_target<={seconds / 2:g}",),
        state_names=(
            "fingertip x (m)",
            "fingertip y (m)",
            "cos upper arm",
            "sin upper arm",
            "upper arm rate (rad/s)",
            "cos lower arm",
            "sin lower arm",
            "lower arm rate (rad/s)",
            "ball x (m)",
            "ball y (m)",
            "ball x velocity (m/s)",
            "ball y velocity (m/s)",
        ),  # fmt: skip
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
        _pusher_task("pusher-deterministic", (0.0, 0.0), (1.0, 1.0), "Pusher, no noise"),
        _pusher_task(
            "pusher-stochastic",
            (0.0, 0.2),
            (1.0, 1.0),
            "Pusher, action noise std 0-20% of the action range per episode",
        ),
        _pusher_task(
            "pusher-partially-observable",
            (0.0, 0.0),
            (0.5, 1.0),
            "Pusher, arm strength 50-100% per episode, never observed",
        ),
    )
}
"""Task variants by name."""

ENVIRONMENTS: dict[str, tuple[str, ...]] = {
    "CartPole": ("cartpole-deterministic", "cartpole-stochastic"),
    "Pusher": ("pusher-deterministic", "pusher-stochastic", "pusher-partially-observable"),
}
"""The paper's two environments and their variants, in table order."""

VARIANTS: tuple[str, ...] = tuple(v for vs in ENVIRONMENTS.values() for v in vs)
"""The paper's five variants (`competency reproduce`)."""


def get_task(name: str) -> Task:
    """The task variant ``name``, or an error listing the variants."""
    if name not in TASKS:
        raise unknown("variant", name, TASKS)
    return TASKS[name]
