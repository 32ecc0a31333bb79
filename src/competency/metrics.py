"""How well forecast probabilities match real outcomes: pure functions of arrays (paper
section IV; docs/design.md "Evaluation protocol"). ``f [B]`` forecast probabilities, ``o
[B]`` the scored runs' outcomes, ``k [B]`` successes in R re-runs per instance."""

from __future__ import annotations

from collections.abc import Iterable
from typing import NamedTuple

import numpy as np
from sklearn.metrics import brier_score_loss

from competency.errors import InputError
from competency.outcomes import interval

CALIBRATION_BINS = 10
"""Equal-width bins of forecast probability for ECE and reliability diagrams."""

UNCERTAIN = (0.05, 0.95)
"""An instance is uncertain when its true probability lies strictly between these."""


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


class Paired(NamedTuple):
    """The mean of the per-instance differences ``a - b`` of two models' scores and its 95%
    paired bootstrap interval (`paired_interval`)."""

    a: str
    b: str
    mean: float
    low: float
    high: float

    @property
    def verdict(self) -> str:
        """``lower`` where the whole interval lies below 0 (``a`` measurably lower), ``higher``
        where it lies above 0, else the empty string."""
        return "lower" if self.high < 0 else "higher" if self.low > 0 else ""


def paired_differences(
    per_instance: dict[str, np.ndarray], order: Iterable[str], reference: str
) -> dict[str, Paired]:
    """Other model -> `Paired` of ``reference - other`` on per-instance scores (name ->
    ``[B]``), for every name of ``order`` present beside ``reference``; empty where
    ``reference`` is missing."""
    if reference not in per_instance:
        return {}
    return {
        k: Paired(reference, k, *paired_interval(per_instance[reference], per_instance[k]))
        for k in order
        if k != reference and k in per_instance
    }


class MeanInterval(NamedTuple):
    """A mean over instances and its 95% bootstrap interval (`mean_interval`)."""

    mean: float
    low: float
    high: float


def mean_interval(per_instance: np.ndarray, seed: int = 0) -> MeanInterval:
    """The mean of per-instance scores ``[B]`` and its 95% bootstrap interval."""
    x = np.asarray(per_instance, np.float64)
    return MeanInterval(float(x.mean()), *bootstrap_interval(x, seed=seed))


def nearest_half(p: np.ndarray, n: int) -> np.ndarray:
    """The indices of the ``n`` true probabilities ``p [B]`` nearest 1/2, nearest first (the
    first of equals first): the instances whose statements say the most."""
    return np.argsort(np.abs(np.asarray(p, np.float64) - 0.5), kind="stable")[:n]
