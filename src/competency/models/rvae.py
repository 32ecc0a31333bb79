"""The recurrent conditional VAE world model, our default (``"rvae"``): a Markovian
probabilistic decoder as strong as the PETS-style MLP, and two latents for what a Markovian
model cannot carry.

Generative network (what forecasts run):

- an **episode latent** ``c``, drawn once per trajectory (in `init_state`) from the
  episode prior, the training episodes' own posteriors (`RecurrentVAE.fit_prior`), and
  held for all its steps;
- a **step latent** ``z_t ~ p(z_t | s_t, a_t, c)``, drawn at every step from a learned
  Gaussian prior (the conditional VAE's prior of Sohn et al., NeurIPS 2015), an MLP fit to
  the posteriors of the training steps;
- ``p(s_{t+1} | s_t, a_t, c, z_t)``, a diagonal Gaussian over the normalised change of state
  whose mean and std are one MLP of ``[s_t, a_t, c, z_t]``, as deep as the probabilistic
  MLP's (`MLPConfig`) and twice as wide (``hidden``); for each dim the data show standing still
  (`ModelInfo.still`), the same MLP also gives the probability that it does not change at
  all, and a forecast draws whether it stays put before the Gaussian moves it (one draw
  for all of a row's still dims, `draw_stays`).

Inference network (training only): a GRU reads each step's residual against a Markovian
base model (below) over one part of an episode (its even steps), and its state after the
part's last step gives ``q(c | part)``, which explains the steps of the other part (its odd
steps), and the other way round. A factor fixed through the episode shows in both parts;
the noise of one part's steps does not, so ``c`` cannot learn to memorise the episode's
noise (inferred from the whole episode it did: its forecasts drawn from the prior then
spread between the real noise levels instead of taking one). An MLP of
``[s_t, a_t, s_{t+1} - s_t, c]`` gives ``q(z_t | ...)``: as in any conditional VAE, the
recognition networks see the changes they explain.

The base model is a Gaussian MLP of ``[s_t, a_t]`` like the probabilistic MLP, trained beside
the decoder on its own NLL; it serves inference only. Its standardised residual ``r_t`` is
what a hidden factor leaves behind once the state and action are accounted for: a weak
motor shows as ``r_t`` proportional to the action, a shaky one as a large ``r_t^2``. The GRU
reads ``r_t``, ``r_t^2`` and ``r_t a_t^T``, ``r_t`` clipped at ``RVAEConfig.residual_clip``
stds, so that an average over the part is enough to tell the factor and a few steps the
base did not see coming (a contact) cannot outweigh it; from the raw changes alone it would
have to learn the dynamics first and then subtract them, and it did not (on Pendulum with
a hidden motor strength its latent learned whether the pole hung or spun, which the state
already says, and nothing of the strength). It reads the residuals alone, not the states
beside them (CHANGELOG.md, 0.8.0): what ``c`` learns of the states is how an
episode went, which a forecast's ``c``, drawn whatever the start, then contradicts. No
gradient flows from the GRU into the base.

Loss: the negative ELBO per real step, ``sum_t [NLL(s_{t+1}) + beta KL(q(z_t) || N(0, I))] +
beta KL(q(c) || N(0, I))`` over the real steps of the batch (``beta = 1``: the ELBO itself,
from the first step), plus the base model's NLL, plus the step prior's fit ``KL(q(z_t) ||
p(z_t | s_t, a_t, c))`` with ``q`` and ``c`` held fixed, which trains the prior only. A
still dim's NLL is that of whether it stayed put (a Bernoulli) plus, where it moved, its
Gaussian's. In training, each Gaussian NLL is beta-NLL weighted (`RVAEConfig.nll_beta`), so
that the mean of every dim is fit, not only of the sharpest; validation scores the plain
ELBO.

Why this form and not the paper's (``"rvae-paper"``, `models/rvae_paper.py`), whose next
state comes from a decoder GRU fed a fresh ``z_t`` at every step:

- A hidden factor fixed through an episode (an actuator's noise level, an arm's strength)
  is one draw per episode, so it is modelled as one: every step of a forecast sees the same
  ``c``, a weak arm stays weak and a noisy episode stays noisy, which is what spreads the
  outcomes of the re-runs. With a fresh ``z_t`` only, the decoder must rebuild the factor in
  its memory at every step, and over forecasts ten times longer than its training episodes
  that memory drifts.
- Where there is no hidden factor, the KL makes the latents worthless to the model and it
  is the probabilistic MLP: a Markovian step does not drift with the forecast's length.
- ``z_t`` carries noise that moves several state dims together within a step (CartPole's
  force noise moves both velocities), which a diagonal Gaussian cannot correlate. Through
  the MLP it can bend as the dynamics do; a linear form, ``mu + W z_t`` integrated out
  exactly, fit the data better and forecast worse (CHANGELOG.md, 0.2.0). It has one
  dimension: at forecast time ``z_t`` comes from its prior, not from the posterior that saw
  the step's change, and the more dimensions the posterior has, the more it carries that
  the prior does not give back (``RVAEConfig.step_latent``).
- ``z_t``'s prior is learned because its posterior also carries what the decoder does not
  see coming from the state (a link of the Pusher's arm hitting the ball): drawn from
  ``N(0, I)`` at forecast time, that set the ball moving where no arm was, and forecasts
  pushed it onto the target far more often than the re-runs did (CHANGELOG.md,
  0.6.0); the learned prior gives such a kick only where the state makes one likely. It
  is fit to the posterior without pulling on it, so the posterior is kept near ``N(0, I)``
  as before: trained as one ELBO with it, the pair drifted together, and on
  InvertedPendulum-v5's 5-step episodes one training seed's validation loss swung until
  early stopping kept an undertrained model.
- A dim that stands exactly still most of the time and now and then moves a lot (a ball
  at rest until the arm hits it) is a spike and a spread, which one Gaussian covers with a
  spread everywhere: forecast balls crept where real ones lay still, drifted onto the
  target and counted as pushed there. The probability of staying put is the spike. The
  parts of a resting object rest together (a ball's position and velocity), so one
  uniform per row decides for all its still dims: drawn dim by dim, a ball whose dims each
  stay with probability 0.9 moves on 1 - 0.9^4 = 34% of the steps, not 10%.

This is the residual structure of the authors' follow-up (arXiv 2302.08669: a probabilistic
base that carries what it can, a latent for what it cannot), with the episode latent inferred
by a recurrent network from the history.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from competency.errors import InputError
from competency.models._nn import (
    beta_nll_weight,
    gaussian_head,
    gaussian_kl,
    gaussian_nll,
    masked_mean,
    mlp,
    real_only,
    reparameterise,
)
from competency.models.base import Batch, ModelInfo, WorldModel, stood_still
from competency.version import __version__


@dataclass(frozen=True)
class RVAEConfig:
    """Recurrent VAE sizes and loss schedule (today's model only: CHANGELOG.md has how it
    came to be, `rvae_config` what becomes of a checkpoint of an earlier one)."""

    hidden: int = 400
    """Width of the hidden layers of the decoder MLP and of the base model: twice the
    probabilistic MLP's. The Pusher's outcomes turn on its contacts, which no hidden factor
    explains and which at the MLP's width the RVAE forecast no better than the MLP does."""
    layers: int = 3
    """Hidden layers of the decoder MLP."""
    episode_latent: int = 4
    """Dimension of the episode latent ``c`` (0: none, and no base model or inference GRU)."""
    step_latent: int = 1
    """Dimension of the step latent ``z_t`` (0: none). One carries a within-step noise that
    moves several dims together (CartPole's force noise); with four, on the Pusher with a
    hidden actuator noise, forecasts put the ball on the target twice as often as the
    re-runs did."""
    encoder: int = 64
    """Width of the inference GRU and MLP (training only)."""
    beta: float = 1.0
    """Final KL weight (1: the ELBO)."""
    warmup: float = 0.0
    """Fraction of training over which the KL weight ramps from 0 to ``beta`` (none: a latent
    free to carry anything early on teaches the decoder to depend on it, and then drawn from
    the prior it adds noise to a world that has none)."""
    min_std: float = 1e-3
    """Floor on the decoder's std, in normalised units."""
    nll_beta: float = 0.5
    """In training, each dim's NLL of the decoder and the base is weighted by its std to the
    power ``2 nll_beta`` (beta-NLL, `beta_nll_weight`; 0: the plain NLL). Validation, and
    with it early stopping, scores the plain ELBO. With the plain NLL the sharply predicted
    dims drive the shared layers: on Reacher-v5 the mean of the fingertip's motion stayed so
    far off that forecasts of a controller that mostly reaches the target said it almost
    never does."""
    residual_clip: float = 2.0
    """The residuals the inference GRU reads are clipped to this many of the base's stds
    (0: not clipped). A hidden factor fixed through an episode shows in every step's
    residual, a contact in a few large ones, which unclipped can outweigh the rest."""

    def __post_init__(self) -> None:
        if (
            min(self.hidden, self.layers, self.encoder) < 1
            or min(self.episode_latent, self.step_latent) < 0
        ):
            raise InputError(
                f"bad rvae sizes: hidden {self.hidden}, layers {self.layers}, encoder "
                f"{self.encoder}, latents {self.episode_latent} and {self.step_latent}"
            )
        if not 0 <= self.residual_clip < float("inf"):
            raise InputError(
                f"rvae residual_clip must be >= 0 and finite, got {self.residual_clip}"
            )
        if not 0 <= self.nll_beta <= 1:
            raise InputError(f"rvae nll_beta must lie in [0, 1], got {self.nll_beta}")


RETIRED = {
    "split": "interleaved",
    "residual": True,
    "step_prior": True,
    "still": True,
    "encoder_reads": "residuals",
}
"""Settings that earlier versions' configs had, with today's model's values: 0.8 to 0.10
wrote every one of them at these values (today's model), today's checkpoints none; an
earlier model has some of them, or one at another value, or lacks a `CURRENT` one (0.2:
none of them and no ``nll_beta``; 0.5: ``step_prior`` off; 0.6: no still dims; 0.7: an
inference GRU that read the states too, ``encoder_reads="all"``)."""

CURRENT = ("nll_beta", "residual_clip")
"""Settings of today's model that a checkpoint of an earlier one may lack (0.2, 0.3-0.4)."""


def rvae_config(saved: dict[str, Any], version: str | None = None) -> RVAEConfig:
    """The config of an RVAE checkpoint's ``saved`` settings (its header's ``config``),
    written by competency ``version``: today's model, as 0.8 to 0.10 wrote it too (the
    retired settings at today's values are dropped, `RETIRED`), or a one-line
    error naming the version and the settings of an earlier model, which this
    version no longer builds (`competency.load_model` says it with the file's path).

    Raises:
        InputError: the checkpoint holds an earlier version's RVAE.
    """
    # today's writes none of the retired settings, 0.8 to 0.10 all of them; before, some
    retired = [k for k in RETIRED if k in saved] and list(RETIRED)
    earlier = [
        f"{k}={saved[k]!r}" if k in saved else f"no {k}"
        for k in (*retired, *CURRENT)
        if k not in saved or (k in RETIRED and saved[k] != RETIRED[k])
    ]
    if earlier:
        raise InputError(
            f"an RVAE of competency {version or 'before 0.2'} ({', '.join(earlier)}), an "
            f"earlier model than this competency {__version__} builds: retrain it with this "
            "version (CHANGELOG.md says what changed)"
        )
    return RVAEConfig(**{k: v for k, v in saved.items() if k not in RETIRED})


PRIOR_ROWS = 1024
"""Posteriors kept as the episode prior (`RecurrentVAE.fit_prior`)."""
PRIOR_MEAN, PRIOR_LOG_STD = 4.0, (-7.0, 1.0)
"""Bounds of the learned step prior: ``|mean| < 4`` (smoothly, ``4 tanh(mean / 4)``, which
is the identity near 0) and log std in ``[-7, 1]``; ``N(0, I)`` lies well inside."""


def draw_stays(p: Tensor, generator: torch.Generator | None) -> Tensor:
    """``[K, n]`` which still dims stay put, from each one's probability ``p [K, n]``: one
    uniform ``u`` per row, dim i stays where ``u < p_i`` (None: the deterministic mode,
    where ``p_i > 0.5``).

    Each dim keeps its own probability, and the draws are as dependent as they can be: a
    dim stays whenever a dim less likely to stay does. In the data the Pusher's four ball
    dims stay together whenever the ball rests; drawn independently, 0.7.0's forecast
    balls moved without a touch (CHANGELOG.md, 0.7.0 and 0.7.1)."""
    if generator is None:
        return p > 0.5
    return torch.rand((*p.shape[:-1], 1), generator=generator, device=p.device) < p


def _empty_is_prior(posterior: tuple[Tensor, Tensor], n: Tensor) -> tuple[Tensor, Tensor]:
    """``q(c | part)`` (mean, log std ``[Bt, C]`` each) with the rows of a part of ``n [Bt]``
    = 0 real steps made N(0, I): a one-step episode (a pole that fell at once) has no odd
    steps, and the GRU's state at its first odd step read only padding, the fallen state
    held with a zero action. An episode that runs to the horizon has no empty part, so its
    posterior is what it always was."""
    empty = (n == 0)[:, None]
    if not bool(empty.any()):
        return posterior
    mu, log_std = posterior
    return torch.where(empty, 0.0, mu), torch.where(empty, 0.0, log_std)


class LatentState(NamedTuple):
    """A forecast's state: the episode latent ``c [K, C]`` and the current state ``s [K, S]``."""

    c: Tensor
    s: Tensor


class RecurrentVAE(WorldModel):
    kind = "rvae"
    Config = RVAEConfig

    @classmethod
    def read_config(cls, header: dict[str, Any]) -> RVAEConfig:
        """Today's config of a checkpoint's header, or a one-line refusal of an earlier
        version's model (`rvae_config`)."""
        return rvae_config(header["config"], header.get("package_version"))

    def __init__(self, info: ModelInfo, config: RVAEConfig | None = None):
        super().__init__(info, config)
        config = self.config
        S, A, C, Z, E = (
            info.state_dim,
            info.action_dim,
            config.episode_latent,
            config.step_latent,
            config.encoder,
        )
        still = list(info.still)
        self.decoder = mlp(S + A + C + Z, config.hidden, 2 * S + len(still), config.layers)
        # [n, S] one-hot rows picking the still dims out of a state (not saved: the info
        # holds them)
        pick = torch.zeros(len(still), S)
        pick[torch.arange(len(still)), still] = 1.0
        self.register_buffer("still_pick", pick, persistent=False)
        # the base serves only the inference of c: without an episode latent it is not made
        self.base = mlp(S + A, config.hidden, 2 * S, config.layers) if C else None
        enc_in = S * (2 + A)  # r, r^2 and r a^T (`_features`)
        self.encoder = nn.GRU(enc_in, E, batch_first=True) if C else None
        self.episode_posterior = nn.Linear(E, 2 * C) if C else None
        self.step_posterior = mlp(2 * S + A + C, E, 2 * Z) if Z else None
        self.step_prior = mlp(S + A + C, E, 2 * Z) if Z else None
        if self.step_prior is not None:  # it starts as N(0, I)
            nn.init.zeros_(self.step_prior[-1].weight)
            nn.init.zeros_(self.step_prior[-1].bias)
        # the episode prior: q(c | part) of training episodes' parts, (mean, log std) [M, 2, C];
        # N(0, I) in every row until `fit_prior`
        self.register_buffer("episode_prior", torch.zeros(PRIOR_ROWS, 2, C))

    def init_state(self, s0: Tensor, generator: torch.Generator | None = None) -> LatentState:
        K, prior = len(s0), self.episode_prior
        if generator is None:  # deterministic mode: the prior's mean
            return LatentState(prior[:, 0].mean(0).expand(K, -1).clone(), s0)
        row = torch.randint(len(prior), (K,), generator=generator, device=s0.device)
        mu, log_std = prior[row].unbind(1)  # [K, C] each
        return LatentState(reparameterise(mu, log_std, generator), s0)

    @torch.no_grad()
    def fit_prior(self, batch: Batch) -> None:
        """Make the episode prior the training episodes' own: the mixture of the posteriors
        ``q(c | part)`` of their two parts (the aggregate posterior). Drawn from ``N(0, I)``
        instead, a forecast's ``c`` falls between the clusters the posteriors form as
        often as in them: between a still and a noisy actuator, a level no episode had."""
        if self.encoder is None:
            return
        rows = []
        for i in range(0, len(batch.obs), PRIOR_ROWS):
            part = Batch(*(x[i : i + PRIOR_ROWS] for x in batch))
            x, xd, steps = self._inputs(part)
            first, second = self._episode_posteriors(self._features(x, xd)[0], steps)
            # an episode of one step has no second part (`_empty_is_prior`)
            rows += [torch.stack(first, 1)[steps > 0], torch.stack(second, 1)[steps > 1]]
        bank = torch.cat(rows)  # [2 E, 2, C]
        if len(bank):
            idx = torch.linspace(0, len(bank) - 1, PRIOR_ROWS, device=bank.device)
            self.episode_prior.copy_(bank[idx.round().long()])

    def step(
        self, state: LatentState, a: Tensor, generator: torch.Generator | None
    ) -> tuple[LatentState, Tensor]:
        K, Z = len(a), self.config.step_latent
        x = self.norm.inputs(state.s, a)  # [K, S+A]
        scale = self.noise_scale  # both draws of a step, z_t's and the decoder's
        if self.step_prior is not None:
            mu, log_std = self._step_prior(x, state.c)
            if scale is not None:
                log_std = log_std + scale.log()
            z = mu if generator is None else reparameterise(mu, log_std, generator)
        elif generator is None:
            z = x.new_zeros(K, Z)
        else:
            z = torch.randn(K, Z, generator=generator, device=a.device)
            z = z if scale is None else z * scale
        mean, std, still = self._decode(torch.cat([x, state.c, z], -1))
        if generator is not None:
            std = std if scale is None else std * scale
            mean = mean + std * torch.randn(mean.shape, generator=generator, device=a.device)
        s_next = self.norm.next_state(state.s, mean)
        if still is not None:
            put = draw_stays(torch.sigmoid(still), generator)  # [K, n]
            stay = (put.to(still.dtype) @ self.still_pick) > 0.5  # [K, S]
            s_next = torch.where(stay, state.s, s_next)
        return LatentState(state.c, s_next), s_next

    def _decode(self, inputs: Tensor) -> tuple[Tensor, Tensor, Tensor | None]:
        """The decoder's mean and std of the normalised change ``[..., S]`` each, and the
        logits that each still dim stays put ``[..., n]`` (None without still dims)."""
        S = self.info.state_dim
        raw = self.decoder(inputs)
        mean, std = gaussian_head(raw[..., : 2 * S], self.config.min_std)
        return mean, std, raw[..., 2 * S :] if len(self.still_pick) else None

    def _step_prior(self, x: Tensor, c: Tensor) -> tuple[Tensor, Tensor]:
        """The learned prior's mean and log std of ``z_t``, bounded (`PRIOR_MEAN`,
        `PRIOR_LOG_STD`): off the data its MLP extrapolates, and an unbounded std there
        drew a ``z_t`` so large that the decoder's sums overflowed into NaN (Reacher-v5)."""
        assert self.step_prior is not None
        mu, log_std = self.step_prior(torch.cat([x, c], -1)).chunk(2, -1)
        return PRIOR_MEAN * torch.tanh(mu / PRIOR_MEAN), log_std.clamp(*PRIOR_LOG_STD)

    def beta(self, anneal: float) -> float:
        c = self.config
        return c.beta * min(1.0, anneal / c.warmup) if c.warmup > 0 else c.beta

    def _inputs(self, batch: Batch) -> tuple[Tensor, Tensor, Tensor]:
        """Normalised inputs ``x [Bt, T, S+A]``, inputs and changes ``xd [Bt, T, 2S+A]``, and
        real steps per episode ``[Bt]``."""
        s, s_next = batch.obs[:, :-1], batch.obs[:, 1:]  # [Bt, T, S]
        x = real_only(self.norm.inputs(s, batch.actions), batch.mask)
        d = real_only(self.norm.delta(s, s_next), batch.mask)
        return x, torch.cat([x, d], -1), batch.mask.sum(1)

    def _nll(
        self, d: Tensor, mean: Tensor, std: Tensor, mask: Tensor, moved: Tensor | None = None
    ) -> Tensor:
        """Mean NLL per real step of the changes ``d [Bt, T, S]``, of the dims that moved
        where ``moved [Bt, T, S]`` is given; beta-NLL weighted in training
        (`RVAEConfig.nll_beta`), plain in eval mode (validation)."""
        beta = self.config.nll_beta
        weight = beta_nll_weight(std, beta, mask) if self.training and beta > 0 else None
        if moved is not None:
            # the beta-NLL weights are scaled to mean 1 over every real entry, the still
            # dims' stayed ones too, before those are masked: where dims stay put the
            # Gaussian term weighs that much less in training (0.7's recipe as measured)
            weight = moved if weight is None else weight * moved
        return masked_mean(gaussian_nll(d, mean, std, weight), mask)

    def _still_nll(self, batch: Batch, logits: Tensor) -> tuple[Tensor, Tensor]:
        """The mean NLL per real step of whether each still dim stayed put, from its
        ``logits [Bt, T, n]``, and ``[Bt, T, S]`` 1 where a dim moved (0: a still dim that
        stayed put, whose change the Gaussian does not explain)."""
        s, s_next = batch.obs[:, :-1], batch.obs[:, 1:]
        pick = self.still_pick
        idx = pick.argmax(-1)
        stayed = stood_still(s_next[..., idx] - s[..., idx], self.norm.d_std[idx]).to(s.dtype)
        nll = F.binary_cross_entropy_with_logits(logits, stayed, reduction="none").sum(-1)
        return masked_mean(nll, batch.mask), 1.0 - stayed @ pick

    def _features(self, x: Tensor, xd: Tensor) -> tuple[Tensor, tuple[Tensor, Tensor] | None]:
        """The inference GRU's inputs ``[Bt, T, F]`` and the base model's mean and std
        ``[Bt, T, S]`` each (None without a base)."""
        if self.base is None:
            return xd, None
        d = xd[..., x.shape[-1] :]
        mean, std = gaussian_head(self.base(x), self.config.min_std)
        r = ((d - mean) / std).detach()  # [Bt, T, S]
        if self.config.residual_clip > 0:
            r = r.clamp(-self.config.residual_clip, self.config.residual_clip)
        a = x[..., -self.info.action_dim :]
        ra = (r[..., :, None] * a[..., None, :]).flatten(-2)  # [Bt, T, S*A]
        return torch.cat([r, r * r, ra], -1), (mean, std)

    def _episode_posteriors(
        self, xd: Tensor, steps: Tensor
    ) -> tuple[tuple[Tensor, Tensor], tuple[Tensor, Tensor]]:
        """``q(c | first part)`` and ``q(c | second part)`` as (mean, log std), ``[Bt, C]``
        each, from the GRU's inputs ``[Bt, T, F]`` (`_features`) and the real steps ``[Bt]``."""
        Bt, T, D = xd.shape
        rows = torch.arange(Bt, device=xd.device)
        n_even, n_odd = (steps.long() + 1) // 2, steps.long() // 2
        h, _ = self.encoder(xd[:, 0::2])
        first = self.episode_posterior(h[rows, (n_even - 1).clamp_min(0)]).chunk(2, -1)
        if T > 1:
            h, _ = self.encoder(xd[:, 1::2])
        second = self.episode_posterior(h[rows, (n_odd - 1).clamp_min(0)]).chunk(2, -1)
        return first, _empty_is_prior(second, n_odd)

    def _in_first(self, steps: Tensor, T: int) -> Tensor:
        """``[Bt, T, 1]``: True where step t belongs to the first part of `_episode_posteriors`."""
        t = torch.arange(T, device=steps.device)
        return (t % 2 == 0).expand(len(steps), T)[..., None]

    def loss(
        self, batch: Batch, anneal: float = 1.0, generator: torch.Generator | None = None
    ) -> tuple[Tensor, dict[str, float]]:
        x, xd, steps = self._inputs(batch)
        Bt, T, _ = x.shape
        kl = x.new_zeros(())
        c = x.new_zeros(Bt, T, 0)
        feats, base = self._features(x, xd)
        if self.encoder is not None:
            # c is inferred from one part of the episode and explains the other part (each
            # in turn): a factor fixed through the episode is in both parts, the noise of
            # one part's steps is not, so c cannot learn to memorise it
            first, second = self._episode_posteriors(feats, steps)
            kl_c = 0.5 * (gaussian_kl(*first) + gaussian_kl(*second)) * (steps > 0)  # [Bt]
            kl = kl + kl_c.sum() / steps.sum().clamp_min(1.0)
            c = torch.where(
                self._in_first(steps, T),
                reparameterise(*second, generator)[:, None],
                reparameterise(*first, generator)[:, None],
            )  # [Bt, T, C]
        z = x.new_zeros(Bt, T, 0)
        prior_fit = x.new_zeros(())
        if self.step_posterior is not None:
            mu, log_std = self.step_posterior(torch.cat([xd, c], -1)).chunk(2, -1)
            kl = kl + masked_mean(gaussian_kl(mu, log_std), batch.mask)
            z = reparameterise(mu, log_std, generator)  # [Bt, T, Z]
            if self.step_prior is not None:  # fit to the posterior, and only that
                prior = self._step_prior(x, c.detach())
                fit = gaussian_kl(mu.detach(), log_std.detach(), prior)
                prior_fit = masked_mean(fit, batch.mask)
        mean, std, still = self._decode(torch.cat([x, c, z], -1))
        d = xd[..., x.shape[-1] :]
        if still is None:
            nll = self._nll(d, mean, std, batch.mask)
        else:
            nll_still, moved = self._still_nll(batch, still)
            nll = self._nll(d, mean, std, batch.mask, moved) + nll_still
        beta = self.beta(anneal)
        loss = nll + beta * kl
        if base is not None:  # the base learns on its own loss only
            loss = loss + self._nll(d, *base, batch.mask)
        return loss + prior_fit, {"nll": nll.item(), "kl": kl.item(), "beta": beta}
