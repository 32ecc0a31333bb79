"""Ground truth from the real environment and every model's scores on it (paper section
IV; docs/design.md "Evaluation protocol"); the rollouts are `competency.rollout`'s, the
metrics `competency.metrics`'s.

An instance is a reset seed: it fixes the starting state and the hidden draws (the noise
level of a stochastic episode). Per instance: the observed outcome ``o`` from one real
rollout of that seed; the true probability ``p`` from R further real rollouts from the same
starting state with fresh hidden draws; the forecast probability ``f`` from N forecasts.
Brier = mean (f - o)^2; the oracle's Brier, mean p(1 - p) estimated without bias from the R
rollouts, is the floor no model can beat in expectation.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np
import torch
from sklearn.calibration import calibration_curve

from competency import seeds as streams
from competency.agent import Policy, bind_policy
from competency.errors import InputError
from competency.forecast import forecast
from competency.metrics import (
    CALIBRATION_BINS,
    UNCERTAIN,
    CalibrationBins,
    MeanInterval,
    Paired,
    bootstrap_interval,
    brier_decomposition,
    brier_score,
    calibration_bins,
    expected_calibration_error,
    mean_interval,
    oracle_brier,
    paired_differences,
    paired_interval,
    rerun_brier,
    uncertain_fraction,
)
from competency.models.base import WorldModel
from competency.outcomes import met, probability, values, variance_split
from competency.rollout import MAX_ROWS, oracle_seeds, real_successes, rollout
from competency.tasks import Task
from competency.types import Params

__all__ = [  # the metrics and rollouts, as they were importable from here
    "CALIBRATION_BINS",
    "MAX_ROWS",
    "UNCERTAIN",
    "CalibrationBins",
    "REFERENCE",
    "Evaluation",
    "ModelScore",
    "Statistics",
    "bootstrap_interval",
    "brier_decomposition",
    "brier_score",
    "calibration_bins",
    "expected_calibration_error",
    "ground_truth",
    "oracle_brier",
    "oracle_seeds",
    "outcome_samples",
    "paired_interval",
    "real_successes",
    "rerun_brier",
    "rerun_scores",
    "rollout",
    "score_model",
    "scored_errors",
    "score_probabilities",
    "statistics",
    "uncertain_fraction",
]

REFERENCE = "rvae"
"""The model whose per-instance Brier every other model's is subtracted from (the paper's)."""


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
    n_samples: int = 0
    """Forecasts per instance behind ``probabilities``."""
    epistemic_share: float | None = None
    """An ensemble's: the members' disagreement beyond their sampling noise, as a share of
    the forecasts' variance, summed over instances (`epistemic_share`; None: one model)."""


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

    def with_score(self, score: ModelScore) -> Evaluation:
        """A new evaluation with ``score`` beside the others (and its forecasts' N)."""
        return replace(self, scores={**self.scores, score.model: score}, n_samples=score.n_samples)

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


def rerun_scores(ev: Evaluation) -> dict[str, np.ndarray]:
    """Model -> ``[B]`` per-instance Brier against the R re-runs (`rerun_brier`)."""
    return {
        k: rerun_brier(s.probabilities, ev.true_successes, ev.n_real) for k, s in ev.scores.items()
    }


def scored_errors(ev: Evaluation) -> dict[str, np.ndarray]:
    """Model -> ``[B]`` per-instance squared error against the one scored run."""
    o = ev.outcomes.astype(np.float64)
    return {k: (s.probabilities - o) ** 2 for k, s in ev.scores.items()}


@dataclass(frozen=True)
class Statistics:
    """What the reports of an evaluation state beyond its scores, computed once
    (`statistics`): per model, the Brier against the R re-runs with its 95% bootstrap
    interval, and the paired differences ``reference - other`` on both Briers."""

    rerun: dict[str, np.ndarray]
    """Model -> ``[B]`` per-instance Brier against the re-runs."""
    scored: dict[str, np.ndarray]
    """Model -> ``[B]`` per-instance squared error against the scored run."""
    rerun_brier: dict[str, MeanInterval]
    """Model -> the mean of ``rerun`` and its 95% bootstrap interval."""
    paired_rerun: dict[str, Paired]
    """Other model -> ``reference - other`` on ``rerun``, with its 95% paired interval."""
    paired_scored: dict[str, Paired]
    """The same on ``scored``."""
    reference: str = REFERENCE


def statistics(ev: Evaluation, reference: str = REFERENCE) -> Statistics:
    """The `Statistics` of ``ev``'s scores (the paired differences in the scores' order)."""
    rerun, scored = rerun_scores(ev), scored_errors(ev)
    return Statistics(
        rerun=rerun,
        scored=scored,
        rerun_brier={k: mean_interval(v) for k, v in rerun.items()},
        paired_rerun=paired_differences(rerun, ev.scores, reference),
        paired_scored=paired_differences(scored, ev.scores, reference),
        reference=reference,
    )


def ground_truth(
    task: Task,
    policy: Policy,
    n_instances: int,
    n_real: int,
    seed: int = 0,
    device: str | torch.device = "cpu",
    progress: bool = False,
    start: int = 0,
) -> Evaluation:
    """Draw the instances and their real outcomes: one scored rollout each, R for p
    (``progress``: bars with ETA); ``start``: the instances ``start`` to ``start +
    n_instances - 1`` of ``seed`` (one chunk of them: `competency.experiment`)."""
    if n_instances < 1:
        raise InputError(f"n_instances must be >= 1, got {n_instances}")
    if n_real < 2:
        raise InputError(f"n_real must be >= 2 (the oracle needs two rollouts), got {n_real}")
    if start < 0:
        raise InputError(f"start must be >= 0, got {start}")
    env = task.make_env()
    t0 = time.perf_counter()
    seeds = streams.instance_seeds(seed, start + n_instances)[start:]
    real = rollout(env, policy, seeds, task.horizon, device=device, progress=progress)
    o = met(task.success, real)
    s0 = real.obs[:, 0]
    k = real_successes(
        env, policy, task.success, s0, seeds, n_real, task.horizon, device, real.params, progress
    )
    ev = Evaluation(
        task=task.name,
        agent=bind_policy(policy).name,
        instance_seeds=seeds,
        s0=s0,
        outcomes=o,
        true_successes=k,
        n_real=n_real,
        n_samples=0,  # no forecasts yet: `with_score` sets it
        oracle=oracle_brier(k, n_real),
        params=real.params,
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
    """Forecast every instance of ``ev`` with ``model`` and score it against the truth
    (`Evaluation.with_score` adds the score)."""
    t0 = time.perf_counter()
    fc = forecast(
        model, policy, ev.s0, task.horizon, n_samples, seed, device=device, params=ev.params
    )
    f = probability(fc, task.success)
    return score_probabilities(ev, f, name or model.name, n_samples, time.perf_counter() - t0, seed)


def score_probabilities(
    ev: Evaluation,
    f: np.ndarray,
    name: str,
    n_samples: int,
    seconds: float = 0.0,
    seed: int = 0,
    members: np.ndarray | None = None,
) -> ModelScore:
    """The scores of forecast probabilities ``f [B]`` of model ``name`` against ``ev``'s
    outcomes (Brier, its bootstrap interval, ECE, calibration curve, decomposition; of an
    ensemble, with its members' probabilities ``members [B, E]``, the epistemic share);
    `Evaluation.with_score` adds them to an evaluation."""
    f = np.asarray(f, np.float64)
    o = ev.outcomes.astype(np.float64)
    sq = (f - o) ** 2
    frac, mean_pred = calibration_curve(o, f, n_bins=CALIBRATION_BINS, strategy="uniform")
    return ModelScore(
        model=name,
        probabilities=f,
        brier=brier_score(f, ev.outcomes),
        brier_interval=bootstrap_interval(sq, seed=seed),
        ece=expected_calibration_error(f, o),
        calibration=(mean_pred, frac),
        seconds=seconds,
        decomposition=brier_decomposition(f, o),
        n_samples=n_samples,
        epistemic_share=None if members is None else epistemic_share(members, n_samples),
    )


def epistemic_share(members: np.ndarray, n_samples: int) -> float:
    """The between-member variance of the members' probabilities ``[B, E]`` (each member
    weighted equally, each from ``n_samples / E`` forecasts) beyond what drawing those
    forecasts alone spreads them by, as a share of the total variance of the outcome,
    summed over the instances (`competency.outcomes.Uncertainty.beyond_sampling`)."""
    E = members.shape[1]
    n = np.full(members.shape, max(n_samples / E, 2.0))
    p, _, between, sampling = variance_split(members, n)
    total = (p * (1 - p)).sum()
    # summed before clipping: clipped per instance, the noise would only ever add
    return float(max((between - sampling).sum(), 0.0) / total) if total > 0 else 0.0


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
