"""Real worlds: our Gymnasium environments and one batched way to step any env.

`BatchedEnv` is what `collect` and `rollout` drive. Our envs provide a native vectorised
twin through ``env.unwrapped.batched(K)``; any other Gymnasium env with Box spaces is
stepped as K copies (`GymBatch`), which can restart MuJoCo and classic-control envs from
the simulator snapshots it records at reset (`competency.envs.restore`).
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from competency.envs.batch import BatchBase
from competency.envs.cartpole import CartPoleBatch, CartPoleContinuousEnv, CartPoleParams
from competency.envs.pusher import PusherEnv, PusherParams
from competency.envs.restore import SIM_STATE, mechanism, restore, snapshot
from competency.errors import InputError, UnknownNameError
from competency.types import Params

__all__ = [
    "BatchedEnv",
    "CartPoleBatch",
    "CartPoleContinuousEnv",
    "CartPoleParams",
    "EnvLike",
    "GymBatch",
    "PusherEnv",
    "PusherParams",
    "SIM_STATE",
    "as_env",
    "env_id",
    "env_config",
    "make_batched",
    "register_envs",
]

CARTPOLE_ID = "competency/CartPoleContinuous-v0"
PUSHER_ID = "competency/Pusher-v0"

EnvLike = str | gym.Env | Callable[[], gym.Env]
"""A Gymnasium id, an Env instance, or a factory returning one."""


def register_envs() -> None:
    """Register our environments with Gymnasium (idempotent; done on ``import competency``)."""
    if CARTPOLE_ID not in gym.registry:
        gym.register(  # entry points as strings, so that a spec serialises (Minari's does)
            CARTPOLE_ID,
            entry_point="competency.envs.cartpole:CartPoleContinuousEnv",
            max_episode_steps=CartPoleParams().horizon,
        )
    if PUSHER_ID not in gym.registry:
        gym.register(
            PUSHER_ID,
            entry_point="competency.envs.pusher:PusherEnv",
            max_episode_steps=PusherParams().horizon,
        )


class BatchedEnv(Protocol):
    """K episodes stepped together.

    ``reset(seeds [K], states [K, S] | None, params | None) -> obs [K, S]``;
    ``step(actions [K, A]) -> (obs [K, S], done [K])``; ``task_params()`` the episodes' task
    parameters, name -> ``[K, P]`` (``{}`` for an env without any). After ``done`` the caller
    ignores that row.
    """

    num_envs: int
    state_dim: int
    action_dim: int

    def reset(
        self,
        seeds: np.ndarray,
        states: np.ndarray | None = None,
        params: dict[str, np.ndarray] | None = None,
    ) -> np.ndarray: ...

    def task_params(self) -> dict[str, np.ndarray]: ...

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


@runtime_checkable
class Vectorised(Protocol):
    """An env with a native vectorised twin (ours), which `make_batched` steps in place of
    copies of the env."""

    def batched(self, num_envs: int) -> BatchedEnv: ...


@runtime_checkable
class Configured(Protocol):
    """An env that states the settings that recreate it (ours; `env_config`)."""

    def config(self) -> dict[str, Any]: ...


def _box_dims(env: gym.Env) -> tuple[int, int]:
    obs, act = env.observation_space, env.action_space
    if not (
        isinstance(obs, gym.spaces.Box)
        and isinstance(act, gym.spaces.Box)
        and len(obs.shape) == 1
        and len(act.shape) == 1
    ):
        raise InputError(
            f"competency needs 1-D Box observation and action spaces, got {obs} and {act}"
        )
    return obs.shape[0], act.shape[0]


class GymBatch(BatchBase):
    """K copies of any Gymnasium env with 1-D Box spaces, stepped one by one.

    Where the env can be restored (MuJoCo's ``set_state`` or a classic ``state``,
    `competency.envs.restore`), each reset records the episodes' simulator snapshots as the
    task parameter `SIM_STATE` ``[K, P]``, which `run_batched` keeps in
    ``Trajectories.params``. A reset given those snapshots (and the starting ``states``
    they belong to) seeds each copy with its own seed, so that every wrapper draws its
    hidden factors afresh, then restores the snapshot and checks that the observation is
    the given state. Without snapshots, ``states`` are restored directly where the
    observation is the simulator state (MountainCar, InvertedPendulum).
    """

    takes = (SIM_STATE,)

    def __init__(self, factory: Callable[[], gym.Env], num_envs: int):
        self.envs = [factory() for _ in range(num_envs)]
        self.num_envs = num_envs
        self.state_dim, self.action_dim = _box_dims(self.envs[0])
        self._low = self.envs[0].action_space.low
        self._high = self.envs[0].action_space.high
        self._obs = np.zeros((num_envs, self.state_dim), np.float32)
        self._done = np.zeros(num_envs, bool)
        self._snapshots: np.ndarray | None = None
        self.name = env_id(self.envs[0])

    def _start(self, seeds: np.ndarray, states: np.ndarray | None, params: Params) -> np.ndarray:
        snaps = params.get(SIM_STATE)
        obs = []
        for k, (env, seed) in enumerate(zip(self.envs, seeds, strict=True)):
            o = env.reset(seed=int(seed))[0]  # the seed's hidden draws, then the given state
            if snaps is not None:
                o = restore(env, snaps[k])
            elif states is not None:
                o = self._restore_observed(env, states[k])
            if states is not None and not np.allclose(o, states[k], rtol=1e-5, atol=1e-6):
                gap = float(np.max(np.abs(np.asarray(o, np.float64) - states[k])))
                raise InputError(
                    f"{self.name} did not restart at the given state (episode {k}'s "
                    f"observation is off by up to {gap:.3g}); do the states and their "
                    "simulator snapshots belong together?"
                )
            obs.append(o)
        self._obs = np.stack(obs).astype(np.float32)
        restorable = mechanism(self.envs[0]) is not None  # a classic env's state exists once reset
        self._snapshots = np.stack([snapshot(e) for e in self.envs]) if restorable else None
        self._done[:] = False
        return self._obs.copy()

    def _restore_observed(self, env: gym.Env, state: np.ndarray) -> np.ndarray:
        """Restore a state given only as an observation: possible where the observation
        is the simulator state itself."""
        size = len(snapshot(env))
        if size != self.state_dim:
            raise InputError(
                f"{self.name} cannot restart from an observation alone (its simulator state "
                f"has {size} numbers, the observation {self.state_dim}); pass the runs' "
                f"{SIM_STATE!r} task parameter (Trajectories.params) with the states"
            )
        return restore(env, state)

    def task_params(self) -> dict[str, np.ndarray]:
        return {} if self._snapshots is None else {SIM_STATE: self._snapshots.copy()}

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        actions = np.clip(actions, self._low, self._high)
        for k, env in enumerate(self.envs):
            if not self._done[k]:
                obs, _, terminated, truncated, _ = env.step(actions[k])
                self._obs[k] = obs
                self._done[k] = terminated or truncated
        return self._obs.astype(np.float32), self._done.copy()


def as_env(env: EnvLike) -> gym.Env:
    """An Env instance from an id, an instance or a factory."""
    if isinstance(env, str):
        register_envs()
        try:
            return gym.make(env)
        except gym.error.Error as e:
            raise UnknownNameError(f"unknown Gymnasium env {env!r}: {e}") from None
    if isinstance(env, gym.Env):
        return env
    if callable(env):
        made = env()
        if not isinstance(made, gym.Env):
            raise InputError(f"the env factory returned {type(made).__name__}, not a gym.Env")
        return made
    raise InputError(f"expected a Gymnasium id, an Env or a factory, got {type(env).__name__}")


def make_batched(env: EnvLike, num_envs: int) -> BatchedEnv:
    """A `BatchedEnv` of ``num_envs`` episodes of ``env`` (native twin where there is one)."""
    if num_envs < 1:
        raise InputError(f"need at least one episode, got {num_envs}")
    instance = as_env(env)
    if isinstance(instance.unwrapped, Vectorised):
        return instance.unwrapped.batched(num_envs)
    if isinstance(env, str):
        factory: Callable[[], gym.Env] = lambda: gym.make(env)  # noqa: E731
    elif isinstance(env, gym.Env):
        factory = (lambda: gym.make(env.spec)) if _remakeable(env) else (lambda: copy.deepcopy(env))
    else:
        factory = env
    return GymBatch(factory, num_envs)


def _remakeable(env: gym.Env) -> bool:
    """Whether ``gym.make(env.spec)`` recreates ``env``: not where a wrapper that does not
    record its constructor arguments wraps it (a user's wrapper); such an env is copied."""
    if env.spec is None:
        return False
    try:
        gym.make(env.spec).close()
    except (gym.error.Error, ValueError, TypeError):
        return False
    return True


def env_id(env: EnvLike) -> str:
    """The Gymnasium id of ``env`` (its class name where it has no spec)."""
    instance = as_env(env)
    if instance.spec is not None:
        return instance.spec.id
    return type(instance.unwrapped).__name__


def env_config(env: EnvLike) -> dict[str, Any]:
    """The env's recreating configuration where it offers one (ours do), else ``{}``."""
    unwrapped = as_env(env).unwrapped
    return unwrapped.config() if isinstance(unwrapped, Configured) else {}
