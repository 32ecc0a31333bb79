"""Agents in the loop: the Policy protocol, adapters for what users bring, our agents."""

from competency.policies.base import (
    CallablePolicy,
    Policy,
    TorchPolicy,
    check_actions,
    from_callable,
    from_torch,
)
from competency.policies.lqr import CartPoleLQR, LQRConfig

__all__ = ["CallablePolicy", "CartPoleLQR", "LQRConfig", "Policy", "TorchPolicy",
           "check_actions", "from_callable", "from_torch"]
