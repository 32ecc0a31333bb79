"""The paper's recurrent conditional VAE (section III-A, Figures 2-3), kept as ``"rvae-paper"``
so that the paper's own model can still be run beside our default ``"rvae"`` (`models/rvae.py`).

Inference network (training only): ``h_enc_t = GRU_enc([s_t, a_t, s_{t+1} - s_t], h_enc_{t-1})``
and ``q(z_t | h_enc_t)``. The paper's encoder sees ``s_{0:t}, a_{0:t}``; we also give it the
target change ``s_{t+1} - s_t``, as a conditional VAE's recognition network must see the
output it explains, or ``z_t`` carries nothing and the model collapses to its mean.

Generative network: ``z_t ~ N(0, I)`` (the prior), ``h_dec_t = GRU_dec([s_t, a_t, z_t],
h_dec_{t-1})``, and ``p(s_{t+1} | ...)`` a diagonal Gaussian over the normalised change of
state. Its mean is an MLP of ``[h_dec_t, s_t, a_t, z_t]``: the step's own inputs skip past
the GRU, so the decoder need not carry the current state through its memory over a
forecast of 150-200 steps when it trained on episodes of 20. Its std is an MLP of ``[s_t, a_t]``
only (``std="input"``). That is how the noise can depend on the state (a resting ball has
none, a swinging arm much) while the noise that varies by episode (a hidden noise level, a
hidden arm strength) must still pass through ``z`` and the decoder's memory, which is what
the RVAE is for. The two other forms we measured lose:

- one learned std per state dim (``std="global"``, the former default) puts the arm's noise
  on the resting ball too, whose forecast then drifts: Brier 0.191 on ``pusher-stochastic``
  against 0.060 with ``"input"`` (first 80 instances of the quick run; the probabilistic
  MLP 0.055). Under the MPC agent on ``cartpole-stochastic``: 0.071 against 0.044 (RNN
  0.065, MLP 0.104);
- a std computed from ``h_dec`` can absorb the episode's noise itself and leave ``z``
  unused: on CartPole with the LQR agent it collapsed at one of two head widths (Brier 0.25
  against 0.04), and on ``pusher-stochastic`` it scored 0.076 with the skip and 0.096
  without.

Loss (paper eq. 9): ``sum_t NLL(s_{t+1}) + beta KL(q(z_t) || N(0, I))``, with ``beta``
annealed linearly from 0 to ``beta_max > 1`` over the first ``warmup`` of training.

Why ``beta_max`` is 1.5 and not larger: where one random input (say an actuator's noise)
moves several state dims at once, ``z_t`` can carry it, and each nat of precision it carries
costs ``beta`` nats of KL but saves one nat of NLL in every dim it moves. On CartPole the
force noise moves both velocities, so ``z`` pays only while ``beta < 2``; at ``beta = 2``
the KL collapsed (0.002 nats a step), ``z`` went unused, and the decoder's diagonal
Gaussian forecast the two velocities' noise as independent. At 1.25-1.5 ``z`` carries
1-3 nats a step and the forecasts reproduce the correlated noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from competency.errors import unknown
from competency.models._nn import (
    gaussian_kl,
    gaussian_nll,
    gru_step,
    masked_mean,
    mlp,
    reparameterise,
)
from competency.models.base import Batch, ModelInfo, RecurrentState, WorldModel

STD_FORMS = ("input", "global")
"""The decoder std's forms (`PaperRVAEConfig.std`)."""


@dataclass(frozen=True)
class PaperRVAEConfig:
    """The paper's recurrent VAE: sizes and loss schedule."""

    hidden: int = 128
    """Width of the encoder and decoder GRUs."""
    latent: int = 8
    """Dimension of z_t."""
    head: int = 128
    """Width of the decoder's two-layer MLPs (its mean, and its std where it is ``"input"``)."""
    beta_max: float = 1.5
    """Final KL weight; the paper anneals from 0 to a value above 1 (see the module doc)."""
    warmup: float = 0.3
    """Fraction of training over which beta ramps from 0 to beta_max."""
    min_std: float = 1e-3
    """Floor on the decoder's std, in normalised units."""
    std: str = "input"
    """The decoder's std: ``"input"``, an MLP of ``[s_t, a_t]``; ``"global"``, one learned
    value per state dim (see the module doc)."""

    def __post_init__(self) -> None:
        if self.std not in STD_FORMS:
            raise unknown("decoder std form", self.std, STD_FORMS)


class PaperRVAE(WorldModel):
    kind = "rvae-paper"
    Config = PaperRVAEConfig

    def __init__(self, info: ModelInfo, config: PaperRVAEConfig | None = None):
        super().__init__(info, config)
        c = self.config
        S, A, H, Z = info.state_dim, info.action_dim, c.hidden, c.latent
        self.encoder = nn.GRU(2 * S + A, H, batch_first=True)
        self.posterior = nn.Linear(H, 2 * Z)
        self.decoder = nn.GRU(S + A + Z, H, batch_first=True)
        self.out = mlp(H + S + A + Z, c.head, S)  # the mean, from [h_dec, s, a, z]
        self.std_net = mlp(S + A, c.head, S) if c.std == "input" else None
        self.log_std = nn.Parameter(torch.zeros(S)) if c.std == "global" else None

    def init_state(self, s0: Tensor, generator: torch.Generator | None = None) -> RecurrentState:
        return RecurrentState(s0.new_zeros(len(s0), self.config.hidden), s0)

    def step(
        self, state: RecurrentState, a: Tensor, generator: torch.Generator | None
    ) -> tuple[RecurrentState, Tensor]:
        K = len(a)
        x = self.norm.inputs(state.s, a)  # [K, S+A]
        scale = self.noise_scale  # both draws of a step, z_t's and the decoder's
        if generator is None:  # deterministic mode: the prior's mode and the decoder's mean
            z = x.new_zeros(K, self.config.latent)
        else:
            z = torch.randn(K, self.config.latent, generator=generator, device=a.device)
            z = z if scale is None else z * scale
        xz = torch.cat([x, z], -1)
        h = gru_step(self.decoder, xz, state.h)
        mean, std = self._head(h, xz)
        std = std if scale is None else std * scale
        delta = (
            mean
            if generator is None
            else mean + std * torch.randn(mean.shape, generator=generator, device=a.device)
        )
        s_next = self.norm.next_state(state.s, delta)
        return RecurrentState(h, s_next), s_next

    def _head(self, h: Tensor, xz: Tensor) -> tuple[Tensor, Tensor]:
        """Mean and std of the normalised change of state from ``h_dec [..., H]`` and the
        step's normalised inputs ``xz = [s, a, z]`` (``[..., S+A+Z]``)."""
        mean = self.out(torch.cat([h, xz], -1))
        if self.std_net is not None:
            raw_std = self.std_net(xz[..., : self.info.state_dim + self.info.action_dim])
        else:
            raw_std = self.log_std
        return mean, (self.config.min_std + F.softplus(raw_std)).expand_as(mean)

    def beta(self, anneal: float) -> float:
        c = self.config
        return c.beta_max * min(1.0, anneal / c.warmup) if c.warmup > 0 else c.beta_max

    def loss(
        self, batch: Batch, anneal: float = 1.0, generator: torch.Generator | None = None
    ) -> tuple[Tensor, dict[str, float]]:
        s, s_next = batch.obs[:, :-1], batch.obs[:, 1:]  # [Bt, T, S]
        x = self.norm.inputs(s, batch.actions)  # [Bt, T, S+A]
        target = self.norm.delta(s, s_next)  # [Bt, T, S]
        h_enc, _ = self.encoder(torch.cat([x, target], -1))
        mu, log_std = self.posterior(h_enc).chunk(2, -1)  # [Bt, T, Z] each
        z = reparameterise(mu, log_std, generator)
        xz = torch.cat([x, z], -1)
        h_dec, _ = self.decoder(xz)
        mean, std = self._head(h_dec, xz)
        nll = masked_mean(gaussian_nll(target, mean, std), batch.mask)
        kl = masked_mean(gaussian_kl(mu, log_std), batch.mask)  # of [Bt, T]
        beta = self.beta(anneal)
        return nll + beta * kl, {"nll": nll.item(), "kl": kl.item(), "beta": beta}
