"""How good is a trained world model on data it has not seen? Open-loop checks against
held-out trajectories (`competency validate`).

Each held-out episode's recorded actions are replayed through the model from its real
starting state, N samples per episode (the forecast loop of `competency.forecast` with a
policy that plays the recording back), and the samples are compared with what really
happened: the k-step error of their mean, the coverage of their central 50% and 90%
intervals (a calibrated model covers 50% and 90% of the real states), and the MMD between
the forecast and the real trajectories (the follow-up paper's metric: a kernel two-sample
distance, 0 where the two sets come from one distribution). Errors are in the training
data's per-dim stds (the model's normaliser), averaged over dims.

Each error also gets a skill score against persistence (the state staying where the
episode started), as weather forecasts are scored against tomorrow being like today:
``1 - MSE(model) / MSE(persistence)`` at step k, overall and per state dim. 1 is a perfect
forecast, 0 or below a model that knows no more than that nothing moves. An average error
can look fine while one part of the state has no skill at all (the Pusher's ball:
docs/results/ensembles-trust.md, Validation); `skill_warnings` names those dims.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from competency.errors import InputError
from competency.forecast import forecast
from competency.models.base import WorldModel
from competency.types import Trajectories

STEPS = (1, 10, 50)
"""The k of the k-step errors reported (those within the episodes' length)."""
MMD_STEPS = 50
"""Steps of each trajectory the MMD compares (fewer in shorter episodes)."""
SKILL_STEP = 10
"""`skill_warnings` judges each dim at the furthest reported step up to this one: far out,
open-loop replay of an agent's actions loses to persistence on whatever the agent holds
steady in closed loop (a balanced pole), which says nothing of a closed-loop forecast."""


class Replay:
    """A policy that plays recorded actions back: row r's task parameter ``actions``
    holds its ``[T * A]`` actions."""

    deterministic = True

    def __init__(self, action_dim: int):
        self.action_dim = action_dim

    def reset(self, s0: torch.Tensor, task: dict) -> tuple[int, torch.Tensor]:
        return 0, task["actions"].reshape(len(s0), -1, self.action_dim)

    def act(self, carry: tuple[int, torch.Tensor], obs: torch.Tensor) -> tuple:
        t, actions = carry
        return (t + 1, actions), actions[:, t]


@dataclass(frozen=True)
class Validation:
    """A model's open-loop scores on one set of trajectories."""

    name: str
    episodes: int
    k_step: dict[int, float]
    """k -> RMSE of the samples' mean at step k, in training-data stds."""
    coverage: dict[float, float]
    """0.5 and 0.9 -> the share of real states inside the samples' central interval."""
    mmd: float
    """Squared MMD (RBF kernel, median heuristic) of forecast vs real trajectories."""
    error_curve: np.ndarray
    """``[T]`` RMSE of the samples' mean at every step."""
    skill: dict[int, float]
    """k -> MSE skill score of the samples' mean against persistence at step k (1 perfect,
    <= 0 no better than the state staying put)."""
    dim_skill: dict[int, np.ndarray]
    """k -> ``[S]`` the same per state dim (NaN for a dim that never moves by step k)."""


def _mmd2(x: np.ndarray, y: np.ndarray) -> float:
    """Unbiased squared MMD of ``x [n, D]`` and ``y [m, D]`` with an RBF kernel whose
    width is the median pairwise distance of the pooled sets."""
    z = torch.as_tensor(np.concatenate([x, y]), dtype=torch.float64)
    d2 = torch.cdist(z, z).square()
    width2 = d2[d2 > 0].median().clamp_min(1e-12)
    k = torch.exp(-d2 / width2)
    n = len(x)
    kxx, kyy, kxy = k[:n, :n], k[n:, n:], k[:n, n:]
    m = len(y)
    xx = (kxx.sum() - kxx.diagonal().sum()) / max(n * (n - 1), 1)
    yy = (kyy.sum() - kyy.diagonal().sum()) / max(m * (m - 1), 1)
    return float(xx + yy - 2 * kxy.mean())


def validate(
    model: WorldModel,
    data: Trajectories,
    name: str = "held-out",
    n_samples: int = 20,
    seed: int = 0,
    max_episodes: int = 500,
) -> Validation:
    """Replay ``data``'s actions through ``model`` from its starting states and score the
    samples against the real trajectories (`Validation`)."""
    if data.state_dim != model.state_dim or data.action_dim != model.action_dim:
        raise InputError(
            f"{name} data have state/action dims {data.state_dim}/{data.action_dim}, the "
            f"model {model.state_dim}/{model.action_dim}"
        )
    if n_samples < 2:
        raise InputError(f"validation needs at least 2 samples per episode, got {n_samples}")
    data = data.subset(slice(0, max_episodes))
    E, T = data.n_episodes, data.horizon
    actions = data.actions.reshape(E, -1)
    fc = forecast(
        model, Replay(data.action_dim), data.obs[:, 0], T, n_samples, seed,
        params={"actions": actions},
    )  # fmt: skip
    std = model.norm.s_std.cpu().numpy()
    real = data.obs[:, 1:] / std  # [E, T, S]
    samples = fc.obs[:, :, 1:] / std  # [E, N, T, S]
    real_step = np.arange(T)[None, :] < data.lengths[:, None]  # [E, T]
    counts = real_step.sum(0)

    def per_step(x: np.ndarray) -> np.ndarray:  # [E, T, S] -> [T, S], over the real steps
        return (x * real_step[..., None]).sum(0) / np.maximum(counts, 1)[:, None]

    dim_mse = per_step((samples.mean(1) - real) ** 2)
    dim_stay = per_step((data.obs[:, :1] / std - real) ** 2)  # persistence: s stays at s_0
    mse, stay_mse = dim_mse.mean(-1), dim_stay.mean(-1)  # [T]
    curve = np.sqrt(np.where(counts > 0, mse, np.nan))
    coverage = {}
    for level in (0.5, 0.9):
        lo, hi = np.quantile(samples, [(1 - level) / 2, (1 + level) / 2], axis=1)
        inside = ((real >= lo) & (real <= hi)).mean(-1)  # [E, T]
        coverage[level] = float((inside * real_step).sum() / real_step.sum())
    H = min(MMD_STEPS, int(data.lengths.min()))
    mmd = _mmd2(real[:, :H].reshape(E, -1), samples[:, 0, :H].reshape(E, -1))
    k_step = {k: float(curve[k - 1]) for k in STEPS if k <= T and counts[k - 1] > 0}
    # where nothing moved by step k persistence is exact and the score undefined: NaN
    moved = dim_stay > 1e-12
    ratio = np.where(moved, dim_mse / np.where(moved, dim_stay, 1.0), np.nan)  # [T, S]
    skill = {
        k: float(1 - mse[k - 1] / stay_mse[k - 1]) if stay_mse[k - 1] > 1e-12 else math.nan
        for k in k_step
    }
    dim_skill = {k: 1 - ratio[k - 1] for k in k_step}
    return Validation(name, E, k_step, coverage, mmd, curve, skill, dim_skill)


def validation_lines(results: list[Validation]) -> list[str]:
    """A Markdown table of the validations."""
    ks = sorted({k for r in results for k in r.k_step})
    head = ["data", "episodes", *(f"{k}-step error" for k in ks)]
    head += [
        "50% coverage",
        "90% coverage",
        "MMD^2",
        "skill vs persistence (" + "/".join(map(str, ks)) + " steps)",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in results:
        cells = [r.name, str(r.episodes)]
        cells += [f"{r.k_step[k]:.3f}" if k in r.k_step else "-" for k in ks]
        cells += [f"{r.coverage[0.5]:.2f}", f"{r.coverage[0.9]:.2f}", f"{r.mmd:.4f}"]
        cells.append(" / ".join(f"{r.skill[k]:.2f}" if k in r.skill else "-" for k in ks))
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def skill_warnings(results: list[Validation]) -> list[str]:
    """One line per data set with state dims the model forecasts no better than
    persistence (skill <= 0) at the furthest reported step up to `SKILL_STEP`: the part
    of the state whose forecasts are not to be trusted, however small the average error."""
    lines = []
    for r in results:
        steps = [k for k in r.dim_skill if k <= SKILL_STEP]
        if not steps:
            continue
        k = max(steps)
        dims = [i for i, x in enumerate(r.dim_skill[k]) if np.isfinite(x) and x <= 0]
        if dims:
            worst = ", ".join(f"{i} ({r.dim_skill[k][i]:+.2f})" for i in dims)
            lines.append(
                f"{r.name}: no skill at {k} steps in state dims {worst}: their forecasts are "
                "no closer to what happened than the state staying put"
            )
    return lines


def validation_figure(results: list[Validation], path: Path) -> Path:
    """The error of the samples' mean against the steps into the forecast, per data set,
    as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from competency._io import atomic_write

    fig, ax = plt.subplots(figsize=(6, 3.5))
    for r in results:
        t = np.arange(1, len(r.error_curve) + 1)
        cover = f"50%/90% covered {r.coverage[0.5]:.0%}/{r.coverage[0.9]:.0%}"
        ax.plot(t, r.error_curve, label=f"{r.name} ({cover})")
    ax.set_xlabel("steps into the open-loop forecast")
    ax.set_ylabel("RMSE of the mean (data stds)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    out = atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
    plt.close(fig)
    return out
