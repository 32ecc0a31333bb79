"""Which agent should I send? Every agent's P(success) from the same starts, forecast with
the same seeds, their paired differences, and the agent to send: the one whose lower
confidence bound is highest, so that a probability resting on few samples is not chosen
over a surer one of nearly the same size.

The intervals are of the forecasts' sampling (N per agent and start), not of the model's
error: `competency calibrate` measures that on real runs. The same seed gives every agent's
forecasts the same draws of the model's randomness (a recurrent VAE's episode latent is drawn
before the agent acts), so the paired interval of a difference (Newcombe's, for paired
proportions) is narrower than the two intervals side by side.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import norm

from competency.agent import Policy
from competency.errors import InputError
from competency.forecast import forecast
from competency.models import WorldModel
from competency.outcomes import met
from competency.tasks import Task
from competency.types import Params


def wilson(k: np.ndarray, n: int, confidence: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score interval of ``k / n``, elementwise."""
    z = norm.ppf(0.5 + confidence / 2)
    k = np.asarray(k, np.float64)
    centre = (k + z * z / 2) / (n + z * z)
    half = z * np.sqrt(k * (n - k) / n + z * z / 4) / (n + z * z)
    return np.clip(centre - half, 0, 1), np.clip(centre + half, 0, 1)


def paired_difference(
    a: np.ndarray, b: np.ndarray, confidence: float = 0.95
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and interval of ``P(a) - P(b)`` per row of paired successes ``a, b [B, N]``
    (Newcombe 1998, method 10: the two Wilson intervals joined with the pairs'
    correlation)."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    n = a.shape[-1]
    both, only_a = (a & b).sum(-1), (a & ~b).sum(-1)
    only_b, neither = (~a & b).sum(-1), (~a & ~b).sum(-1)
    pa, pb = (both + only_a) / n, (both + only_b) / n
    la, ua = wilson(both + only_a, n, confidence)
    lb, ub = wilson(both + only_b, n, confidence)
    margins = (both + only_a) * (only_b + neither) * (both + only_b) * (only_a + neither)
    phi = np.divide(
        both * neither - only_a * only_b,
        np.sqrt(margins.astype(np.float64)),
        out=np.zeros(len(pa)),
        where=margins > 0,
    )
    down = np.sqrt(np.maximum((pa - la) ** 2 - 2 * phi * (pa - la) * (ub - pb) + (ub - pb) ** 2, 0))
    up = np.sqrt(np.maximum((ua - pa) ** 2 - 2 * phi * (ua - pa) * (pb - lb) + (pb - lb) ** 2, 0))
    d = pa - pb
    return d, np.maximum(d - down, -1), np.minimum(d + up, 1)


@dataclass(frozen=True)
class Comparison:
    """Every agent's forecast P(success) from each start, and the agent to send."""

    agents: tuple[str, ...]
    successes: np.ndarray
    """``[G, B, N]`` whether each agent's forecast sample met the task's success."""
    confidence: float = 0.95

    @property
    def probability(self) -> np.ndarray:
        """``[G, B]`` P(success) of each agent from each start."""
        return self.successes.mean(-1)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``[G, B]`` the Wilson interval of each probability."""
        return wilson(self.successes.sum(-1), self.successes.shape[-1], self.confidence)

    @property
    def choice(self) -> np.ndarray:
        """``[B]`` the agent to send from each start (an index of ``agents``): the highest
        lower bound (ties: the agent given first)."""
        return self.bounds()[0].argmax(0)

    def difference(self, a: int, b: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``[B]`` mean and paired interval of P(agent a) - P(agent b) per start."""
        return paired_difference(self.successes[a], self.successes[b], self.confidence)

    def lines(self, start: int) -> list[str]:
        """What the comparison says of one start: each agent, then the choice and whether its
        lead over the runner-up is measurable."""
        low, high = self.bounds()
        p = self.probability
        rows = [
            f"{name}: {p[g, start]:.0%} ({self.confidence:.0%} interval "
            f"{low[g, start]:.0%}-{high[g, start]:.0%})"
            for g, name in enumerate(self.agents)
        ]
        best = int(self.choice[start])
        if len(self.agents) > 1:
            others = [g for g in np.argsort(-p[:, start], kind="stable") if g != best]
            runner = int(others[0])
            d, lo, hi = (x[start] for x in self.difference(best, runner))
            real = "measurably" if lo > 0 else "not measurably"
            rows.append(
                f"send {self.agents[best]}: {d:+.0%} over {self.agents[runner]} "
                f"(paired interval {lo:+.0%} to {hi:+.0%}; {real} better)"
            )
        return rows


def compare(
    model: WorldModel,
    task: Task,
    policies: dict[str, Policy],
    s0: np.ndarray,
    n_samples: int = 100,
    seed: int = 0,
    *,
    params: Params | None = None,
    confidence: float = 0.95,
    device: str | None = None,
) -> Comparison:
    """Forecast each of ``policies`` (name -> agent) from the starts ``s0 [B, S]`` with the
    same ``seed``, and score each sample on ``task.success``.

    Raises:
        InputError: no agent, or ``confidence`` outside (0, 1).
    """
    if not policies:
        raise InputError("compare needs at least one agent")
    if not 0 < confidence < 1:
        raise InputError(f"confidence must lie in (0, 1), got {confidence}")
    out = []
    for policy in policies.values():
        fc = forecast(
            model,
            policy,
            s0,
            task.horizon,
            n_samples,
            seed,
            device=device,
            params=params,
            evaluate=[task.success],
            keep=1,
        )
        out.append(np.asarray(met(task.success, fc)))
    return Comparison(tuple(policies), np.stack(out), confidence)
