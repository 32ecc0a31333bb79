"""The Policy protocol and adapters: any function, a torch module.

A policy acts on a batch of K states at once, as torch tensors on one device:
``reset(s0[K, S], task) -> carry`` and ``act(carry, obs[K, S]) -> (carry, a[K, A])``.
The carry holds whatever the policy remembers (an MPC planner's warm start and its planning
model's hidden state); stateless policies carry ``None``. A policy whose actions are a
fixed function of its inputs may say so with ``deterministic = True``; forecasting then
steps a deterministic model once per instance instead of N times.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch
from torch import Tensor

from competency.errors import InputError
from competency.types import takes_keyword, task_only


@runtime_checkable
class Policy(Protocol):
    """An agent acting on K states at once."""

    def reset(self, s0: Tensor, task: Any = None) -> Any:
        """The carry for K episodes starting at ``s0 [K, S]``. A policy that samples may
        also take ``generator=`` (a ``torch.Generator``): forecasts and rollouts pass
        their own streams to it."""
        ...

    def act(self, carry: Any, obs: Tensor) -> tuple[Any, Tensor]:
        """Actions ``[K, A]`` for observations ``obs [K, S]``, and the next carry."""
        ...


def reset_policy(policy: Policy, s0: Tensor, task: Any, generator: torch.Generator) -> Any:
    """``policy.reset``, handing a sampling stream to policies that take one (MPC); ``task``
    without the env's simulator snapshot (`competency.types.SIM_STATE`), which no agent sees."""
    if isinstance(task, dict):
        task = task_only(task)
    if takes_keyword(policy.reset, "generator"):
        return policy.reset(s0, task, generator=generator)
    return policy.reset(s0, task)


def check_actions(a: Any, K: int, like: Tensor, source: str, finite: bool = True) -> Tensor:
    """``a`` as a float32 tensor ``[K, A]`` on ``like``'s device, or a one-line error.

    ``finite=False`` skips the NaN check, which would synchronise a GPU at every step;
    the caller then checks the whole trajectory once."""
    t = torch.as_tensor(np.asarray(a, dtype=np.float32) if not isinstance(a, Tensor) else a)
    if t.ndim == 1 and len(t) == K:
        t = t[:, None]
    if t.ndim != 2 or t.shape[0] != K:
        raise InputError(f"{source} returned actions of shape {list(t.shape)}; expected [{K}, A]")
    if finite and not torch.isfinite(t).all():
        if not torch.isfinite(like).all():  # its input went bad first: a forecast's states
            raise InputError(
                f"{source} was given NaN or inf states (a world model's forecast went bad) "
                "and returned NaN or inf actions"
            )
        raise InputError(f"{source} returned NaN or inf actions")
    return t.to(like.device, torch.float32)


class CallablePolicy:
    """A stateless policy from a numpy function ``fn(obs[K, S]) -> actions[K, A]``."""

    def __init__(self, fn: Callable[[np.ndarray], Any], name: str | None = None):
        if not callable(fn):
            raise InputError(f"from_callable needs a function, got {type(fn).__name__}")
        self.fn = fn
        self.name = name or getattr(fn, "__name__", "callable")

    def reset(self, s0: Tensor, task: Any = None) -> None:
        return None

    def act(self, carry: None, obs: Tensor) -> tuple[None, Tensor]:
        a = self.fn(obs.detach().cpu().numpy())
        return None, check_actions(a, len(obs), obs, f"policy {self.name!r}")


class TorchPolicy:
    """A stateless policy from a torch module ``obs[K, S] -> actions[K, A]`` (no grad)."""

    def __init__(self, module: torch.nn.Module):
        self.module = module.eval()

    def reset(self, s0: Tensor, task: Any = None) -> None:
        return None

    def act(self, carry: None, obs: Tensor) -> tuple[None, Tensor]:
        with torch.no_grad():
            a = self.module(obs)
        return None, check_actions(a, len(obs), obs, "torch policy")


class SB3Policy:
    """A Stable-Baselines3 model (``model.predict``) as a batched policy.

    SB3 is not imported here: any object with SB3's ``predict(obs, state, episode_start,
    deterministic)`` works. A recurrent model's hidden state travels in the carry.
    """

    def __init__(self, model: Any, deterministic: bool = True):
        if not callable(getattr(model, "predict", None)):
            raise InputError(
                f"from_sb3 needs a Stable-Baselines3 model with .predict, got "
                f"{type(model).__name__}"
            )
        self.model = model
        self.deterministic = deterministic  # SB3's deterministic predict: a fixed function
        self.name = type(model).__name__

    def reset(self, s0: Tensor, task: Any = None) -> tuple[Any, np.ndarray]:
        return None, np.ones(len(s0), bool)

    def act(self, carry: tuple[Any, np.ndarray], obs: Tensor) -> tuple[Any, Tensor]:
        state, start = carry
        a, state = self.model.predict(
            obs.detach().cpu().numpy(),
            state=state,
            episode_start=start,
            deterministic=self.deterministic,
        )
        return (state, np.zeros(len(obs), bool)), check_actions(
            a, len(obs), obs, f"SB3 {self.name}"
        )


def from_callable(fn: Callable[[np.ndarray], Any], name: str | None = None) -> CallablePolicy:
    """Wrap any function from observations ``[K, S]`` to actions ``[K, A]`` (numpy)."""
    return CallablePolicy(fn, name)


def from_sb3(model: Any, deterministic: bool = True) -> SB3Policy:
    """Wrap a Stable-Baselines3 model (PPO, SAC, TD3, ...; ``pip install competency[sb3]``)."""
    return SB3Policy(model, deterministic)


def from_torch(module: torch.nn.Module) -> TorchPolicy:
    """Wrap a torch module mapping observations ``[K, S]`` to actions ``[K, A]``."""
    return TorchPolicy(module)
