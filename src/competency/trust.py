"""When not to trust a forecast: how far the states and actions it visits lie from the
data the world model was trained on, and how far an ensemble's members disagree.

`train` keeps a sample of the training transitions' normalised ``[s_t, a_t]`` in the
model (`competency.support.attach_support`, saved in its checkpoint) and the radius within
which held-out training transitions find their k-th nearest neighbour in it. A forecast
step whose ``[s, a]`` lies farther than that radius from the sample is off the data: there
the model extrapolates, and nothing it was shown says how well. `trust` scores each
instance by how far its forecasts go beyond the radius and says when the forecast leaves the data.

Where the data's episodes end before the horizon (a robot that falls), the support also
keeps where they end: the range of the states the episodes ran through, on each side
of each dim beyond which the states they ended at lie (a hopper's height below 0.7). A
forecast does not stop there: past a fall it goes on into states no data hold, whether or
not the fall was right, and a score over the whole forecast calls every falling forecast
off the data. `trust` reads a forecast only up to its first checked state beyond that
range, as a real run ends there and is padded (on Hopper, Walker2d and
InvertedDoublePendulum forecasts the same as the envs' own rules for 97-100% of them;
docs/results/models.md, robots that fall). Data whose episodes all run to the horizon keep
no ends, and their trust is as before.

Off the data a forecast is not always wrong, and on it not always right; what does pick out
the forecasts that miss the re-runs is the members' disagreement (measured in
docs/results/ensembles-trust.md). Given a criterion and an ensemble's forecast, `trust`
also measures how far the members' own probabilities of it spread beyond what their
sampling alone gives, and a spread above `DISAGREE` is low trust too.

Neither says well which forecasts are most likely wrong by much. Given a criterion,
`Trust.risk` ranks them: a model's error moves a probability ``f`` most where ``f`` is near
1/2 (an error ``e`` in its log-odds moves it by about ``f (1 - f) e``), so ``risk = f (1 -
f)``, of an ensemble's pooled forecast. Both the distance from the data and the members'
disagreement were tried in it and made the ranking worse in those runs: on Walker2d every
forecast leaves the data, by amounts that say nothing of its error; on CartPole trained on
3,000 episodes the forecasts from starts far off the data were right; and on the falling
rows an ensemble's members agree where they miss (docs/results/models.md, the trust check
at R = 50). Where data are scarce the disagreement does pick out misses, and `low` warns
of it. It is a ranking, not a probability, and it does not warn: an even-odds forecast
is often right, and a warning on every one would mean nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from competency.errors import InputError
from competency.models.ensemble import members_of
from competency.outcomes import Criterion, CriterionFn, probability, uncertainty
from competency.support import NEIGHBOURS, first_end, knn, transitions
from competency.types import Forecast

DISAGREE = 0.15
"""An ensemble's members disagree where the std of their probabilities, beyond the part
their sampling explains, exceeds this."""
SAMPLES, CHECKS = 20, 25
"""`trust` checks the first SAMPLES forecasts of each instance at CHECKS evenly spaced
steps: enough to see a forecast leave the data, at a small share of the forecast's cost."""


def _owner(model: torch.nn.Module) -> torch.nn.Module:
    """The model that holds the support: an ensemble's first member (all hold the same)."""
    return members_of(model)[0]


def has_support(model: torch.nn.Module) -> bool:
    """Whether ``model`` keeps its training data's support (checkpoints before 0.4 do not)."""
    return "support" in _owner(model)._buffers


def warning_for(
    model: torch.nn.Module,
    fc: Forecast,
    dt: float,
    b: int = 0,
    criterion: Criterion | CriterionFn | None = None,
) -> str:
    """`Trust.warning` of instance ``b`` of ``fc``; ``""`` where there is nothing to check
    (no support kept and no ensemble to disagree)."""
    if not has_support(model) and (criterion is None or fc.members is None):
        return ""
    return trust(model, fc, dt, criterion).warning(b)


def flagged(
    model: torch.nn.Module,
    fc: Forecast,
    dt: float,
    criterion: Criterion | CriterionFn | None = None,
) -> np.ndarray:
    """``[B]`` `Trust.low` of every instance of ``fc``; all False where there is nothing to
    check (no support kept and no ensemble to disagree)."""
    if not has_support(model) and (criterion is None or fc.members is None):
        return np.zeros(fc.obs.shape[0], bool)
    return trust(model, fc, dt, criterion).low


@dataclass(frozen=True)
class Trust:
    """How far each instance's forecasts leave the training data, and how far an
    ensemble's members disagree (all ``[B]``)."""

    score: np.ndarray
    """The mean over the checked forecasts of their largest distance from the data, in
    support radii, each up to where it ends (`ended`): below 1 the forecasts stay where the
    model was trained (nan: the model keeps no support)."""
    leaves_at: np.ndarray
    """The time (s) by which half the checked forecasts have left the data (inf: never)."""
    disagreement: np.ndarray | None = None
    """The std of the members' probabilities of the criterion beyond their sampling noise
    (`competency.outcomes.Uncertainty.beyond_sampling`); None without a criterion or an
    ensemble."""
    members: int = 1
    """How many members the forecast's models had."""
    ended: np.ndarray | None = None
    """The share of the checked forecasts that end before the horizon, at a state beyond
    the range of the data's where their episodes ended (None: the data's episodes all ran
    to the horizon, or the model keeps no support)."""
    probability: np.ndarray | None = None
    """The forecast probability of the criterion (None without a criterion)."""

    @property
    def disagree(self) -> np.ndarray:
        """``[B]`` True where the members disagree by more than `DISAGREE`."""
        if self.disagreement is None:
            return np.zeros(len(self.score), bool)
        return self.disagreement > DISAGREE

    @property
    def low(self) -> np.ndarray:
        """``[B]`` True where half the forecasts leave the data or the members disagree."""
        return np.isfinite(self.leaves_at) | self.disagree

    @property
    def risk(self) -> np.ndarray | None:
        """``[B]`` how likely each forecast is to be far from the truth, as a ranking (higher:
        likelier): ``f (1 - f)`` (the module's docstring says why nothing else is in it);
        None without a criterion."""
        if self.probability is None:
            return None
        f = self.probability
        return np.round(f * (1 - f), 12)  # rounded, so that f and 1 - f tie exactly

    def warning(self, b: int) -> str:
        """``"low trust: the forecast leaves the training data at t = 1.2 s"`` and/or ``"the
        5 models disagree (std 0.21 of p beyond sampling)"`` for instance ``b``, or ``""``."""
        reasons = []
        if np.isfinite(self.leaves_at[b]):
            at = self.leaves_at[b]
            reasons.append(f"the forecast leaves the training data at t = {at:.1f} s")
        if self.disagree[b]:
            reasons.append(
                f"the {self.members} models disagree (std {self.disagreement[b]:.2f} of p "
                "beyond sampling)"
            )
        return "low trust: " + " and ".join(reasons) if reasons else ""


@torch.no_grad()
def trust(
    model: torch.nn.Module,
    fc: Forecast,
    dt: float,
    criterion: Criterion | CriterionFn | None = None,
) -> Trust:
    """`Trust` of the forecasts ``fc`` of ``model`` (``dt`` seconds a step): where they
    leave the data of a model trained by this version's `train`, which keeps its data's
    support, and, given a ``criterion``, the forecasts' probability of it (for `Trust.risk`)
    and, of an ensemble's forecast, how far its members disagree about it."""
    B = fc.obs.shape[0]
    disagreement, members, f = None, 1, None
    if criterion is not None and fc.members is not None:
        u = uncertainty(fc, criterion)  # its pooled probability too: the criterion read once
        disagreement, members, f = np.sqrt(u.beyond_sampling), u.members.shape[1], u.probability
    elif criterion is not None:
        f = probability(fc, criterion)
    if not has_support(model):
        if disagreement is None:
            raise InputError(
                f"the {fc.model} model keeps no sample of its training data (trained before "
                "competency 0.4): retrain it to see where its forecasts leave the data"
            )
        nowhere = np.full(B, np.nan), np.full(B, np.inf)
        return Trust(*nowhere, disagreement, members, probability=f)
    score, leaves_at, ended = _distance(_owner(model), fc, dt)
    return Trust(score, leaves_at, disagreement, members, ended, probability=f)


def _distance(
    owner: torch.nn.Module, fc: Forecast, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """`Trust.score`, `Trust.leaves_at` and `Trust.ended` of ``fc`` against ``owner``'s
    support."""
    B, N, T1, S = fc.obs.shape
    T = T1 - 1
    n = min(N, SAMPLES)
    steps = np.unique(np.linspace(0, T - 1, min(T, CHECKS)).round().astype(int))
    C = len(steps)
    device = owner.device
    obs = torch.as_tensor(np.ascontiguousarray(fc.obs[:, :n]), device=device)
    actions = torch.as_tensor(np.ascontiguousarray(fc.actions[:, :n]), device=device)
    points = transitions(owner, obs, actions)[:, :, steps]  # [B, n, C, S+A]
    d = knn(points.reshape(-1, points.shape[-1]), owner.support, NEIGHBOURS)
    r = (d / owner.support_radius.clamp_min(1e-12)).reshape(B, n, C).cpu().numpy()
    ended = None
    if "support_ends" in owner._buffers:
        ends = first_end(owner.support_ends, points[..., :S]).cpu().numpy()  # [B, n]
        live = ends[..., None] > np.arange(C)  # [B, n, C]
        ended = (~live[..., -1]).mean(-1)
        r = np.where(live, r, 0.0)  # what follows an end is padding, as in a real run
    score = r.max(-1).mean(-1)
    left = np.maximum.accumulate(r > 1, axis=-1).mean(1) >= 0.5  # [B, C]
    first = np.where(left.any(-1), steps[np.argmax(left, -1)] * dt, np.inf)
    return score, first, ended
