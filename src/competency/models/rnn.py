"""The deterministic RNN baseline (paper section III-C): one forecast per starting state.

``h_t = GRU([s_t, a_t], h_{t-1})``, ``s_{t+1} = s_t + f(h_t)``, trained by MSE on the
normalised change of state. Its GRU has the RVAE decoder's depth and width, so the two
generative networks are of comparable size. It also serves as the MPC agent's planning model.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from competency import native
from competency.models._nn import gru_step, masked_mean, mlp, real_only
from competency.models.base import Batch, ModelInfo, RecurrentState, WorldModel


@dataclass(frozen=True)
class RNNConfig:
    """Deterministic RNN sizes."""

    hidden: int = 128
    """Width of the GRU."""
    head: int = 128
    """Width of the output MLP's hidden layers."""
    head_layers: int = 1
    """Hidden layers of the output MLP (one keeps a planner step close to a bare GRU step)."""
    l1: bool = False
    """Absolute instead of squared error of the normalised change: its minimiser is the
    conditional median, so a part of the state that is usually still (a ball at rest)
    is predicted exactly still rather than drifting by a fraction of its typical motion."""


class DeterministicRNN(WorldModel):
    kind = "rnn"
    Config = RNNConfig
    stochastic = False

    def __init__(self, info: ModelInfo, config: RNNConfig | None = None):
        super().__init__(info, config)
        S, A, c = info.state_dim, info.action_dim, self.config
        self.gru = nn.GRU(S + A, c.hidden, batch_first=True)
        self.out = mlp(c.hidden, c.head, S, c.head_layers)

    def init_state(self, s0: Tensor, generator: torch.Generator | None = None) -> RecurrentState:
        return RecurrentState(s0.new_zeros(len(s0), self.config.hidden), s0)

    def step(
        self, state: RecurrentState, a: Tensor, generator: torch.Generator | None = None
    ) -> tuple[RecurrentState, Tensor]:
        h = gru_step(self.gru, self.norm.inputs(state.s, a), state.h)
        s_next = self.norm.next_state(state.s, self.out(h))
        return RecurrentState(h, s_next), s_next

    def rollout(self, state: RecurrentState, actions: Tensor) -> Tensor:
        """As `WorldModel.rollout`; on a CPU by the native kernel where it is built
        (`competency.native`), which the planner spends nearly all its time in."""
        states = native.rnn_rollout(self, state.h, state.s, actions)
        return super().rollout(state, actions) if states is None else states

    def loss(
        self, batch: Batch, anneal: float = 1.0, generator: torch.Generator | None = None
    ) -> tuple[Tensor, dict[str, float]]:
        s, s_next = batch.obs[:, :-1], batch.obs[:, 1:]
        h, _ = self.gru(real_only(self.norm.inputs(s, batch.actions), batch.mask))
        err = self.out(h) - real_only(self.norm.delta(s, s_next), batch.mask)
        if self.config.l1:
            mae = masked_mean(err.abs().sum(-1), batch.mask)
            return mae, {"mae": mae.item()}
        mse = masked_mean((err**2).sum(-1), batch.mask)
        return mse, {"mse": mse.item()}
