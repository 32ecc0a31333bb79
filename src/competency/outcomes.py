"""Outcomes: criteria as pure batched functions of trajectories, probabilities, statements.

A criterion maps ``obs [..., T+1, S]`` and ``actions [..., T, A]`` to a bool per trajectory
``[...]``; an outcome maps them to a number per trajectory. Both work unchanged on real
`Trajectories` (``[E, ...]``) and on a `Forecast` (``[B, N, ...]``). A task with parameters
(the Pusher's target) passes them as keywords, each ``[K, P]`` aligned to broadcast against
``obs`` (`competency.types.align_params`): ``fn(obs, actions, target=[B, 1, 1, 2])``.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.stats import binomtest

from competency.errors import InputError, unknown
from competency.types import (
    Forecast,
    Params,
    Trajectories,
    align_params,
    missing_params,
    task_only,
)

CriterionFn = Callable[..., np.ndarray]
"""``fn(obs, actions, **params) -> [...]``."""


@dataclass(frozen=True)
class Criterion:
    """A yes/no outcome of a trajectory, with the words for a statement about it.

    Attributes:
        name: short id (``"upright"``).
        fn: ``fn(obs[..., T+1, S], actions[..., T, A], **params) -> bool[...]``.
        description: completes "87% confidence that ...", e.g. "the pole stays upright for 4.0 s".
    """

    name: str
    fn: CriterionFn
    description: str

    def __call__(
        self, obs: np.ndarray, actions: np.ndarray, params: Params | None = None
    ) -> np.ndarray:
        return evaluate_criterion(self.fn, obs, actions, self.name, params)


@dataclass(frozen=True)
class Outcome:
    """A numeric outcome of a trajectory (a time, a speed), and criteria built from it.

    Attributes:
        name: short id (``"time_upright"``).
        fn: ``fn(obs, actions, **params) -> float[...]``.
        unit: printed after values ("s", "m/s").
        description: what it measures ("time the pole stays upright").
    """

    name: str
    fn: CriterionFn
    unit: str
    description: str

    def __call__(
        self, obs: np.ndarray, actions: np.ndarray, params: Params | None = None
    ) -> np.ndarray:
        _require(self.fn, params, f"outcome {self.name!r}")
        values = np.asarray(
            self.fn(obs, actions, **align_params(params or {}, obs)), dtype=np.float64
        )
        return _per_trajectory(values, obs, f"outcome {self.name!r}", "value")

    def at_least(self, value: float, description: str) -> Criterion:
        """The criterion ``outcome >= value``."""
        return Criterion(
            f"{self.name}>={value:g}",
            lambda o, a, **p: self.fn(o, a, **p) >= value,
            description,
        )

    def at_most(self, value: float, description: str) -> Criterion:
        """The criterion ``outcome <= value``."""
        return Criterion(
            f"{self.name}<={value:g}",
            lambda o, a, **p: self.fn(o, a, **p) <= value,
            description,
        )


def _require(fn: CriterionFn, params: Params | None, name: str) -> None:
    missing = missing_params(fn, params or {})
    if missing:
        raise InputError(
            f"{name} needs the task parameter {missing[0]!r} of the runs (pass params=, or "
            "use cp.met / cp.values on Trajectories or a Forecast that carry them)"
        )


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
    fn: Criterion | CriterionFn,
    obs: np.ndarray,
    actions: np.ndarray,
    name: str = "criterion",
    params: Params | None = None,
) -> np.ndarray:
    """``fn(obs, actions, **params)`` checked to be one bool per trajectory
    (``obs.shape[:-2]``); ``params`` name -> ``[K, P]``, aligned against ``obs`` here."""
    if isinstance(fn, Criterion):
        fn, name = fn.fn, fn.name
    _require(fn, params, name)
    values = np.asarray(fn(obs, actions, **align_params(params or {}, obs)))
    values = _per_trajectory(values, obs, name, "bool")
    if values.dtype != bool:
        if not np.all(np.isin(values, (0, 1))):
            raise InputError(f"{name} must return booleans (or 0/1), got {values.dtype} values")
        values = values.astype(bool)
    return values


def _evaluated(item: Criterion | CriterionFn | Outcome, runs: Trajectories | Forecast):
    """What a forecast evaluated of ``item`` while it ran, or None where it keeps every
    trajectory to evaluate it on; an error where it keeps neither."""
    if not isinstance(runs, Forecast):
        return None
    if item in runs.results:
        return runs.results[item]
    if runs.complete:
        return None
    if isinstance(item, Criterion | Outcome):
        name = item.name
    else:  # a plain function; a callable object may have no name
        name = getattr(item, "__name__", "this criterion")
    raise InputError(
        f"the forecast kept the trajectories of {runs.obs.shape[1]} of its {runs.n_samples} "
        f"samples and did not evaluate {name!r}: pass it in forecast(evaluate=[...])"
    )


def met(criterion: Criterion | CriterionFn, runs: Trajectories | Forecast) -> np.ndarray:
    """Whether each trajectory of ``runs`` meets ``criterion``: ``[E]`` for real
    `Trajectories`, ``[B, N]`` for a `Forecast` (as evaluated during the forecast where it
    was asked to); the runs' task parameters go with them."""
    done = _evaluated(criterion, runs)
    if done is not None:
        return done
    return evaluate_criterion(criterion, runs.obs, runs.actions, params=runs.params)


def values(outcome: Outcome, runs: Trajectories | Forecast) -> np.ndarray:
    """``outcome`` of each trajectory of ``runs`` (``[E]`` or ``[B, N]``)."""
    done = _evaluated(outcome, runs)
    if done is not None:
        return done
    return outcome(runs.obs, runs.actions, runs.params)


def probability(fc: Forecast, criterion: Criterion | CriterionFn) -> np.ndarray:
    """``[B]`` the fraction of each instance's N forecasts that meet ``criterion``."""
    return successes(fc, criterion) / fc.n_samples


def successes(fc: Forecast, criterion: Criterion | CriterionFn) -> np.ndarray:
    """``[B]`` how many of each instance's N forecasts meet ``criterion``."""
    return met(criterion, fc).sum(axis=1)


@dataclass(frozen=True)
class Uncertainty:
    """How sure a forecast's probabilities are, per instance (all ``[B]``, members ``[B, E]``).

    With each sample's success a draw of Bernoulli(p_m) from its ensemble member m, the law
    of total variance splits the variance of the success, ``p (1 - p)``, into the mean of
    the members' own, ``sum_m w_m p_m (1 - p_m)`` (aleatoric: what the world leaves to
    chance) and the variance between members, ``sum_m w_m (p_m - p)^2`` (epistemic: what
    the models do not know), with ``w_m`` the share of the instance's samples member m
    forecast. A single model has one member and no epistemic share. Each member's
    probability is estimated from its own N/E samples, so their spread holds that sampling
    noise too (`sampling`, in expectation ``sum_m w_m (1 - w_m) p_m (1 - p_m) / n_m``):
    `beyond_sampling` is the epistemic variance less it.
    """

    probability: np.ndarray
    """The pooled probability, `probability`."""
    members: np.ndarray
    """``[B, E]`` each member's probability from its own samples."""
    aleatoric: np.ndarray
    epistemic: np.ndarray
    sampling: np.ndarray
    """``[B]`` the between-member variance that drawing n_m forecasts per member gives on
    its own, estimated without bias from the members' probabilities."""

    @property
    def beyond_sampling(self) -> np.ndarray:
        """``[B]`` the epistemic variance beyond the sampling noise (0 where below it)."""
        return np.maximum(self.epistemic - self.sampling, 0.0)

    @property
    def total(self) -> np.ndarray:
        """``p (1 - p)``, the sum of the two shares."""
        return self.aleatoric + self.epistemic

    @property
    def epistemic_share(self) -> np.ndarray:
        """``[B]`` epistemic / total (0 where the total is 0)."""
        total = self.total
        return np.divide(self.epistemic, total, out=np.zeros_like(total), where=total > 0)


def uncertainty(fc: Forecast, criterion: Criterion | CriterionFn) -> Uncertainty:
    """The pooled probability of ``criterion`` per instance, each ensemble member's, and
    the aleatoric and epistemic shares of its variance (`Uncertainty`)."""
    hit = met(criterion, fc).astype(np.float64)  # [B, N]
    members = fc.members if fc.members is not None else np.zeros(hit.shape, np.int64)
    E = int(members.max()) + 1
    onehot = members[..., None] == np.arange(E)  # [B, N, E]
    counts = onehot.sum(1)  # [B, E]
    p_m = np.divide(
        (hit[..., None] * onehot).sum(1), counts, out=np.zeros(counts.shape), where=counts > 0
    )
    p, aleatoric, epistemic, sampling = variance_split(p_m, counts)
    return Uncertainty(p, p_m, aleatoric, epistemic, sampling)


def variance_split(
    p_m: np.ndarray, counts: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """From each member's probability ``p_m [B, E]`` and how many forecasts it rests on
    ``counts [B, E]``: the pooled probability, the aleatoric and epistemic variances, and
    the between-member variance the sampling alone gives (all ``[B]``, `Uncertainty`)."""
    w = counts / counts.sum(1, keepdims=True)
    p = (w * p_m).sum(1)
    own = p_m * (1 - p_m)  # [B, E]
    # the variance of member m's estimate, p_m (1 - p_m) / n_m, unbiased with n_m - 1
    var = np.divide(own, counts - 1, out=np.zeros(own.shape), where=counts > 1)
    sampling = (w * (1 - w) * var).sum(1)
    return p, (w * own).sum(1), (w * (p_m - p[:, None]) ** 2).sum(1), sampling


@dataclass(frozen=True)
class Statement:
    """A competency statement as numbers: a probability with its interval from ``k`` of
    ``n`` runs, about ``description``; from an ensemble, the range of its members'
    probabilities; notes that qualify it (a trust warning, a calibrated probability). Its
    words are rendered once, from these numbers (`text`)."""

    probability: float
    low: float
    high: float
    n: int
    description: str
    """What the statement is about (``the pole stays up``)."""
    runs: str = "forecasts"
    """What the ``n`` runs are, in words (``forecasts``, ``real runs``)."""
    confidence: float = 0.95
    """The interval's level."""
    models: tuple[float, float] | None = None
    """The lowest and highest member probability (None: one model)."""
    members: int = 0
    """The ensemble's members (0: one model)."""
    observed: bool = False
    """A frequency of real runs, said as ``67% of runs``, not a model's confidence."""
    notes: tuple[str, ...] = ()
    """Sentences that follow the statement, each after ``; ``."""

    @property
    def text(self) -> str:
        """ "87% confidence (95% interval 80-92%, 100 forecasts) that <description>";
        an ensemble's "...100 forecasts; the 5 models disagree: 71-95%)"; real runs' "67%
        of runs (...)"; then the notes."""
        spread = ""
        if self.models is not None:
            low, high = (f"{100 * x:.0f}" for x in self.models)
            agree = "agree" if low == high else f"disagree: {low}-{high}%"
            spread = f"; the {self.members} models {agree}"
        said = "of runs" if self.observed else "confidence"
        text = (
            f"{100 * self.probability:.0f}% {said} ({100 * self.confidence:.0f}% interval "
            f"{100 * self.low:.0f}-{100 * self.high:.0f}%, {self.n} {self.runs}{spread}) "
            f"that {self.description}"
        )
        return "; ".join([text, *self.notes])

    def __str__(self) -> str:
        return self.text


def interval(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a proportion ``k / n`` (scipy)."""
    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


def statement(
    k: int,
    n: int,
    description: str,
    confidence: float = 0.95,
    runs: str = "forecasts",
    models: np.ndarray | None = None,
    observed: bool = False,
) -> Statement:
    """The `Statement` of k of n trajectories (``runs`` names them; ``observed``: real
    runs, whose frequency it states) meeting ``description``, with its Wilson interval;
    given the members' probabilities ``models [E]`` of an ensemble, their range too."""
    if n < 1 or not 0 <= k <= n:
        raise InputError(f"a statement needs 0 <= k <= n and n >= 1, got k={k}, n={n}")
    lo, hi = interval(k, n, confidence)
    ranged = models is not None and len(models) > 1
    return Statement(
        probability=k / n,
        low=lo,
        high=hi,
        n=n,
        description=description,
        runs=runs,
        confidence=confidence,
        models=(float(np.min(models)), float(np.max(models))) if ranged else None,
        members=len(models) if ranged else 0,
        observed=observed,
    )


def statements(fc: Forecast, criterion: Criterion) -> list[Statement]:
    """One `Statement` per instance of ``fc`` about ``criterion`` (from an ensemble, with
    its members' range)."""
    k = successes(fc, criterion)
    members = uncertainty(fc, criterion).members if fc.members is not None else [None] * len(k)
    return [
        statement(int(k_b), fc.n_samples, criterion.description, models=m)
        for k_b, m in zip(k, members, strict=True)
    ]


def state_text(s0: np.ndarray, params: Params) -> str:
    """``(0.100, 0.000, ...), target (0.100, -0.100)``: a starting state ``[S]`` and its task
    parameters (name -> ``[1, P]``, the env's `SIM_STATE` left out) in words."""
    text = f"({', '.join(f'{v:.3f}' for v in s0)})"
    for name, v in task_only(params).items():
        text += f", {name} ({', '.join(f'{x:.3f}' for x in np.ravel(v))})"
    return text


def spread(values: np.ndarray, unit: str) -> str:
    """``median 2.10 s, 5-95% 1.20-3.40 s, never in 10%`` of one outcome's ``[N]`` values
    (inf: it never happened)."""
    finite = values[np.isfinite(values)]
    never = "" if len(finite) == len(values) else f", never in {1 - len(finite) / len(values):.0%}"
    if not len(finite):
        return "never" + never
    low, high = np.quantile(finite, 0.05), np.quantile(finite, 0.95)
    return f"median {np.median(finite):.2f} {unit}, 5-95% {low:.2f}-{high:.2f} {unit}{never}"


STANDARD = re.compile(
    r"^\s*(?P<name>[A-Za-z_][A-Za-z0-9_]*)\s*(?P<op><=|>=|<|>)\s*(?P<value>[^<>=\s]\S*)\s*$"
)
"""A standard: ``<outcome><op><value>``, op one of ``<= < >= >`` (``"time_to_target<=8"``)."""


@dataclass(frozen=True)
class Standard:
    """What the user asks of a numeric outcome: ``outcome op value``."""

    outcome: Outcome
    op: str
    value: float

    @property
    def lower_is_better(self) -> bool:
        return self.op in ("<", "<=")

    def __str__(self) -> str:
        return f"{self.outcome.name} {self.op} {self.value:g} {self.outcome.unit}".rstrip()


def parse_standard(text: str, outcomes: Sequence[Outcome]) -> Standard:
    """``"time_to_target<=8"`` -> `Standard`; an unknown outcome or a malformed standard is
    a one-line error."""
    match = STANDARD.match(text)
    if match is None:
        raise InputError(
            f"a standard reads <outcome><op><value> with op one of <=, <, >=, > "
            f"(time_to_target<=8), got {text!r}"
        )
    by_name = {o.name: o for o in outcomes}
    if match["name"] not in by_name:
        raise unknown("outcome", match["name"], by_name)
    try:
        value = float(match["value"])
    except ValueError:
        raise InputError(f"the standard's value must be a number, got {match['value']!r}") from None
    if not np.isfinite(value):
        raise InputError(f"the standard's value must be finite, got {match['value']!r}")
    return Standard(by_name[match["name"]], match["op"], value)


def outcome_assessment(samples: np.ndarray, standard: Standard) -> np.ndarray:
    """FaMSeC's outcome assessment of forecast outcome ``samples [..., N]`` against a
    standard, in [-1, 1]: 1, every sample meets it with room to spare; -1, none does.

    From the upper and lower partial moments (first order) of the samples about the
    standard's value z*, ``UPM = E[(margin)^+]`` and ``LPM = E[(-margin)^+]``, where the
    margin is how far a sample lies on the good side of z* (``z* - x`` for a standard
    ``x <= z*``, ``x - z*`` for ``x >= z*``):
    ``OA = 2 / (1 + exp(-ln(UPM / LPM))) - 1 = (UPM - LPM) / (UPM + LPM)``, 1 where LPM
    is 0 and -1 where UPM is 0 (Aitken, "Assured human-autonomy interaction through
    machine self-confidence", 2016; Israelsen, Ahmed et al., "A good bot always knows its
    limitations", ACM THRI 2025). FaMSeC computes the moments over ranked outcome bins,
    whose last bin bounds how far a sample can count; here the margin is bounded by
    ``|z*|`` (1 where z* is 0) instead, so that an outcome that never happens (a time of
    inf) counts as the worst bin does, not as an infinite loss. A sample exactly at z*
    adds to neither moment; where every sample is at z*, OA is 1 for a standard of ``<=``
    or ``>=`` (met) and -1 for ``<`` or ``>`` (missed).
    """
    x = np.asarray(samples, dtype=np.float64)
    if x.ndim < 1 or x.shape[-1] < 1:
        raise InputError(f"outcome samples must be [..., N] with N >= 1, got {list(x.shape)}")
    if np.isnan(x).any():
        raise InputError("outcome samples contain NaN")
    z = standard.value
    bound = abs(z) if z != 0 else 1.0
    margin = np.clip(z - x if standard.lower_is_better else x - z, -bound, bound)
    upm = np.maximum(margin, 0).mean(-1)
    lpm = np.maximum(-margin, 0).mean(-1)
    strict = standard.op in ("<", ">")
    both_zero = np.where(strict, -1.0, 1.0)
    total = upm + lpm
    return np.where(total > 0, (upm - lpm) / np.where(total > 0, total, 1.0), both_zero).astype(
        np.float64
    )


def assessment_text(samples: np.ndarray, standard: Standard) -> str:
    """``"self-confidence +0.42 (FaMSeC outcome assessment, -1 to 1) that time_to_target <=
    8 s"`` of one instance's outcome ``samples [N]``."""
    oa = float(outcome_assessment(samples, standard))
    return f"self-confidence {oa:+.2f} (FaMSeC outcome assessment, -1 to 1) that {standard}"
