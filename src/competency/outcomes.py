"""Outcomes: criteria as pure batched functions of trajectories, probabilities, statements.

A criterion maps ``obs [..., T+1, S]`` and ``actions [..., T, A]`` to a bool per trajectory
``[...]``; an outcome maps them to a number per trajectory. Both work unchanged on real
`Trajectories` (``[E, ...]``) and on a `Forecast` (``[B, N, ...]``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.stats import binomtest

from competency.errors import InputError
from competency.types import Forecast

CriterionFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Criterion:
    """A yes/no outcome of a trajectory, with the words for a statement about it.

    Attributes:
        name: short id (``"upright"``).
        fn: ``fn(obs[..., T+1, S], actions[..., T, A]) -> bool[...]``.
        description: completes "87% confidence that ...", e.g. "the pole stays upright for 4.0 s".
    """

    name: str
    fn: CriterionFn
    description: str

    def __call__(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        return evaluate_criterion(self.fn, obs, actions, self.name)


@dataclass(frozen=True)
class Outcome:
    """A numeric outcome of a trajectory (a time, a speed), and criteria built from it.

    Attributes:
        name: short id (``"time_upright"``).
        fn: ``fn(obs, actions) -> float[...]``.
        unit: printed after values ("s", "m/s").
        description: what it measures ("time the pole stays upright").
    """

    name: str
    fn: CriterionFn
    unit: str
    description: str

    def __call__(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        values = np.asarray(self.fn(obs, actions), dtype=np.float64)
        return _per_trajectory(values, obs, f"outcome {self.name!r}", "value")

    def at_least(self, value: float, description: str) -> Criterion:
        """The criterion ``outcome >= value``."""
        return Criterion(f"{self.name}>={value:g}", lambda o, a: self(o, a) >= value, description)

    def at_most(self, value: float, description: str) -> Criterion:
        """The criterion ``outcome <= value``."""
        return Criterion(f"{self.name}<={value:g}", lambda o, a: self(o, a) <= value, description)


def _per_trajectory(values: np.ndarray, obs: np.ndarray, name: str, kind: str) -> np.ndarray:
    """``values``, checked to hold one ``kind`` per trajectory of ``obs [..., T+1, S]``."""
    expected = obs.shape[:-2]
    if values.shape != expected:
        raise InputError(
            f"{name} returned shape {list(values.shape)}, expected one {kind} per "
            f"trajectory {list(expected)}"
        )
    return values


def evaluate_criterion(
    fn: CriterionFn, obs: np.ndarray, actions: np.ndarray, name: str = "criterion"
) -> np.ndarray:
    """``fn(obs, actions)`` checked to be one bool per trajectory (``obs.shape[:-2]``)."""
    values = _per_trajectory(np.asarray(fn(obs, actions)), obs, name, "bool")
    if values.dtype != bool:
        if not np.all(np.isin(values, (0, 1))):
            raise InputError(f"{name} must return booleans (or 0/1), got {values.dtype} values")
        values = values.astype(bool)
    return values


def probability(fc: Forecast, criterion: Criterion | CriterionFn) -> np.ndarray:
    """``[B]`` the fraction of each instance's N forecasts that meet ``criterion``."""
    return successes(fc, criterion) / fc.n_samples


def successes(fc: Forecast, criterion: Criterion | CriterionFn) -> np.ndarray:
    """``[B]`` how many of each instance's N forecasts meet ``criterion``."""
    met = evaluate_criterion(criterion, fc.obs, fc.actions, getattr(criterion, "name", "criterion"))
    return met.sum(axis=1)


@dataclass(frozen=True)
class Statement:
    """A competency statement: a probability with its 95% interval, in words."""

    probability: float
    low: float
    high: float
    n: int
    text: str

    def __str__(self) -> str:
        return self.text


def interval(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a proportion ``k / n`` (scipy)."""
    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


def statement(
    k: int, n: int, description: str, confidence: float = 0.95, runs: str = "forecasts"
) -> Statement:
    """ "87% confidence (95% interval 80-92%, 100 forecasts) that <description>" from k of n
    trajectories (``runs`` names them)."""
    if n < 1 or not 0 <= k <= n:
        raise InputError(f"a statement needs 0 <= k <= n and n >= 1, got k={k}, n={n}")
    p = k / n
    lo, hi = interval(k, n, confidence)
    level = f"{100 * confidence:.0f}%"
    text = (
        f"{100 * p:.0f}% confidence ({level} interval {100 * lo:.0f}-{100 * hi:.0f}%, "
        f"{n} {runs}) that {description}"
    )
    return Statement(p, lo, hi, n, text)


def statements(fc: Forecast, criterion: Criterion) -> list[Statement]:
    """One `Statement` per instance of ``fc`` about ``criterion``."""
    return [
        statement(int(k), fc.n_samples, criterion.description) for k in successes(fc, criterion)
    ]
