"""The probabilistic MLP baseline (PETS-style, paper section III-C): Markovian, no memory.

``p(s_{t+1} | s_t, a_t) = N(s_t + mu(s_t, a_t), sigma(s_t, a_t)^2)`` over the normalised
change of state, trained by Gaussian NLL on single transitions and sampled at every step.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from competency.models._nn import gaussian_head, gaussian_nll, masked_mean, mlp, real_only
from competency.models.base import Batch, ModelInfo, WorldModel


@dataclass(frozen=True)
class MLPConfig:
    """Probabilistic MLP sizes."""

    hidden: int = 200
    """Width of each hidden layer (PETS uses 200)."""
    layers: int = 3
    """Hidden layers."""
    min_std: float = 1e-3
    """Floor on the predicted std, in normalised units."""


class ProbabilisticMLP(WorldModel):
    kind = "mlp"
    Config = MLPConfig

    def __init__(self, info: ModelInfo, config: MLPConfig | None = None):
        super().__init__(info, config)
        S, A = info.state_dim, info.action_dim
        self.net = mlp(S + A, self.config.hidden, 2 * S, self.config.layers)

    def init_state(self, s0: Tensor, generator: torch.Generator | None = None) -> Tensor:
        return s0

    def step(
        self, state: Tensor, a: Tensor, generator: torch.Generator | None
    ) -> tuple[Tensor, Tensor]:
        mean, std = gaussian_head(self.net(self.norm.inputs(state, a)), self.config.min_std)
        if generator is not None:  # None: deterministic mode, the mean
            std = std if self.noise_scale is None else std * self.noise_scale
            mean = mean + std * torch.randn(mean.shape, generator=generator, device=a.device)
        s_next = self.norm.next_state(state, mean)
        return s_next, s_next

    def loss(
        self, batch: Batch, anneal: float = 1.0, generator: torch.Generator | None = None
    ) -> tuple[Tensor, dict[str, float]]:
        s, s_next, mask = batch.obs[:, :-1], batch.obs[:, 1:], batch.mask
        x = real_only(self.norm.inputs(s, batch.actions), mask)
        mean, std = gaussian_head(self.net(x), self.config.min_std)
        nll = masked_mean(
            gaussian_nll(real_only(self.norm.delta(s, s_next), mask), mean, std), mask
        )
        return nll, {"nll": nll.item()}
