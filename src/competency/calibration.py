"""Probabilities a user can bank on: a model's forecasts checked and corrected against a few
real runs of the agent.

Three results, each with a guarantee that holds whatever the world model's bias, under one
assumption: the real runs start from exchangeable draws of the same start distribution as
the starts they are used for (a run's start is drawn, the agent runs, the outcome is kept).

- `Recalibration`: a map from the model's probability to a calibrated one, fitted on real
  runs (Platt scaling of the forecast's logit, shrunk towards the identity, and used only
  where a likelihood-ratio test says the runs contradict the model). Why not isotonic,
  Venn-Abers or histogram binning: measured on the quick run's five variants
  (docs/results/calibration.md, "What was tried"), those nonparametric maps cost
  0.005-0.025 of Brier at K <= 100 real runs on models already close to calibrated, and
  with unlimited runs the best monotone map gains at most 0.008; the gated two-parameter map
  loses at most a few 1e-4 where the model is calibrated and gains where it is biased.
- `Certificate`: on held-out real runs, the calibration error of the calibrated
  probabilities at B equal-width bins (the ECE that `metrics.expected_calibration_error`
  estimates) with a distribution-free upper bound: each bin's success rate gets a
  Clopper-Pearson interval (Bonferroni over the bins), and the bins' weights and mean
  probabilities come from forecasts at many unlabelled starts, with Hoeffding's and
  Weissman's bounds for their own sampling. `runs_needed` says how many held-out runs make
  the bound at most epsilon.
- `SuccessRate`: the agent's success rate over the start distribution by prediction-powered
  inference (Angelopoulos et al., Science 2023, computed with `ppi_py`): forecasts at many
  unlabelled starts plus the real outcomes give an interval valid whatever the model's bias
  (asymptotically: a CLT interval, here with Student's quantile), printed
  beside the exact Clopper-Pearson interval of the real runs alone and the number of real
  runs the forecasts are worth.

Starts that the trust check flags (`competency.trust`) are left out of the map's fit and of
the certificate, and counted: the calibration does not cover them.
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import minimize
from scipy.special import expit
from scipy.stats import beta, binomtest, chi2, norm
from scipy.stats import t as student_t

from competency._io import atomic_write, first_line, read_bytes
from competency.data import load_trajectories
from competency.data.minari import is_minari, load_data
from competency.envs import env_config
from competency.errors import FileFormatError, InputError
from competency.forecast import forecast
from competency.models import WorldModel
from competency.outcomes import met, probability
from competency.policies import Policy
from competency.rollout import rollout
from competency.seeds import calibration_seeds
from competency.tasks import Task
from competency.trust import SAMPLES, flagged
from competency.types import Trajectories
from competency.version import __version__

PRIOR_STD = 0.2
"""The std of the Gaussian prior of the map's slope (about 1) and intercept (about 0): a few
real runs move the map little, a few hundred that contradict the model move it where they
say."""

TEST_LEVEL = 0.002
"""The map is used only where the likelihood-ratio test of "the model is calibrated" (slope
1, intercept 0) rejects at this level; elsewhere the model's probability stands. Each false
alarm costs a calibrated model a little: at 0.01 the map was measurably worse, by 1e-4 of
Brier, on two calibrated rows at K = 300 (docs/results/calibration.md)."""

BINS = 10
"""Equal-width bins of the certificate's calibration error."""

FORMAT = "competency.calibration"
FORMAT_VERSION = 1


def _probabilities(p: np.ndarray, what: str) -> np.ndarray:
    p = np.asarray(p, dtype=np.float64)
    if p.ndim != 1:
        raise InputError(f"{what} must be a 1-D array, got shape {p.shape}")
    if not np.isfinite(p).all() or (p < 0).any() or (p > 1).any():
        raise InputError(f"{what} must be probabilities in [0, 1] (found NaN or out of range)")
    return p


def _outcomes(o: np.ndarray, n: int, what: str = "outcomes") -> np.ndarray:
    o = np.asarray(o, dtype=np.float64)
    if o.shape != (n,):
        raise InputError(f"{what} must be [{n}], one per run, got shape {o.shape}")
    if not np.isin(o, (0.0, 1.0)).all():
        raise InputError(f"{what} must each be 0 or 1 (success), found NaN or other values")
    return o


def _logit(p: np.ndarray, n_samples: int) -> np.ndarray:
    """The logit of a probability from ``n_samples`` forecasts, kept off 0 and 1 by half a
    forecast (a probability of 0 of 100 forecasts is below 1%, not impossible)."""
    eps = 0.5 / n_samples
    q = np.clip(p, eps, 1 - eps)
    return np.log(q) - np.log1p(-q)


@dataclass(frozen=True)
class Recalibration:
    """``g(p) = sigmoid(slope * logit(p) + intercept)`` where `applied`, else ``g(p) = p``.

    Fitted by `fit_recalibration` on K real runs: the maximum a posteriori slope and
    intercept under `PRIOR_STD`, their covariance (the inverse Hessian) for the interval."""

    slope: float
    intercept: float
    covariance: tuple[tuple[float, float], tuple[float, float]]
    applied: bool
    """The runs contradicted the model (the likelihood-ratio test rejected at `level`)."""
    statistic: float
    """The likelihood-ratio statistic of the fitted map against the identity (2 dof)."""
    p_value: float
    n_runs: int
    n_samples: int
    """Forecasts behind each probability (the logit's clip)."""
    level: float = TEST_LEVEL

    def __call__(self, p: np.ndarray) -> np.ndarray:
        """``[B]`` calibrated probabilities of the model's ``p [B]``."""
        p = _probabilities(p, "probabilities")
        if not self.applied:
            return p
        return expit(self.slope * _logit(p, self.n_samples) + self.intercept)

    def interval(self, p: np.ndarray, confidence: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
        """``[B]`` lower and upper ends of the calibrated probability's interval: the map's
        own uncertainty from K runs (delta method on the logit scale)."""
        p = _probabilities(p, "probabilities")
        x = _logit(p, self.n_samples)
        a, b = (self.slope, self.intercept) if self.applied else (1.0, 0.0)
        cov = np.asarray(self.covariance)
        sd = np.sqrt(np.maximum(cov[0, 0] * x**2 + 2 * cov[0, 1] * x + cov[1, 1], 0.0))
        z = a * x + b
        q = norm.ppf(0.5 + confidence / 2)
        g = self(p)
        return np.minimum(expit(z - q * sd), g), np.maximum(expit(z + q * sd), g)


def _nll(w: np.ndarray, x: np.ndarray, o: np.ndarray) -> float:
    z = w[0] * x + w[1]
    return float(np.sum(np.logaddexp(0.0, z) - o * z))


def fit_recalibration(
    p: np.ndarray,
    outcomes: np.ndarray,
    n_samples: int,
    prior_std: float = PRIOR_STD,
    level: float = TEST_LEVEL,
) -> Recalibration:
    """Fit the map of the model's probabilities ``p [K]`` at K real runs' starts to their
    outcomes ``[K]`` (1: success); ``n_samples``: forecasts behind each probability."""
    p = _probabilities(p, "forecast probabilities")
    if len(p) == 0:
        raise InputError("calibration needs at least one real run, got 0")
    o = _outcomes(outcomes, len(p))
    if n_samples < 1:
        raise InputError(f"n_samples must be >= 1, got {n_samples}")
    if not 0 < level < 1:
        raise InputError(f"the test level must be in (0, 1), got {level}")
    x = _logit(p, n_samples)
    prior = np.array([1.0, 0.0])

    def objective(w: np.ndarray) -> tuple[float, np.ndarray]:
        z = w[0] * x + w[1]
        r = expit(z) - o
        grad = np.array([r @ x, r.sum()]) + (w - prior) / prior_std**2
        return _nll(w, x, o) + float(((w - prior) ** 2).sum()) / (2 * prior_std**2), grad

    w = minimize(objective, prior, jac=True, method="L-BFGS-B").x
    s = expit(w[0] * x + w[1])
    h = s * (1 - s)
    design = np.stack([x, np.ones_like(x)], 1)  # [K, 2]
    hessian = design.T @ (h[:, None] * design) + np.eye(2) / prior_std**2
    cov = np.linalg.inv(hessian)
    statistic = max(0.0, 2 * (_nll(prior, x, o) - _nll(w, x, o)))
    p_value = float(chi2.sf(statistic, 2))
    return Recalibration(
        slope=float(w[0]),
        intercept=float(w[1]),
        covariance=((float(cov[0, 0]), float(cov[0, 1])), (float(cov[1, 0]), float(cov[1, 1]))),
        applied=p_value < level,
        statistic=statistic,
        p_value=p_value,
        n_runs=len(p),
        n_samples=int(n_samples),
        level=level,
    )


def _bin_of(p: np.ndarray, bins: int) -> np.ndarray:
    return np.minimum((p * bins).astype(np.int64), bins - 1)


def _clopper_pearson(k: np.ndarray, n: np.ndarray, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact two-sided ``1 - alpha`` intervals of ``k`` successes in ``n`` runs; [0, 1] where
    ``n`` is 0."""
    k, n = np.asarray(k, float), np.asarray(n, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        low = np.where(k > 0, beta.ppf(alpha / 2, k, n - k + 1), 0.0)
        high = np.where(k < n, beta.ppf(1 - alpha / 2, k + 1, n - k), 1.0)
    return np.nan_to_num(low, nan=0.0), np.nan_to_num(high, nan=1.0)


@dataclass(frozen=True)
class Certificate:
    """The calibration error of calibrated probabilities, measured on held-out real runs,
    with its distribution-free upper bound (all per-bin arrays ``[B]``)."""

    ece: float
    """The plug-in ECE of the held-out runs: sum over bins of n_b / n |mean o - mean g|."""
    bound: float
    """With probability at least `confidence` the true ECE at these bins is at most this."""
    confidence: float
    n_runs: int
    """Held-out runs it was made from (flagged starts left out)."""
    n_starts: int
    """Unlabelled starts whose forecasts weigh the bins."""
    counts: list[int]
    successes: list[int]
    weights: list[float]
    """Each bin's share of the unlabelled starts."""
    mean_p: list[float]
    """Each bin's mean calibrated probability over the unlabelled starts."""
    low: list[float]
    high: list[float]
    """Each bin's simultaneous Clopper-Pearson interval of its success rate."""

    @property
    def bins(self) -> int:
        return len(self.counts)


def certify(
    p_held: np.ndarray,
    o_held: np.ndarray,
    p_starts: np.ndarray,
    bins: int = BINS,
    confidence: float = 0.95,
    starts_exact: bool = False,
) -> Certificate:
    """The `Certificate` of calibrated probabilities ``p_held [n]`` at held-out runs with
    outcomes ``o_held [n]``; ``p_starts [M]``: the same map's probabilities at M unlabelled
    starts, which give the bins' weights and mean probabilities.

    The bound: with the bins fixed beforehand, the held-out outcomes in bin b are
    independent draws of its success rate, so Clopper-Pearson at ``alpha / (2 B')`` (B' the
    bins the starts reach) bounds every bin's rate at once with probability ``1 - alpha /
    2``; the starts' bin shares (Weissman et al.'s L1 bound) and bin means (Hoeffding, range
    1/B) take the other ``alpha / 2``. ``starts_exact``: the starts are the whole start
    distribution (a benchmark's finite set of starts), so their shares and means are exact
    and all of ``alpha`` goes to the bins' rates."""
    p_held = _probabilities(p_held, "held-out probabilities")
    o_held = _outcomes(o_held, len(p_held), "held-out outcomes")
    p_starts = _probabilities(p_starts, "the starts' probabilities")
    if bins < 1:
        raise InputError(f"the certificate needs at least 1 bin, got {bins}")
    if len(p_starts) == 0:
        raise InputError("the certificate needs forecasts at one unlabelled start at least")
    if not 0 < confidence < 1:
        raise InputError(f"the confidence must be in (0, 1), got {confidence}")
    alpha = 1 - confidence
    b_held, b_starts = _bin_of(p_held, bins), _bin_of(p_starts, bins)
    m = np.bincount(b_starts, minlength=bins).astype(float)  # [B]
    weights = m / m.sum()
    mean_p = np.bincount(b_starts, p_starts, bins) / np.maximum(m, 1)
    n = np.bincount(b_held, minlength=bins)
    k = np.bincount(b_held, o_held, bins).round().astype(np.int64)
    reached = int((m > 0).sum())
    share = 1.0 if starts_exact else 0.5  # of alpha, for the bins' rates
    low, high = _clopper_pearson(k, n, share * alpha / reached)
    # the bin means' sampling, Hoeffding for values within one bin's width
    slack = 0.0 if starts_exact else np.sqrt(np.log(4 * reached / alpha) / (2 * m.clip(1))) / bins
    err = np.maximum(high - (mean_p - slack), (mean_p + slack) - low)
    err = np.where(m > 0, np.clip(err, 0, 1), 0.0)
    l1 = (
        0.0
        if starts_exact
        else math.sqrt(2 * (reached * math.log(2) + math.log(4 / alpha)) / m.sum())
    )
    bound = min(1.0, float(weights @ err) + l1 * float(err.max()))
    held_mean = np.bincount(b_held, p_held, bins)
    ece = float(np.abs(np.bincount(b_held, o_held, bins) - held_mean).sum() / max(len(p_held), 1))
    return Certificate(
        ece=ece,
        bound=bound,
        confidence=confidence,
        n_runs=len(p_held),
        n_starts=len(p_starts),
        counts=n.tolist(),
        successes=k.tolist(),
        weights=weights.tolist(),
        mean_p=mean_p.tolist(),
        low=low.tolist(),
        high=high.tolist(),
    )


def planned_starts(cert: Certificate, n: int = 1000) -> np.ndarray:
    """``[~n]`` probabilities spread over the bins as the certificate's starts were (each
    bin's mean probability, repeated by its share): what `runs_needed` plans for."""
    counts = np.round(np.asarray(cert.weights) * n).astype(np.int64)
    return np.repeat(np.asarray(cert.mean_p), counts)


def runs_needed(
    epsilon: float,
    bins: int = BINS,
    confidence: float = 0.95,
    p_starts: np.ndarray | None = None,
    limit: int = 10**7,
) -> int:
    """The held-out real runs after which a calibrated model's expected `Certificate` bound
    is at most ``epsilon``: the bins weighed as the probabilities ``p_starts`` fall (default:
    spread evenly over [0, 1]) and every bin's runs succeeding at its mean probability.

    Raises:
        InputError: ``epsilon`` outside (0, 1), or not reachable within ``limit`` runs.
    """
    if not 0 < epsilon < 1:
        raise InputError(f"epsilon must be in (0, 1), got {epsilon}")
    if not 0 < confidence < 1:
        raise InputError(f"the confidence must be in (0, 1), got {confidence}")
    if p_starts is None:
        p_starts = (np.arange(100 * bins) + 0.5) / (100 * bins)
    p_starts = _probabilities(p_starts, "the starts' probabilities")
    b = _bin_of(p_starts, bins)
    m = np.bincount(b, minlength=bins)
    weights, reached = m / m.sum(), int((m > 0).sum())
    mean_p = np.bincount(b, p_starts, bins) / np.maximum(m, 1)
    alpha = 1 - confidence

    def bound(n: int) -> float:
        n_b = np.floor(n * weights)
        k = np.round(n_b * mean_p)
        low, high = _clopper_pearson(k, n_b, alpha / (2 * reached))
        err = np.where(m > 0, np.maximum(high - mean_p, mean_p - low), 0.0)
        return float(weights @ err)

    n = bins
    while bound(n) > epsilon:
        n *= 2
        if n > limit:
            raise InputError(
                f"a bound of {epsilon:g} needs more than {limit:,} held-out runs at "
                f"{bins} bins; ask for a looser bound or fewer bins"
            )
    lo, hi = n // 2, n
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if bound(mid) > epsilon else (lo, mid)
    return hi


@dataclass(frozen=True)
class SuccessRate:
    """The agent's success rate over the start distribution: the prediction-powered
    estimate and interval, and what the real runs say alone."""

    estimate: float
    low: float
    high: float
    real_rate: float
    real_low: float
    real_high: float
    """The Clopper-Pearson interval of the real runs alone."""
    n_real: int
    n_starts: int
    effective_runs: float
    """How many real runs alone would give an interval as narrow as the prediction-powered
    one (the real runs times the ratio of the two CLT variances)."""
    confidence: float


def success_rate(
    p_real: np.ndarray,
    outcomes: np.ndarray,
    p_starts: np.ndarray,
    confidence: float = 0.95,
) -> SuccessRate:
    """`SuccessRate` from the model's probabilities at the K real runs' starts ``p_real
    [K]``, their outcomes ``[K]``, and its probabilities at M unlabelled starts ``p_starts
    [M]`` drawn from the same distribution. The model's own probabilities, never a map
    fitted on the same runs, so that the interval's guarantee holds."""
    from ppi_py import ppi_mean_ci, ppi_mean_pointestimate  # numba: only when asked for

    p_real = _probabilities(p_real, "forecast probabilities")
    if len(p_real) < 2:
        raise InputError(f"the success rate needs at least 2 real runs, got {len(p_real)}")
    o = _outcomes(outcomes, len(p_real))
    p_starts = _probabilities(p_starts, "the starts' probabilities")
    if len(p_starts) < 2:
        raise InputError("the success rate needs forecasts at 2 unlabelled starts at least")
    if not 0 < confidence < 1:
        raise InputError(f"the confidence must be in (0, 1), got {confidence}")
    n = len(o)
    # Plain PPI (lambda = 1), not PPI++'s power tuning: the tuned lambda is fitted on the same
    # runs, and its interval covered 0.936-0.94 at K = 50 on the Pusher over 2000 repeats,
    # plain PPI's 0.96-0.97 at a 5% wider interval. The interval is a CLT one: Student's
    # quantile at n - 1 dof in place of the normal's (docs/results/calibration.md).
    lam = 1.0
    alpha = 2 * float(norm.sf(student_t.ppf(0.5 + confidence / 2, n - 1)))
    low, high = ppi_mean_ci(o, p_real, p_starts, alpha=alpha, lam=lam)
    estimate = ppi_mean_pointestimate(o, p_real, p_starts, lam=lam)
    c_low, c_high = ppi_mean_ci(o, p_real, p_starts, alpha=alpha, lam=0.0)
    width, c_width = float(high[0] - low[0]), float(c_high[0] - c_low[0])
    k = int(o.sum())
    ci = binomtest(k, len(o)).proportion_ci(confidence_level=confidence, method="exact")
    effective = len(o) * (c_width / width) ** 2 if width > 0 else float("inf")
    return SuccessRate(
        estimate=float(np.clip(estimate[0], 0, 1)),
        low=float(np.clip(low[0], 0, 1)),
        high=float(np.clip(high[0], 0, 1)),
        real_rate=k / len(o),
        real_low=float(ci.low),
        real_high=float(ci.high),
        n_real=len(o),
        n_starts=len(p_starts),
        effective_runs=float(effective),
        confidence=confidence,
    )


@dataclass(frozen=True)
class Calibration:
    """A model's calibration on real runs of one agent on one task: the map, its certificate
    and the success rate, with what it covers. `save` writes it beside the checkpoint."""

    task: str
    agent: str
    model: str
    checkpoint_sha256: str
    """The checkpoint it was made for: another checkpoint's assessments never use it."""
    map: Recalibration
    certificate: Certificate
    success_rate: SuccessRate
    n_real: int
    """Real runs in all (fit, held out and flagged)."""
    n_fit: int
    flagged_real: int
    """Real runs whose starts the trust check flags: left out of the fit and certificate."""
    flagged_starts: int
    holdout: float
    seed: int
    version: str = field(default=__version__)

    def applies_to(self, task: str, agent: str) -> bool:
        """Whether it calibrates this task's agent."""
        return task == self.task and agent == self.agent

    def probability(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``[B]`` calibrated probabilities of the model's ``p [B]``, and their interval's
        lower and upper ends at the certificate's confidence."""
        low, high = self.map.interval(p, self.certificate.confidence)
        return self.map(p), low, high

    def save(self, path: str | Path) -> Path:
        """Write it as JSON (atomically)."""
        text = json.dumps({"format": FORMAT, "format_version": FORMAT_VERSION, **asdict(self)})
        atomic_write(path, lambda tmp: tmp.write_text(text + "\n"))
        return Path(path)


def sidecar(checkpoint: str | Path) -> Path:
    """Where a checkpoint's calibration lives: ``rvae.pt`` -> ``rvae.pt.calibration.json``."""
    checkpoint = Path(checkpoint)
    return checkpoint.with_name(checkpoint.name + ".calibration.json")


def load_calibration(path: str | Path, checkpoint_sha256: str | None = None) -> Calibration:
    """Read a `Calibration` written by `Calibration.save`.

    Raises:
        FileFormatError: missing, damaged, of another format, or (given
            ``checkpoint_sha256``) made for another checkpoint.
    """
    path = Path(path)
    try:
        raw = json.loads(path.read_text())
        if raw.get("format") != FORMAT:
            raise ValueError("not a calibration file")
        if raw.get("format_version") != FORMAT_VERSION:
            raise FileFormatError(
                f"{path} is calibration format {raw.get('format_version')}, this version "
                f"reads {FORMAT_VERSION}: run `competency calibrate` again"
            )
        m = raw["map"]
        m["covariance"] = tuple(tuple(r) for r in m["covariance"])
        fields = {k: raw[k] for k in Calibration.__dataclass_fields__ if k in raw}
        fields.update(
            map=Recalibration(**m),
            certificate=Certificate(**raw["certificate"]),
            success_rate=SuccessRate(**raw["success_rate"]),
        )
        cal = Calibration(**fields)
    except FileFormatError:
        raise
    except OSError as e:
        raise FileFormatError(f"cannot read {path}: {e.strerror or e}") from None
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        raise FileFormatError(f"{path} is not a calibration file, or is damaged ({e})") from None
    if checkpoint_sha256 is not None and cal.checkpoint_sha256 != checkpoint_sha256:
        raise FileFormatError(
            f"{path} was made for another checkpoint (its sha256 differs): run "
            "`competency calibrate` on this one"
        )
    return cal


def fit_all(
    p_real: np.ndarray,
    outcomes: np.ndarray,
    p_starts: np.ndarray,
    n_samples: int,
    *,
    flagged_real: np.ndarray | None = None,
    flagged_starts: np.ndarray | None = None,
    holdout: float = 0.5,
    bins: int = BINS,
    confidence: float = 0.95,
    seed: int = 0,
    starts_exact: bool = False,
) -> tuple[Recalibration, Certificate, SuccessRate, int]:
    """The three results from probabilities alone: the model's ``p_real [K]`` at the real
    runs' starts with their ``outcomes [K]``, its ``p_starts [M]`` at unlabelled starts, and
    which of each the trust check flags (``[K]``, ``[M]`` bools).

    The unflagged runs are split at random (``seed``) into a fit part and a held-out part
    (``holdout`` of them) for the certificate; the success rate uses every run and start.
    ``starts_exact``: as in `certify`. Returns ``(map, certificate, success_rate, runs in
    the fit)``."""
    p_real = _probabilities(p_real, "forecast probabilities")
    K = len(p_real)
    if K == 0:
        raise InputError("calibration needs at least one real run, got 0")
    o = _outcomes(outcomes, K)
    p_starts = _probabilities(p_starts, "the starts' probabilities")
    if not 0 < holdout < 1:
        raise InputError(
            f"--holdout is the held-out share of the real runs, in (0, 1), got {holdout}"
        )
    flag_r = np.zeros(K, bool) if flagged_real is None else np.asarray(flagged_real, bool)
    flag_s = (
        np.zeros(len(p_starts), bool)
        if flagged_starts is None
        else np.asarray(flagged_starts, bool)
    )
    kept = np.flatnonzero(~flag_r)
    n_held = int(round(holdout * len(kept)))
    if len(kept) - n_held < 1 or n_held < 1:
        raise InputError(
            f"{len(kept)} real run(s) the trust check covers (of {K}): too few to fit a map and "
            "hold some out; give more real runs"
        )
    if bins > n_held:
        raise InputError(
            f"{bins} bins for {n_held} held-out real runs: give fewer bins (--bins) or more runs"
        )
    if (~flag_s).sum() == 0:
        raise InputError("the trust check flags every unlabelled start: nothing to certify")
    order = np.random.default_rng(seed).permutation(kept)
    fit, held = order[n_held:], order[:n_held]
    recal = fit_recalibration(p_real[fit], o[fit], n_samples)
    p_cert = recal(p_starts[~flag_s])
    cert = certify(recal(p_real[held]), o[held], p_cert, bins, confidence, starts_exact)
    rate = success_rate(p_real, o, p_starts, confidence)
    return recal, cert, rate, len(fit)


def calibrated_text(cal: Calibration, p: float, flagged: bool = False) -> str:
    """``"calibrated: 81% (95% interval 74-87%, on 200 real runs; model alone 87%)"``, or, for
    a start the trust check flags, that the calibration does not cover it."""
    runs = f"{cal.n_real} real runs"
    if flagged:
        return f"calibration on {runs} does not cover this start (low trust); model alone {p:.0%}"
    g, low, high = (float(x[0]) for x in cal.probability(np.array([p])))
    level = f"{100 * cal.certificate.confidence:.0f}%"
    return (
        f"calibrated: {100 * g:.0f}% ({level} interval {100 * low:.0f}-{100 * high:.0f}%, on "
        f"{runs}; model alone {100 * p:.0f}%)"
    )


def certificate_lines(cal: Calibration) -> list[str]:
    """The certificate and the success rate in words."""
    c, r, m = cal.certificate, cal.success_rate, cal.map
    level = f"{100 * c.confidence:.0f}%"
    mapped = (
        f"the runs contradict the model (p = {m.p_value:.3f}): calibrated p = sigmoid("
        f"{m.slope:.2f} logit(p) {m.intercept:+.2f})"
        if m.applied
        else f"the runs do not contradict the model (p = {m.p_value:.2f}): its probabilities stand"
    )
    lines = [
        f"map fitted on {cal.n_fit} of {cal.n_real} real runs: {mapped}",
        f"certificate on {c.n_runs} held-out runs: ECE {c.ece:.3f} at {c.bins} bins; "
        f"{level} upper bound {c.bound:.3f}",
        f"success rate over the start distribution: {100 * r.estimate:.1f}% ({level} interval "
        f"{100 * r.low:.1f}-{100 * r.high:.1f}%, prediction-powered from {r.n_real} real runs "
        f"and forecasts at {r.n_starts} starts; the real runs alone: {100 * r.real_rate:.1f}% "
        f"[{100 * r.real_low:.1f}-{100 * r.real_high:.1f}%]; the forecasts are worth "
        f"{r.effective_runs:.0f} real runs)",
    ]
    if cal.flagged_real or cal.flagged_starts:
        lines.append(
            f"not covered: {cal.flagged_real} real run(s) and {cal.flagged_starts} start(s) the "
            "trust check flags (left out of the map and the certificate)"
        )
    return lines


@dataclass(frozen=True)
class RealRuns:
    """K real runs of the agent: where each started and whether it succeeded."""

    s0: np.ndarray
    """``[K, S]`` starting states."""
    params: dict[str, np.ndarray]
    """Task parameters, name -> ``[K, P]`` (the env's own snapshot included, if recorded)."""
    outcomes: np.ndarray
    """``[K]`` 1 where the run met the task's success criterion."""


def real_runs(task: Task, policy: Policy, n: int, seed: int = 0, device: str = "cpu") -> RealRuns:
    """``n`` real runs of ``policy`` on ``task`` from fresh draws of its start distribution
    (`seeds.calibration_seeds`), scored on its success criterion."""
    if n < 1:
        raise InputError(f"calibration needs at least one real run, got {n}")
    runs = rollout(task.make_env(), policy, calibration_seeds(seed, n, 0), task.horizon,
                   device=device)  # fmt: skip
    return runs_of(task, runs)


def _config(config: object) -> dict[str, str] | None:
    """An env's config, each entry as canonical JSON (tuples and lists alike, nested dicts
    flattened to ``a.b``); None where unknown."""
    if not isinstance(config, dict):
        return None
    flat: dict[str, str] = {}
    for key, value in config.items():
        if isinstance(value, dict):
            flat.update({f"{key}.{k}": v for k, v in (_config(value) or {}).items()})
        else:
            flat[key] = json.dumps(value, default=str)
    return flat


def runs_of(task: Task, runs: Trajectories, source: str = "the runs") -> RealRuns:
    """`RealRuns` of logged trajectories of the agent (`cp.rollout`'s, saved or not), scored
    on ``task``'s success criterion; refused where their horizon is not the task's."""
    if runs.horizon != task.horizon:
        raise InputError(
            f"{source} run {runs.horizon} steps, task {task.name} {task.horizon}: the success "
            "criterion is judged over the task's horizon"
        )
    if not np.isfinite(runs.obs).all():
        raise InputError(f"{source} hold NaN or infinite states")
    made_in, runs_in = _config(env_config(task.make_env())), _config(runs.meta.get("env_config"))
    if runs_in is not None and runs_in != made_in:
        keys = sorted(k for k in set(made_in) | set(runs_in) if made_in.get(k) != runs_in.get(k))
        differ = [f"{k} {runs_in.get(k)} (the task: {made_in.get(k)})" for k in keys]
        raise InputError(f"{source} are runs of another task: their env has {'; '.join(differ)}")
    return RealRuns(runs.obs[:, 0], dict(runs.params), met(task.success, runs).astype(float))


def load_runs(path: str | Path, task: Task, env_id: str) -> RealRuns:
    """Real runs from a file: trajectories saved with `save_trajectories` (a rollout's), a
    local Minari dataset of the agent's episodes (``minari:<id>`` or its folder), or an
    ``.npz`` of starts and outcomes alone (``s0 [K, S]``, ``outcomes [K]`` of 0/1, and
    ``param_<name> [K, P]`` for task parameters) for runs logged without their trajectories.

    Raises:
        FileFormatError: missing, damaged, or of another env.
        InputError: of another horizon, or with NaN or non-0/1 outcomes.
    """
    if is_minari(path):
        return runs_of(task, load_data(path, env_id, task.horizon), str(path))
    raw = read_bytes(path, "runs file")
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            names = set(z.files)
            plain = {k: z[k] for k in names if k in ("s0", "outcomes") or k.startswith("param_")}
    except Exception as e:  # numpy, zipfile and zlib raise many types for a damaged file
        raise FileFormatError(
            f"{path} is not an .npz file of runs, or is damaged ({first_line(e)})"
        ) from None
    if "outcomes" not in names:
        return runs_of(task, load_trajectories(path, env_id=env_id), str(path))
    s0 = np.asarray(plain.get("s0", np.zeros((0, 0))), dtype=np.float64)
    o = np.asarray(plain["outcomes"], dtype=np.float64)
    if s0.ndim != 2 or len(s0) != len(o):
        raise InputError(f"{path}: s0 must be [K, S] and outcomes [K], got {s0.shape}, {o.shape}")
    if not np.isfinite(s0).all():
        raise InputError(f"{path}: s0 holds NaN or infinite states")
    _outcomes(o, len(o), f"{path}: outcomes")
    params = {k.removeprefix("param_"): v for k, v in plain.items() if k.startswith("param_")}
    return RealRuns(s0, params, o)


def calibrate(
    model: WorldModel,
    task: Task,
    policy: Policy,
    runs: RealRuns,
    *,
    agent: str = "",
    checkpoint_sha256: str = "",
    n_starts: int = 1000,
    n_samples: int = 100,
    holdout: float = 0.5,
    bins: int = BINS,
    confidence: float = 0.95,
    seed: int = 0,
    device: str = "cpu",
) -> Calibration:
    """Calibrate ``model``'s forecasts of ``policy`` on ``task`` against real ``runs``.

    Forecasts ``n_samples`` trajectories from each run's start and from ``n_starts``
    unlabelled starts drawn from the task's start distribution, checks each against the
    model's training data (`competency.trust`), and fits, certifies and estimates as
    `fit_all` does.

    Args:
        model: the world model (a `load_model` checkpoint).
        task: what the agent is asked to do; its success criterion is calibrated.
        policy: the agent, as it ran the real runs.
        runs: the real runs (`real_runs`, `runs_of`, `load_runs`).
        agent: recorded, so that only the same agent's assessments use the calibration.
        checkpoint_sha256: recorded, so that only assessments with the same checkpoint use
            the calibration.
    """
    K = len(runs.outcomes)
    if K == 0:
        raise InputError("calibration needs at least one real run, got 0")
    if n_starts < 2:
        raise InputError(f"--starts must be at least 2, got {n_starts}")
    if runs.s0.shape[1] != model.state_dim:
        raise InputError(
            f"the runs' states have {runs.s0.shape[1]} dims, the model's {model.state_dim}"
        )
    s_starts, p_params = task.instances(calibration_seeds(seed, n_starts, 1))

    def probabilities(s0: np.ndarray, params: dict[str, np.ndarray]) -> tuple[np.ndarray, ...]:
        keep = min(n_samples, SAMPLES)
        fc = forecast(model, policy, s0, task.horizon, n_samples, seed, device=device,
                      params=params, evaluate=[task.success], keep=keep)  # fmt: skip
        return probability(fc, task.success), flagged(model, fc, task.dt, task.success)

    p_real, flag_real = probabilities(runs.s0, runs.params)
    p_starts, flag_starts = probabilities(s_starts, p_params)
    recal, cert, rate, n_fit = fit_all(
        p_real, runs.outcomes, p_starts, n_samples, flagged_real=flag_real,
        flagged_starts=flag_starts, holdout=holdout, bins=bins, confidence=confidence, seed=seed,
    )  # fmt: skip
    return Calibration(
        task=task.name,
        agent=agent,
        model=model.name,
        checkpoint_sha256=checkpoint_sha256,
        map=recal,
        certificate=cert,
        success_rate=rate,
        n_real=K,
        n_fit=n_fit,
        flagged_real=int(flag_real.sum()),
        flagged_starts=int(flag_starts.sum()),
        holdout=holdout,
        seed=seed,
    )
