"""Named results shared by every stage: real or collected `Trajectories` and a `Forecast`.

Shapes: ``E`` episodes, ``B`` instances, ``N`` forecast samples, ``T`` horizon, ``S`` state dim,
``A`` action dim. Arrays are numpy, float32 for states and actions.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from competency.errors import InputError

Params = dict[str, Any]
"""Task parameters of K episodes or instances: name -> ``[K, P]`` array (numpy or torch),
e.g. the Pusher's ``{"target": [K, 2]}``; CartPole has none (``{}``)."""

SIM_STATE = "sim_state"
"""The task parameter holding each episode's simulator snapshot at reset (``[K, P]``
float64), which a Gymnasium env stepped as copies (`competency.envs.GymBatch`) records so
that re-runs can start from the exact simulator state behind an observation. It belongs to
the env, not the task: it travels with the runs and back into ``reset`` but is never given
to criteria, outcomes, rewards or policies (`task_only`)."""


def task_only(params: Params) -> Params:
    """``params`` without the env's own `SIM_STATE`: what criteria and policies receive."""
    return {k: v for k, v in params.items() if k != SIM_STATE}


def check_params(params: Params | None, K: int, what: str = "task parameters") -> Params:
    """``params`` as float32 ``[K, P]`` numpy arrays (the `SIM_STATE` snapshot float64, so a
    restored simulator is exact), or a one-line error naming the bad one."""
    out: Params = {}
    for name, value in (params or {}).items():
        v = np.asarray(value, dtype=np.float64 if name == SIM_STATE else np.float32)
        v = v[:, None] if v.ndim == 1 else v
        if v.ndim != 2 or len(v) != K:
            raise InputError(
                f"{what}: {name!r} must have shape [{K}, P], got {list(np.shape(value))}"
            )
        if not np.all(np.isfinite(v)):
            raise InputError(f"{what}: {name!r} contains NaN or inf")
        out[name] = v
    return out


def missing_params(fn: Any, params: Params) -> list[str]:
    """Names that ``fn(obs, actions, **params)`` requires beyond its first two arguments and
    ``params`` lacks (a Pusher criterion called without the runs' targets)."""
    import inspect

    try:
        signature = inspect.signature(fn)
    except (TypeError, ValueError):
        return []
    kinds = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    required = [
        p.name
        for p in list(signature.parameters.values())[2:]
        if p.kind in kinds and p.default is inspect.Parameter.empty
    ]
    return [name for name in required if name not in params]


def align_params(params: Params, x: Any) -> Params:
    """Each ``[K, P]`` parameter reshaped to broadcast against ``x [K, ..., L, D]``: K, then
    a singleton for every axis between, then P (``[B, 1, 1, 2]`` against ``[B, N, T+1, S]``).

    Criteria, outcomes and planner rewards receive their task parameters shaped so; the
    env's `SIM_STATE` is left out, so a criterion ``fn(obs, actions)`` works on any env."""
    return {
        k: v.reshape(v.shape[0], *([1] * (x.ndim - 2)), v.shape[-1])
        for k, v in task_only(params).items()
    }


class _Dims:
    """The sizes that trajectories read off their last axes, whatever batch axes lead them:
    obs ``[..., T+1, S]`` and actions ``[..., T, A]`` (`Trajectories` and `Forecast`)."""

    obs: np.ndarray
    actions: np.ndarray

    @property
    def horizon(self) -> int:
        """``T``, the steps of each trajectory."""
        return self.actions.shape[-2]

    @property
    def state_dim(self) -> int:
        return self.obs.shape[-1]

    @property
    def action_dim(self) -> int:
        return self.actions.shape[-1]


@dataclass(frozen=True)
class Trajectories(_Dims):
    """A batch of episodes, padded to a common horizon.

    Attributes:
        obs: ``[E, T+1, S]`` observations; an episode that ended early is padded with its
            last observation.
        actions: ``[E, T, A]`` actions taken; padding repeats zeros.
        lengths: ``[E]`` steps each episode really ran (``<= T``).
        meta: what produced them (env id, variant, parameters, seed, versions).
        params: the episodes' task parameters, name -> ``[E, P]`` (the Pusher's target).
    """

    obs: np.ndarray
    actions: np.ndarray
    lengths: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)
    params: Params = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.obs.ndim != 3 or self.actions.ndim != 3:
            raise InputError(
                f"Trajectories need obs [E, T+1, S] and actions [E, T, A], "
                f"got {self.obs.shape} and {self.actions.shape}"
            )
        E, T1, _ = self.obs.shape
        if self.actions.shape[:2] != (E, T1 - 1) or self.lengths.shape != (E,):
            raise InputError(
                f"inconsistent Trajectories: obs {self.obs.shape}, actions "
                f"{self.actions.shape}, lengths {self.lengths.shape}"
            )

    @property
    def n_episodes(self) -> int:
        return self.obs.shape[0]

    def __len__(self) -> int:
        return self.n_episodes

    def subset(self, index: np.ndarray | slice) -> Trajectories:
        """The episodes at ``index`` (an index array or slice), same meta."""
        return Trajectories(
            self.obs[index],
            self.actions[index],
            self.lengths[index],
            self.meta,
            {k: v[index] for k, v in self.params.items()},
        )

    def head(self, steps: int) -> Trajectories:
        """Each episode's first ``steps`` steps (all of it where it is no longer), same
        meta: the episodes as a collection of ``steps`` steps would have recorded them."""
        if steps >= self.horizon:
            return self
        if steps < 1:
            raise InputError(f"the first steps of an episode must be >= 1, got {steps}")
        return Trajectories(
            self.obs[:, : steps + 1],
            self.actions[:, :steps],
            np.minimum(self.lengths, steps),
            self.meta,
            self.params,
        )


@dataclass(frozen=True)
class Forecast(_Dims):
    """N forecast trajectories for each of B instances (Algorithm 1's output).

    Attributes:
        obs: ``[B, N, T+1, S]`` forecast states; ``obs[:, :, 0]`` is the real starting state.
        actions: ``[B, N, T, A]`` the policy's actions on the forecast states.
        model: the world model's kind (``"rvae"``, ``"rnn"``, ``"mlp"``).
        params: the instances' task parameters, name -> ``[B, P]``.
        members: ``[B, N]`` the ensemble member behind each sample (None: one model).
        results: criterion or outcome -> ``[B, N]``, each evaluated on every trajectory
            while it was forecast (``forecast(evaluate=...)``); `competency.met` and
            `competency.values` read them, so they need no trajectories.
        samples: ``N`` where the forecast kept the trajectories of only the first
            ``obs.shape[1]`` samples of each instance (``forecast(keep=...)``).
    """

    obs: np.ndarray
    actions: np.ndarray
    model: str = ""
    params: Params = field(default_factory=dict)
    members: np.ndarray | None = None
    results: dict[Any, np.ndarray] = field(default_factory=dict)
    samples: int | None = None

    @property
    def n_instances(self) -> int:
        return self.obs.shape[0]

    @property
    def n_samples(self) -> int:
        return self.samples if self.samples is not None else self.obs.shape[1]

    @property
    def complete(self) -> bool:
        """Whether every sample's trajectory is kept (not only its `results`)."""
        return self.obs.shape[1] == self.n_samples
