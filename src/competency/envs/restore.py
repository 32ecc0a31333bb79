"""Restarting any Gymnasium env from a simulator snapshot, generically.

The ground truth of an instance needs R re-runs of the agent from the *same* starting state
with *fresh* hidden draws (a wrapper's per-episode noise level). An observation is not
always the simulator's state (Reacher's holds cos and sin of its joint angles, Pendulum's
cos, sin and the angular velocity), so `GymBatch` snapshots the simulator at every reset
and hands the snapshots on as the task parameter `SIM_STATE`. A re-run resets with its own
seed, so that every wrapper draws afresh, and then restores the snapshot underneath them.

Two mechanisms cover Gymnasium's envs without knowing any one of them:

* MuJoCo (``unwrapped.set_state``, ``unwrapped.data``): the snapshot is ``[qpos, qvel]``,
  restored by ``set_state(qpos, qvel)``, which also recomputes the derived quantities.
* Classic control (``unwrapped.state``): the snapshot is that array, assigned back.

The observation after a restore comes from ``unwrapped._get_obs()`` where the env has one,
else from ``unwrapped.state``, passed through the env's `gymnasium.ObservationWrapper` s.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from competency.errors import InputError
from competency.types import SIM_STATE

__all__ = ["SIM_STATE", "mechanism", "observe", "restore", "snapshot"]

MUJOCO, CLASSIC = "mujoco", "classic"
"""The two ways of restoring a simulator (`mechanism`)."""


@runtime_checkable
class MujocoSim(Protocol):
    """What a restore uses of a Gymnasium MuJoCo env: ``data.qpos``, ``data.qvel`` and
    ``set_state(qpos, qvel)``."""

    data: Any

    def set_state(self, qpos: np.ndarray, qvel: np.ndarray) -> None: ...


@runtime_checkable
class ClassicSim(Protocol):
    """What a restore uses of a classic-control env: its ``state`` array."""

    state: Any


@runtime_checkable
class Observes(Protocol):
    """An env that computes its observation from its simulator (MuJoCo's ``_get_obs``)."""

    def _get_obs(self) -> np.ndarray: ...


def _name(env: gym.Env) -> str:
    return env.spec.id if env.spec is not None else type(env.unwrapped).__name__


def mechanism(env: gym.Env) -> str | None:
    """How ``env`` (reset at least once) can be restored: `MUJOCO`, `CLASSIC`, or None
    where it cannot."""
    u = env.unwrapped
    if (
        isinstance(u, MujocoSim)
        and callable(u.set_state)
        and hasattr(u.data, "qpos")
        and hasattr(u.data, "qvel")
    ):
        return MUJOCO
    if isinstance(u, ClassicSim) and u.state is not None:
        if np.asarray(u.state).dtype.kind in "fiu":
            return CLASSIC
    return None


def _require(env: gym.Env) -> str:
    how = mechanism(env)
    if how is None:
        raise InputError(
            f"{_name(env)} cannot be restarted from a given state: its unwrapped env has "
            "neither MuJoCo's set_state nor a state attribute; use reset seeds"
        )
    return how


def snapshot(env: gym.Env) -> np.ndarray:
    """``[P]`` float64 copy of the simulator state of ``env`` as it is now."""
    u = env.unwrapped
    if _require(env) == MUJOCO:
        return np.concatenate([u.data.qpos, u.data.qvel]).astype(np.float64)
    return np.array(u.state, dtype=np.float64).reshape(-1)


def observe(env: gym.Env) -> np.ndarray:
    """``[S]`` the observation of the simulator state of ``env`` as it is now, as its
    wrappers would return it."""
    u = env.unwrapped
    obs = u._get_obs() if isinstance(u, Observes) and callable(u._get_obs) else np.array(u.state)
    chain = []
    while isinstance(env, gym.Wrapper):
        chain.append(env)
        env = env.env
    for wrapper in reversed(chain):  # innermost first, as a step applies them
        if isinstance(wrapper, gym.ObservationWrapper):
            obs = wrapper.observation(obs)
    return np.asarray(obs)


def restore(env: gym.Env, snap: np.ndarray) -> np.ndarray:
    """Set the simulator of ``env`` (just reset) to the snapshot ``snap [P]`` from `snapshot`
    and return its observation ``[S]``; the wrappers keep what their reset drew."""
    u, snap = env.unwrapped, np.asarray(snap, dtype=np.float64).reshape(-1)
    how = _require(env)
    size = len(snapshot(env))
    if len(snap) != size:
        raise InputError(
            f"{_name(env)} has a simulator state of {size} numbers, the snapshot {len(snap)}"
        )
    if how == MUJOCO:
        nq = u.data.qpos.shape[0]
        u.set_state(snap[:nq].copy(), snap[nq:].copy())
    else:
        old = np.asarray(u.state)
        u.state = snap.astype(old.dtype).reshape(old.shape)
    return observe(env)
