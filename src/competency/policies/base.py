"""Adapters from what users bring to the Policy protocol (`competency.agent.Policy`): any
function, a torch module, a Stable-Baselines3 model."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch
from torch import Tensor

from competency.agent import (
    POLICY_PARTS,
    BoundPolicy,
    Policy,
    bind_policy,
    check_actions,
    reset_policy,
)
from competency.errors import InputError

__all__ = [
    "POLICY_PARTS",
    "BoundPolicy",
    "CallablePolicy",
    "Policy",
    "SB3Model",
    "SB3Policy",
    "TorchPolicy",
    "bind_policy",
    "check_actions",
    "from_callable",
    "from_sb3",
    "from_torch",
    "reset_policy",
]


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


@runtime_checkable
class SB3Model(Protocol):
    """What `SB3Policy` needs of a Stable-Baselines3 model."""

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = False,
    ) -> tuple[Any, Any]: ...


class SB3Policy:
    """A Stable-Baselines3 model (``model.predict``) as a batched policy.

    SB3 is not imported here: any object with SB3's ``predict(obs, state, episode_start,
    deterministic)`` works. A recurrent model's hidden state travels in the carry.
    """

    def __init__(self, model: Any, deterministic: bool = True):
        if not isinstance(model, SB3Model) or not callable(model.predict):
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
