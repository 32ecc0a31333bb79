"""Ground truth from the real environment, and how well forecast probabilities match it
(paper section IV; docs/design.md "Evaluation protocol").

An instance is a reset seed: it fixes the starting state and the hidden draws (the noise
level of a stochastic episode). Per instance: the observed outcome ``o`` from one real
rollout of that seed; the true probability ``p`` from R further real rollouts from the same
starting state with fresh hidden draws; the forecast probability ``f`` from N forecasts.
Brier = mean (f - o)^2; the oracle's Brier, mean p(1 - p) estimated without bias from the R
rollouts, is the floor no model can beat in expectation.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import torch
from sklearn.calibration import calibration_curve
from sklearn.metrics import brier_score_loss

from competency import seeds as streams
from competency._progress import progress_bar
from competency.data.collect import run_batched
from competency.envs import EnvLike
from competency.errors import InputError
from competency.forecast import forecast
from competency.models.base import WorldModel
from competency.outcomes import Criterion, CriterionFn, interval, met, probability, values
from competency.policies.base import Policy, check_actions, reset_policy
from competency.tasks import Task
from competency.types import Params, Trajectories

MAX_ROWS = 20_000
"""Real episodes stepped together at most."""

CALIBRATION_BINS = 10
"""Equal-width bins of forecast probability for ECE and reliability diagrams."""

UNCERTAIN = (0.05, 0.95)
"""An instance is uncertain when its true probability lies strictly between these."""

oracle_seeds = streams.rerun_seeds
"""``[B, R]`` reset seeds of each instance's R re-runs (`competency.seeds.rerun_seeds`)."""


def rollout(
    env: EnvLike,
    policy: Policy,
    seeds: Sequence[int] | np.ndarray,
    horizon: int,
    *,
    states: np.ndarray | None = None,
    params: Params | None = None,
    device: str | torch.device = "cpu",
    progress: bool = False,
) -> Trajectories:
    """Real episodes of ``policy`` in ``env``, all K stepped together.

    Args:
        env: a Gymnasium id, an Env, or a factory (1-D Box spaces).
        policy: the agent; ``policy.reset`` gets the episodes' task parameters.
        seeds: ``[K]`` reset seeds, one per episode (the instances).
        horizon: ``T``.
        states: optional ``[K, S]`` exact starting states (envs that support it, like ours).
        params: optional task parameters, name -> ``[K, P]`` (the Pusher's target), in
            place of those the seeds draw.
        device: where the policy runs.
        progress: show a progress bar with ETA.

    Returns:
        `Trajectories` obs ``[K, T+1, S]``, actions ``[K, T, A]``, the task parameters
        the episodes ran with; an episode that ended early is padded with its last
        observation, ``lengths`` says where.
    """
    seeds = np.asarray(list(seeds), dtype=np.int64)
    if len(seeds) == 0 or seeds.min() < 0 or seeds.max() >= 2**32:
        raise InputError("rollout needs at least one reset seed, each in [0, 2^32)")
    carry = None
    # the agent's own sampling (an MPC planner) is fixed by the episodes' seeds
    generator = torch.Generator(device=device).manual_seed(streams.rollout_stream(seeds))

    def act(t: int, obs: np.ndarray, task: Params) -> np.ndarray:
        nonlocal carry
        x = torch.as_tensor(obs, device=device)
        if t == 0:
            task = {k: torch.as_tensor(v, device=device) for k, v in task.items()}
            carry = reset_policy(policy, x, task, generator)
        carry, a = policy.act(carry, x)
        return check_actions(a, len(obs), x, "the policy").cpu().numpy()

    with progress_bar("real rollouts", horizon, progress) as advance:
        return run_batched(env, act, seeds, horizon, states, params, advance)


def real_successes(
    env: EnvLike,
    policy: Policy,
    criterion: Criterion | CriterionFn,
    s0: np.ndarray,
    instance_seeds: np.ndarray,
    n_real: int,
    horizon: int,
    device: str | torch.device = "cpu",
    params: Params | None = None,
    progress: bool = False,
) -> np.ndarray:
    """``[B]`` successes in R real rollouts from each starting state ``s0 [B, S]`` with its
    task parameters (name -> ``[B, P]``), with fresh hidden draws (seeds from
    `oracle_seeds`)."""
    B, S = s0.shape
    params = params or {}
    seeds = oracle_seeds(instance_seeds, n_real)  # [B, R]
    per_chunk = max(1, MAX_ROWS // n_real)
    out = np.zeros(B, np.int64)
    for i in range(0, B, per_chunk):
        j = min(B, i + per_chunk)
        traj = rollout(
            env,
            policy,
            seeds[i:j].reshape(-1),
            horizon,
            states=np.repeat(s0[i:j], n_real, 0),
            params={k: np.repeat(v[i:j], n_real, 0) for k, v in params.items()},
            device=device,
            progress=progress,
        )
        out[i:j] = met(criterion, traj).reshape(j - i, n_real).sum(1)  # [(j-i) R]
    return out


def uncertain_fraction(p: np.ndarray) -> float:
    """The fraction of true probabilities ``p [B]`` strictly inside the `UNCERTAIN` band."""
    low, high = UNCERTAIN
    return float(np.mean((p > low) & (p < high)))


def brier_score(p: np.ndarray, outcomes: np.ndarray) -> float:
    """Mean squared error of probabilities ``p [B]`` against outcomes ``[B]`` (scikit-learn)."""
    p, o = np.asarray(p, np.float64), np.asarray(outcomes)
    if p.shape != o.shape or p.ndim != 1:
        raise InputError(
            f"probabilities {list(p.shape)} and outcomes {list(o.shape)} must be "
            "two vectors of the same length"
        )
    if not np.all(np.isin(o, (0, 1))):
        raise InputError("outcomes must be 0/1 (or booleans)")
    if np.any((p < 0) | (p > 1)) or not np.all(np.isfinite(p)):
        raise InputError("probabilities must lie in [0, 1]")
    return float(brier_score_loss(o.astype(int), p, pos_label=1))


def oracle_brier(k: np.ndarray, n_real: int) -> float:
    """The oracle's Brier, mean over instances of the unbiased estimate of p(1 - p) from
    k successes in R rollouts: k (R - k) / (R (R - 1))."""
    if n_real < 2:
        raise InputError("the oracle needs at least 2 real rollouts per instance")
    k = np.asarray(k, np.float64)
    if np.any((k < 0) | (k > n_real)):
        raise InputError(f"successes must lie in [0, {n_real}]")
    return float(np.mean(k * (n_real - k) / (n_real * (n_real - 1))))


def rerun_brier(f: np.ndarray, k: np.ndarray, n_real: int) -> np.ndarray:
    """``[B]`` each instance's Brier score averaged over its R real re-runs instead of the
    one scored run: mean_r (f - o_r)^2 = f^2 - 2 f k / R + k / R, from ``k [B]`` successes.

    Its expectation is the same as the scored Brier's, (f - p)^2 + p (1 - p), but it averages
    R outcomes instead of one, so it is far less noisy, and the oracle's floor is its floor:
    its mean minus `oracle_brier` estimates mean (f - p)^2 without bias."""
    f = np.asarray(f, np.float64)
    q = np.asarray(k, np.float64) / n_real
    return f**2 - 2 * f * q + q


def bootstrap_interval(
    sq_err: np.ndarray, n_boot: int = 1000, seed: int = 0
) -> tuple[float, float]:
    """95% bootstrap interval of the mean of per-instance squared errors ``[B]``."""
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(sq_err), (n_boot, len(sq_err)))
    means = sq_err[idx].mean(1)
    return float(np.quantile(means, 0.025)), float(np.quantile(means, 0.975))


def paired_interval(
    a: np.ndarray, b: np.ndarray, n_boot: int = 2000, seed: int = 0
) -> tuple[float, float, float]:
    """Mean of the per-instance differences ``a - b`` (two models' per-instance scores on the
    same instances, ``[B]`` each) and its 95% paired bootstrap interval: the instances are
    resampled together, so the instance-to-instance spread both models share cancels and an
    interval entirely below 0 means ``a`` is measurably lower.

    Returns:
        ``(mean, low, high)``.
    """
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.shape != b.shape or a.ndim != 1 or len(a) == 0:
        raise InputError(
            f"paired scores must be two non-empty vectors of the same length, got "
            f"{list(a.shape)} and {list(b.shape)}"
        )
    d = a - b
    rng = np.random.default_rng(seed)
    means = d[rng.integers(0, len(d), (n_boot, len(d)))].mean(1)
    return float(d.mean()), float(np.quantile(means, 0.025)), float(np.quantile(means, 0.975))


def expected_calibration_error(
    p: np.ndarray, o: np.ndarray, n_bins: int = CALIBRATION_BINS
) -> float:
    """Bin-weighted mean |observed frequency - mean forecast| over equal-width bins."""
    bins = np.minimum((p * n_bins).astype(int), n_bins - 1)
    ece = 0.0
    for b in np.unique(bins):
        sel = bins == b
        ece += sel.mean() * abs(o[sel].mean() - p[sel].mean())
    return float(ece)


class CalibrationBins(NamedTuple):
    """A reliability diagram's non-empty bins, ``[K]`` each (`calibration_bins`)."""

    forecast: np.ndarray
    """Mean forecast probability of the bin's instances."""
    frequency: np.ndarray
    """Fraction of the bin's scored runs that succeeded."""
    count: np.ndarray
    """Instances in the bin."""
    low: np.ndarray
    """95% Wilson interval of ``frequency``, lower end ..."""
    high: np.ndarray
    """... and upper end."""
    rerun_frequency: np.ndarray
    """Fraction of the bin's R re-runs per instance that succeeded: the same curve against
    R outcomes per instance instead of one, far less noisy."""


def calibration_bins(
    f: np.ndarray, o: np.ndarray, k: np.ndarray, n_real: int, n_bins: int = CALIBRATION_BINS
) -> CalibrationBins:
    """The reliability diagram of forecasts ``f [B]`` over ``n_bins`` equal-width bins:
    against the scored outcomes ``o [B]`` with each bin's count and Wilson interval, and
    against the re-runs' ``k [B]`` successes of ``n_real``."""
    f, o, k = np.asarray(f, np.float64), np.asarray(o, np.float64), np.asarray(k, np.float64)
    which = np.minimum((f * n_bins).astype(int), n_bins - 1)
    rows = []
    for b in np.unique(which):
        sel = which == b
        n, hits = int(sel.sum()), int(o[sel].sum())
        low, high = interval(hits, n)
        rows.append((f[sel].mean(), hits / n, n, low, high, k[sel].sum() / (n * n_real)))
    forecast, frequency, count, low, high, rerun = (np.array(c) for c in zip(*rows, strict=True))
    return CalibrationBins(forecast, frequency, count.astype(np.int64), low, high, rerun)


@dataclass
class ModelScore:
    """One model's scores over the instances."""

    model: str
    probabilities: np.ndarray
    brier: float
    brier_interval: tuple[float, float]
    ece: float
    calibration: tuple[np.ndarray, np.ndarray]
    seconds: float
    decomposition: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Brier = reliability - resolution + uncertainty (`brier_decomposition`)."""


@dataclass
class Evaluation:
    """Ground truth and every model's scores on one task variant."""

    task: str
    agent: str
    instance_seeds: np.ndarray
    s0: np.ndarray
    outcomes: np.ndarray
    true_successes: np.ndarray
    n_real: int
    n_samples: int
    oracle: float
    params: Params = field(default_factory=dict)
    """The instances' task parameters, name -> ``[B, P]``."""
    scores: dict[str, ModelScore] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)

    @property
    def true_p(self) -> np.ndarray:
        return self.true_successes / self.n_real

    def table(self) -> list[dict[str, object]]:
        """Rows of (model, Brier, 95% interval, ECE), then the oracle's floor."""
        rows: list[dict[str, object]] = [
            {
                "model": s.model,
                "brier": s.brier,
                "low": s.brier_interval[0],
                "high": s.brier_interval[1],
                "ece": s.ece,
                "seconds": s.seconds,
            }
            for s in self.scores.values()
        ]
        rows.append(
            {
                "model": "oracle",
                "brier": self.oracle,
                "low": None,
                "high": None,
                "ece": None,
                "seconds": None,
            }
        )
        return rows


def ground_truth(
    task: Task,
    policy: Policy,
    n_instances: int,
    n_real: int,
    seed: int = 0,
    device: str | torch.device = "cpu",
    progress: bool = False,
) -> Evaluation:
    """Draw the instances and their real outcomes: one scored rollout each, R for p
    (``progress``: bars with ETA)."""
    if n_instances < 1:
        raise InputError(f"n_instances must be >= 1, got {n_instances}")
    if n_real < 2:
        raise InputError(f"n_real must be >= 2 (the oracle needs two rollouts), got {n_real}")
    env = task.make_env()
    t0 = time.perf_counter()
    seeds = streams.instance_seeds(seed, n_instances)
    real = rollout(env, policy, seeds, task.horizon, device=device, progress=progress)
    o = met(task.success, real)
    s0 = real.obs[:, 0]
    k = real_successes(
        env, policy, task.success, s0, seeds, n_real, task.horizon, device, real.params, progress
    )
    ev = Evaluation(
        task.name,
        getattr(policy, "name", type(policy).__name__),
        seeds,
        s0,
        o,
        k,
        n_real,
        0,
        oracle_brier(k, n_real),
        real.params,
    )
    ev.seconds["ground truth"] = time.perf_counter() - t0
    return ev


def score_model(
    ev: Evaluation,
    task: Task,
    model: WorldModel,
    policy: Policy,
    n_samples: int,
    seed: int = 0,
    device: str | torch.device | None = None,
    name: str | None = None,
) -> ModelScore:
    """Forecast every instance of ``ev`` with ``model`` and score it against the truth."""
    t0 = time.perf_counter()
    fc = forecast(
        model, policy, ev.s0, task.horizon, n_samples, seed, device=device, params=ev.params
    )
    f = probability(fc, task.success)
    return score_probabilities(ev, f, name or model.kind, n_samples, time.perf_counter() - t0, seed)


def brier_decomposition(f: np.ndarray, o: np.ndarray) -> tuple[float, float, float]:
    """Murphy's decomposition of the Brier score, (reliability, resolution, uncertainty),
    over the distinct forecast values (k / N), so that Brier = rel - res + unc exactly."""
    f, o = np.asarray(f, np.float64), np.asarray(o, np.float64)
    base = o.mean()
    values, which = np.unique(f, return_inverse=True)
    counts = np.bincount(which, minlength=len(values))
    freq = np.bincount(which, weights=o, minlength=len(values)) / counts
    rel = float(np.sum(counts * (values - freq) ** 2) / len(f))
    res = float(np.sum(counts * (freq - base) ** 2) / len(f))
    return rel, res, float(base * (1 - base))


def score_probabilities(
    ev: Evaluation,
    f: np.ndarray,
    name: str,
    n_samples: int,
    seconds: float = 0.0,
    seed: int = 0,
) -> ModelScore:
    """Score forecast probabilities ``f [B]`` of model ``name`` against ``ev``'s outcomes
    (Brier, its bootstrap interval, ECE, calibration curve, decomposition); kept in ``ev``."""
    f = np.asarray(f, np.float64)
    o = ev.outcomes.astype(np.float64)
    sq = (f - o) ** 2
    frac, mean_pred = calibration_curve(o, f, n_bins=CALIBRATION_BINS, strategy="uniform")
    score = ModelScore(
        name,
        f,
        brier_score(f, ev.outcomes),
        bootstrap_interval(sq, seed=seed),
        expected_calibration_error(f, o),
        (mean_pred, frac),
        seconds,
        brier_decomposition(f, o),
    )
    ev.scores[score.model] = score
    ev.n_samples = n_samples
    return score


def outcome_samples(
    task: Task,
    policy: Policy,
    models: dict[str, WorldModel],
    instance_seed: int,
    n_real: int,
    n_samples: int,
    seed: int = 0,
    device: str | torch.device = "cpu",
) -> tuple[dict[str, np.ndarray], dict[str, dict[str, np.ndarray]]]:
    """Every outcome of ``task`` for one instance: from R real rollouts of its starting
    state (fresh hidden draws) and from N forecasts of each model (paper Figure 5).

    Returns:
        real: outcome name -> ``[R]`` values; forecasts: model -> {outcome name -> ``[N]``}.
    """
    if n_real < 1 or n_samples < 1:
        raise InputError(f"need >= 1 real rollout and forecast, got {n_real} and {n_samples}")
    s0, params = task.instances([instance_seed])
    runs = rollout(
        task.make_env(),
        policy,
        oracle_seeds(np.array([instance_seed]), n_real)[0],
        task.horizon,
        states=np.repeat(s0, n_real, 0),
        params={k: np.repeat(v, n_real, 0) for k, v in params.items()},
        device=device,
    )
    real = {o.name: values(o, runs) for o in task.outcomes}
    forecasts = {}
    for kind, model in models.items():
        fc = forecast(
            model, policy, s0, task.horizon, n_samples, seed, device=device, params=params
        )
        forecasts[kind] = {o.name: values(o, fc)[0] for o in task.outcomes}
    return real, forecasts
