"""How much noise a world model's forecasts draw, fitted to how its data's episodes end.

A forecast draws a step's noise from the model at every step, and a model fitted one step
at a time can draw a little too much: the excess is small in one step and compounds over
a forecast. Where the world ends an episode (a robot that falls), compounded noise is
falls: on Hopper-v5 with a hidden actuator noise the RVAE drew each step's change of the
joints' and the torso's velocities 3-6% wider than the real steps vary, over a forecast
the torso's angular velocity spread 24% wider than in the real runs, and its forecasts
stayed up 32% of the time where the re-runs did 42% (docs/results/models.md, the
forecasts' noise).

`fit_dispersion` corrects it with the data the model was trained on, and no real run more:
it forecasts the data's own episodes from their starts under the policy that collected
them (random actions, or the agent with its exploration noise, as `competency.collect`
drew them) at a few scales of the model's noise, and keeps the scale at which the
forecasts end as often and as soon as the episodes did: the smallest root-mean-square
gap between the two survival curves (the share still running at each step). A forecast
ends at its first state beyond the range of the states the data's episodes ended at
(`competency.support.end_steps`, which a forecast that falls crosses within a few steps),
an episode where the env ended it. Data whose episodes all run to the horizon show nothing
to fit, and their model is left as it is. The episodes should run as long as the forecasts
will: the excess compounds over steps that shorter episodes never reach, and fitted on 40
of a 60-step forecast the scale came out too large (Hopper with a hidden noise: 0.8 and 0.9
where 0.7 and 0.6 served the re-runs best), so the agent's episodes are collected to the
task's horizon (`competency.experiment.prepare`).

The scale multiplies the std of every draw of a step (the RVAE's step latent and its
decoder's Gaussian; the probabilistic MLP's Gaussian), not the episode latent, whose
spread is the hidden factor's; a deterministic model has none to scale.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from competency._progress import progress_bar
from competency.agent import Policy, bind_policy
from competency.errors import InputError
from competency.forecast import forecast
from competency.models.base import WorldModel
from competency.models.ensemble import members_of
from competency.support import end_steps
from competency.types import Trajectories, task_only

SCALES = (0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.25, 1.5)
"""The noise scales tried. On the suite's falling rows the RVAE kept 0.5-1, the MLP 0.5-1.5."""
SAMPLES = 4
"""Forecasts of each of the data's episodes, at each scale (the same draws, scaled)."""
EPISODES = 1000
"""At most this many of the data's episodes are forecast, so that the fit's cost is bounded
(the suite's rows have 800)."""
RESAMPLES, SURE = 200, 0.9
"""A scale other than 1 is kept only where its gap is below the model's as trained in this
share of this many resamples of the episodes: where the noise barely moves the ends (a
controller's own noise deciding the falls), a scale picked by chance would change the
forecasts for nothing. At 0.95 the fit refused Hopper with a hidden actuator noise its 0.8
(gap 0.016 against 0.034 at 1, better in 92% of the resamples), which took the forecasts'
squared error to the re-runs from 0.042 to 0.025 (docs/results/models.md)."""


@dataclass(frozen=True)
class Dispersion:
    """What `fit_dispersion` found: the scale it kept and each scale's gap."""

    scale: float
    """The noise scale now in the model (1: as trained; nan: none is, nothing was fitted)."""
    gaps: dict[float, float]
    """Scale -> root-mean-square gap between the forecasts' and the data's survival curves
    (empty where nothing was fitted)."""
    reason: str = ""
    """Why nothing was fitted ("" where a scale was)."""
    beats: float = math.nan
    """The share of resamples of the episodes in which the smallest gap's scale is below
    the model's as trained (`SURE`)."""


class _Uniform:
    """I.i.d. uniform random actions in the model's action box (random-action data)."""

    name = "uniform-random"
    samples = True

    def __init__(self, low: Tensor, high: Tensor):
        self.low, self.high = low, high

    def reset(
        self, s0: Tensor, task: Any = None, generator: torch.Generator | None = None
    ) -> torch.Generator | None:
        return generator

    def act(self, carry: torch.Generator | None, obs: Tensor) -> tuple[Any, Tensor]:
        u = torch.rand((len(obs), len(self.low)), generator=carry, device=obs.device)
        low, high = self.low.to(obs.device), self.high.to(obs.device)
        return carry, low + (high - low) * u


class _Explored:
    """An agent with Gaussian exploration noise of std ``noise`` x half the action box,
    clipped to it (the agent's episodes of `competency.collect`)."""

    samples = True

    def __init__(self, policy: Policy, noise: float, low: Tensor, high: Tensor):
        self.agent, self.noise, self.low, self.high = bind_policy(policy), noise, low, high
        self.name = f"{self.agent.name} + noise {noise:g}"

    def reset(
        self, s0: Tensor, task: Any = None, generator: torch.Generator | None = None
    ) -> tuple[Any, torch.Generator | None]:
        return self.agent.reset(s0, task, generator), generator

    def act(self, carry: tuple[Any, Any], obs: Tensor) -> tuple[Any, Tensor]:
        inner, generator = carry
        inner, a = self.agent.act(inner, obs)
        low, high = self.low.to(obs.device), self.high.to(obs.device)
        noise = torch.randn(a.shape, generator=generator, device=obs.device, dtype=a.dtype)
        a = a + self.noise * (high - low) / 2 * noise
        return (inner, generator), torch.maximum(torch.minimum(a, high), low)


def set_noise_scale(model: WorldModel, scale: float | None) -> None:
    """Put ``scale`` on every draw of ``model``'s steps (each member's, of an ensemble);
    None removes it."""
    for m in members_of(model):
        if scale is None:
            m._buffers.pop("dispersion", None)
        else:
            m.register_buffer("dispersion", torch.tensor(float(scale), device=m.device))


@torch.no_grad()
def fit_dispersion(
    model: WorldModel,
    data: Trajectories,
    policy: Policy | None = None,
    *,
    seed: int = 0,
    scales: tuple[float, ...] = SCALES,
    samples: int = SAMPLES,
    episodes: int = EPISODES,
    progress: bool = False,
) -> Dispersion:
    """Fit the scale of ``model``'s noise so that its forecasts of ``data``'s episodes end
    as the episodes did (the module's docstring says why), and keep it in the model.

    Args:
        model: trained on ``data`` (`competency.train`, which keeps where its episodes end).
        data: the training data, as `competency.collect` returned them.
        policy: the agent that collected ``data``, where an agent did (its exploration
            noise and share of random episodes are read from ``data.meta``); None for
            random-action data.
        seed: fixes the forecasts' draws (the same at every scale).
        scales: the scales tried.
        samples: forecasts of each episode at each scale.
        episodes: at most this many of the data's episodes are forecast (drawn by ``seed``).
        progress: show a line per scale tried, with its gap.

    Returns:
        `Dispersion`: the scale kept and each scale's gap, or why none was fitted (the
        data's episodes all ran to the horizon, the model draws no noise, or it keeps no
        record of where the data's episodes end).
    """
    if data.state_dim != model.state_dim or data.action_dim != model.action_dim:
        raise InputError(
            f"the data have state/action dims {data.state_dim}/{data.action_dim}, the "
            f"{model.name} model {model.state_dim}/{model.action_dim}: not its training data"
        )
    by_agent = "agent" in data.meta
    if by_agent and policy is None:
        raise InputError(
            f"the data were collected by the agent {data.meta['agent']!r}: give that policy "
            "to fit the forecasts' noise to its episodes"
        )
    if policy is not None and not by_agent:
        raise InputError("the data took random actions, not an agent's: give no policy")
    if 1.0 not in scales or not all(math.isfinite(x) and x > 0 for x in scales):
        raise InputError(f"the noise scales must be finite, > 0 and hold 1, got {scales}")
    if samples < 1 or episodes < 1:
        raise InputError(f"samples and episodes must be >= 1, got {samples} and {episodes}")
    owner = members_of(model)[0]
    info = model.info
    low, high = (torch.tensor(b, dtype=torch.float32) for b in (info.action_low, info.action_high))
    skip = ""
    if not owner.stochastic:
        skip = f"the {model.name} model draws no noise"
    elif not np.any(data.lengths < data.horizon):
        skip = "no episode of the data ended before the horizon"
    elif "support_ends" not in owner._buffers:
        skip = "the model keeps no record of where its data's episodes end (train it again)"
    elif not torch.isfinite(high - low).all():
        skip = "the model knows no bounded action box to draw the data's actions in"
    if skip:
        return Dispersion(scale_of(model), {}, skip)
    E, T = data.n_episodes, data.horizon
    rng = np.random.default_rng(seed)
    used = np.arange(E) if E <= episodes else np.sort(rng.choice(E, episodes, replace=False))
    n_random = int(round(float(data.meta.get("mix", 0.0)) * E)) if by_agent else E
    parts = [(used[used < n_random], _Uniform(low, high))]
    if by_agent:  # the agent's episodes follow the random ones, as collect orders them
        noise = float(data.meta.get("noise", 0.0))
        parts.append((used[used >= n_random], _Explored(policy, noise, low, high)))
    collectors = [(part, collector) for part, collector in parts if len(part)]
    used = np.concatenate([part for part, _ in collectors])
    # the episodes' own ends (the env's rule); a forecast's, where it goes beyond the range
    # the data ended at, which a forecast that falls reaches within a few steps
    ended = np.where(data.lengths[used] < T, data.lengths[used], T + 1)
    steps = np.arange(1, T + 1)
    ran = (ended[:, None] > steps).astype(float)  # [n, T] each episode still running
    curves = {}  # scale -> [n, T] the share of each episode's forecasts still running
    bar = progress_bar(
        "fitting the forecasts' noise", len(scales), progress, unit="scales", each=True
    )
    gaps: dict[float, float] = {}
    with bar as advance:
        for scale in scales:
            ends = _forecast_ends(model, data, collectors, scale=scale, seed=seed, samples=samples)
            curves[scale] = (ends[..., None] > steps).mean(1)
            gaps[scale] = float(_gaps(curves[scale], ran)[0])
            advance(f"scale {scale:g}: survival gap {gaps[scale]:.4f}")
    best = min(gaps, key=gaps.__getitem__)
    # resampled episodes: how often the best scale's gap is below the model's as trained
    n = len(used)
    weights = rng.multinomial(n, np.full(n, 1 / n), RESAMPLES)
    beats = float(np.mean(_gaps(curves[best], ran, weights) < _gaps(curves[1.0], ran, weights)))
    kept = best if best == 1.0 or beats >= SURE else 1.0
    set_noise_scale(model, kept)
    return Dispersion(kept, gaps, beats=beats)


def _forecast_ends(
    model: WorldModel,
    data: Trajectories,
    collectors: list[tuple[np.ndarray, Any]],
    *,
    scale: float,
    seed: int,
    samples: int,
) -> np.ndarray:
    """``[n, samples]`` the step at which each of ``model``'s forecasts of the ``n`` episodes
    of ``collectors`` (the data's, each part with the policy that collected it) at noise
    ``scale`` ends (`end_steps`; ``T + 1``: it runs to the horizon)."""
    set_noise_scale(model, scale)
    owner, T, params = members_of(model)[0], data.horizon, task_only(data.params)
    ends = []
    for part, collector in collectors:
        starts = data.obs[part, 0]
        part_params = {k: v[part] for k, v in params.items()}
        fc = forecast(model, collector, starts, T, samples, seed, params=part_params)
        ends.append(end_steps(owner, torch.as_tensor(fc.obs)).cpu().numpy())
    return np.concatenate(ends)


def _gaps(curves: np.ndarray, ran: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """``[W]`` the root-mean-square gap between the survival curves of forecasts ``curves
    [E, T]`` and of the episodes ``ran [E, T]``, each pooled over the episodes with each
    row of ``weights [W, E]`` (one row of ones where None)."""
    w = np.ones((1, len(ran))) if weights is None else weights
    gap = (w @ (curves - ran)) / w.sum(1, keepdims=True)  # [W, T]
    return np.sqrt(np.mean(gap**2, -1))


def scale_of(model: WorldModel) -> float:
    """The noise scale in ``model`` (its first member's), nan where none was fitted."""
    scale = members_of(model)[0].noise_scale
    return math.nan if scale is None else float(scale)
