"""Small building blocks shared by the world models."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn
from torch.nn import functional as F

LOG_2PI = math.log(2 * math.pi)


def mlp(d_in: int, width: int, d_out: int, layers: int = 2) -> nn.Sequential:
    """``layers`` hidden layers of ``width`` with SiLU, then a linear output."""
    mods: list[nn.Module] = []
    for i in range(layers):
        mods += [nn.Linear(d_in if i == 0 else width, width), nn.SiLU()]
    mods.append(nn.Linear(width if layers else d_in, d_out))
    return nn.Sequential(*mods)


def gru_step(gru: nn.GRU, x: Tensor, h: Tensor) -> Tensor:
    """One step of a one-layer ``nn.GRU`` as a cell: ``x [K, I]``, ``h [K, H]`` -> ``[K, H]``.

    Training runs the fused sequence kernel; forecasting steps the same weights one step at
    a time, exactly as ``nn.GRUCell`` would. Under a CPU's `torch.autocast`, which has no
    rule for ``gru_cell``, the cell is written out as two linears so that its matmuls take
    the autocast's precision as they do on a GPU (the reduced-precision planner,
    `competency.policies.mpc.MPCConfig.precision`).
    """
    w_ih, w_hh, b_ih, b_hh = gru.weight_ih_l0, gru.weight_hh_l0, gru.bias_ih_l0, gru.bias_hh_l0
    if x.device.type != "cpu" or not torch.is_autocast_enabled("cpu"):
        return torch.gru_cell(x, h, w_ih, w_hh, b_ih, b_hh)
    (xr, xz, xn), (hr, hz, hn) = (
        F.linear(x, w_ih, b_ih).chunk(3, -1),
        F.linear(h, w_hh, b_hh).chunk(3, -1),
    )
    r, z = torch.sigmoid(xr + hr), torch.sigmoid(xz + hz)
    n = torch.tanh(xn + r * hn)
    return n + z * (h - n)


def gaussian_head(raw: Tensor, min_std: float) -> tuple[Tensor, Tensor]:
    """Split ``[..., 2S]`` into mean and a std bounded below by ``min_std``."""
    mean, raw_std = raw.chunk(2, -1)
    return mean, min_std + F.softplus(raw_std)


def gaussian_nll(x: Tensor, mean: Tensor, std: Tensor, weight: Tensor | None = None) -> Tensor:
    """``[...]`` negative log density of a diagonal Gaussian, summed over the last dim, each
    dim's term times ``weight`` (same shape as ``x``) where one is given."""
    nll = 0.5 * ((x - mean) / std) ** 2 + std.log() + 0.5 * LOG_2PI
    return (nll if weight is None else nll * weight).sum(-1)


def beta_nll_weight(std: Tensor, beta: float, mask: Tensor) -> Tensor:
    """``[Bt, T, S]`` weights ``std^(2 beta)``, detached and scaled to mean 1 over the real
    steps of ``mask [Bt, T]``: the beta-NLL of Seitzer et al. (ICLR 2022, "On the pitfalls
    of heteroscedastic uncertainty estimation with probabilistic neural networks").

    The plain NLL's gradient on a mean is ``(mean - x) / std^2``: the dims and states the
    model already predicts sharply dominate the shared layers, and the mean of the rest stays
    where it was fit first. Weighted by ``std^(2 beta)``, each mean's gradient is
    ``(mean - x) / std^(2 - 2 beta)`` (beta = 1: least squares); the weights are constants,
    so each std still goes to the spread of its errors, which the NLL's optimum is. Scaled
    to mean 1, the loss keeps its size beside a KL term."""
    w = std.detach() ** (2 * beta)
    real = mask[..., None].expand_as(w)
    return w / (w * real).sum().div(real.sum()).clamp_min(1e-12)


def reparameterise(mu: Tensor, log_std: Tensor, generator: torch.Generator | None) -> Tensor:
    """A draw from ``N(mu, exp(log_std)^2)`` that gradients flow through."""
    return mu + log_std.exp() * torch.randn(mu.shape, generator=generator, device=mu.device)


def gaussian_kl(mu: Tensor, log_std: Tensor, prior: tuple[Tensor, Tensor] | None = None) -> Tensor:
    """``[...]`` KL of ``N(mu, exp(log_std)^2)`` from ``N(0, I)``, or from the diagonal
    Gaussian ``prior = (mean, log std)``, summed over the last dim."""
    if prior is None:
        return 0.5 * (mu**2 + (2 * log_std).exp() - 1 - 2 * log_std).sum(-1)
    p_mu, p_log_std = prior
    log_ratio = 2 * (log_std - p_log_std)  # log of the variances' ratio
    shift = ((mu - p_mu) / p_log_std.exp()) ** 2
    return 0.5 * (log_ratio.exp() + shift - 1 - log_ratio).sum(-1)


def real_only(x: Tensor, mask: Tensor) -> Tensor:
    """``x [Bt, T, D]`` with the steps past an episode's end (``mask [Bt, T]`` 0) set to 0.

    A padded step's input is the state the episode ended in (a fallen robot), which no
    real step's input is: where a dim is constant over the real inputs (its std floored),
    it normalises to ~1e7 and overflows the networks to inf, and ``inf x 0`` in the masked
    mean is NaN. Zeroed, the padding is finite and the masked loss does not depend on it;
    on episodes that all run to the horizon this is ``x`` itself."""
    return torch.where(mask[..., None] > 0, x, 0.0)


def masked_mean(x: Tensor, mask: Tensor) -> Tensor:
    """Mean of ``x [Bt, T]`` over the real steps of ``mask [Bt, T]``."""
    return (x * mask).sum() / mask.sum().clamp_min(1.0)
