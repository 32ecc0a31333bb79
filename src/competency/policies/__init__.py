"""Agents in the loop: the Policy protocol, adapters for what users bring, our agents."""

from competency.policies.base import (
    BoundPolicy,
    CallablePolicy,
    Policy,
    SB3Policy,
    TorchPolicy,
    bind_policy,
    check_actions,
    from_callable,
    from_sb3,
    from_torch,
)
from competency.policies.lqr import CartPoleLQR, LQRConfig
from competency.policies.mpc import MPCConfig, MPCPolicy

__all__ = [
    "BoundPolicy",
    "CallablePolicy",
    "CartPoleLQR",
    "LQRConfig",
    "MPCConfig",
    "MPCPolicy",
    "Policy",
    "SB3Policy",
    "TorchPolicy",
    "bind_policy",
    "check_actions",
    "from_callable",
    "from_sb3",
    "from_torch",
]
