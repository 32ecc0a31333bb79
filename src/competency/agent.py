"""The Policy protocol: what an agent is, the one place its optional parts are read
(`bind_policy`), and the check of its actions.

A policy acts on a batch of K states at once, as torch tensors on one device:
``reset(s0[K, S], task) -> carry`` and ``act(carry, obs[K, S]) -> (carry, a[K, A])``.
The carry holds whatever the policy remembers (an MPC planner's warm start and its planning
model's hidden state); stateless policies carry ``None``. It sits on the lowest floor, so
that every module that runs an agent (collection, forecasts, rollouts) reads it the same
way; the adapters and our agents are in `competency.policies`.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch
from torch import Tensor

from competency.errors import ContractError, InputError
from competency.types import task_only

__all__ = [
    "POLICY_PARTS",
    "BoundPolicy",
    "Policy",
    "bind_policy",
    "check_actions",
    "reset_policy",
]


@runtime_checkable
class Policy(Protocol):
    """An agent acting on K states at once: ``reset`` and ``act`` are required.

    Optional parts, declared as attributes (`POLICY_PARTS`; the default in brackets):

    - ``name: str`` [the class's name]: how runs and reports name the agent.
    - ``deterministic: bool`` [False]: True declares the actions a fixed function of the
      policy's inputs; forecasting then steps a deterministic model once per instance
      instead of N times.
    - ``samples: bool`` [whether ``reset`` takes ``generator=``]: True declares that
      ``reset(s0, task, generator=)`` takes a ``torch.Generator`` and draws from it only;
      forecasts and rollouts pass their own streams to it.

    `competency.testing.check_policy` checks a policy against them.
    """

    def reset(self, s0: Tensor, task: Any = None) -> Any:
        """The carry for K episodes starting at ``s0 [K, S]``, with their task parameters
        ``task`` (name -> ``[K, P]`` tensors)."""
        ...

    def act(self, carry: Any, obs: Tensor) -> tuple[Any, Tensor]:
        """Actions ``[K, A]`` for observations ``obs [K, S]``, and the next carry."""
        ...


POLICY_PARTS: dict[str, tuple[type, ...]] = {
    "name": (str,),
    "deterministic": (bool, np.bool_),
    "samples": (bool, np.bool_),
}
"""The optional parts of a `Policy` and the types each may have (None: undeclared)."""


@dataclass(frozen=True)
class BoundPolicy:
    """A policy with its optional parts read and checked once (`bind_policy`), as forecasts
    and rollouts call it: ``reset`` always takes the stream, ``act`` checks the actions."""

    policy: Policy
    name: str
    deterministic: bool = False
    samples: bool = False

    def reset(self, s0: Tensor, task: Any = None, generator: torch.Generator | None = None) -> Any:
        """``policy.reset``, handing the stream on where the policy samples; ``task``
        without the env's simulator snapshot (`competency.types.SIM_STATE`), which no agent
        sees."""
        task = task_only(task) if isinstance(task, dict) else task
        if self.samples:
            return self.policy.reset(s0, task, generator=generator)
        return self.policy.reset(s0, task)

    def act(self, carry: Any, obs: Tensor, finite: bool = True) -> tuple[Any, Tensor]:
        """``policy.act``, its actions checked as `check_actions` does (``finite``)."""
        out = self.policy.act(carry, obs)
        if type(out) not in (tuple, list) or len(out) != 2:
            raise ContractError(
                f"policy {self.name!r}: Policy.act returned a {type(out).__name__}; the "
                "contract is a pair (carry, actions [K, A])"
            )
        return out[0], check_actions(out[1], len(obs), obs, f"policy {self.name!r}", finite)


def bind_policy(policy: Any) -> BoundPolicy:
    """``policy`` with its declared parts read once and checked (`Policy`), or a
    `ContractError` naming what it lacks; a `BoundPolicy` is returned as it is."""
    if isinstance(policy, BoundPolicy):
        return policy
    if not isinstance(policy, Policy):
        raise ContractError(
            f"a {type(policy).__name__} is not a Policy: the contract is reset(s0, task) -> "
            "carry and act(carry, obs) -> (carry, actions)"
        )
    # the one place a policy's optional parts are read, each named in POLICY_PARTS
    parts = {k: getattr(policy, k, None) for k in POLICY_PARTS}
    declared = {k: v for k, v in parts.items() if v is not None}
    for part, value in declared.items():
        if not isinstance(value, POLICY_PARTS[part]):
            raise ContractError(
                f"{type(policy).__name__}.{part} is a {type(value).__name__}; the contract "
                f"is a {POLICY_PARTS[part][0].__name__}"
            )
    takes = _takes_generator(policy.reset)
    if declared.get("samples") and not takes:
        raise ContractError(
            f"{type(policy).__name__} declares samples = True but its reset takes no "
            "generator=; the contract is reset(s0, task, generator=None)"
        )
    return BoundPolicy(
        policy,
        name=declared.get("name") or type(policy).__name__,
        deterministic=bool(declared.get("deterministic", False)),
        samples=bool(declared.get("samples", takes)),
    )


def _takes_generator(reset: Any) -> bool:
    """Whether a ``reset`` takes ``generator=`` (the documented way a policy that samples
    says so, where it does not declare ``samples``)."""
    try:
        return "generator" in inspect.signature(reset).parameters
    except (TypeError, ValueError):  # no signature to read
        return False


def reset_policy(policy: Any, s0: Tensor, task: Any, generator: torch.Generator) -> Any:
    """``bind_policy(policy).reset(s0, task, generator)``."""
    return bind_policy(policy).reset(s0, task, generator)


def check_actions(a: Any, K: int, like: Tensor, source: str, finite: bool = True) -> Tensor:
    """``a`` as a float32 tensor ``[K, A]`` on ``like``'s device, or a one-line error.

    ``finite=False`` skips the NaN check, which would synchronise a GPU at every step;
    the caller then checks the whole trajectory once."""
    t = torch.as_tensor(np.asarray(a, dtype=np.float32) if not isinstance(a, Tensor) else a)
    if t.ndim == 1 and len(t) == K:
        t = t[:, None]
    if t.ndim != 2 or t.shape[0] != K:
        raise ContractError(
            f"{source} returned actions of shape {list(t.shape)}; the contract is [K, A] "
            f"with K = {K}"
        )
    if finite and not torch.isfinite(t).all():
        if not torch.isfinite(like).all():  # its input went bad first: a forecast's states
            raise InputError(
                f"{source} was given NaN or inf states (a world model's forecast went bad) "
                "and returned NaN or inf actions"
            )
        raise ContractError(f"{source} returned NaN or inf actions; the contract is finite")
    return t.to(like.device, torch.float32)
