"""Hidden per-episode factors (an action-noise level, an arm strength): checked once, drawn
from the episode's own rng in a fixed order, so that a reset seed fixes an episode."""

from __future__ import annotations

import math

import numpy as np

from competency.errors import InputError


def hidden_range(
    name: str, value: float | tuple[float, float], low: float, high: float, open_low: bool = False
) -> tuple[float, float]:
    """``value`` (a number, or a ``(low, high)`` range drawn per episode) as a range inside
    ``[low, high]`` (``(low, high]`` with ``open_low``), or a one-line error naming it."""
    lo, hi = (value, value) if np.isscalar(value) else value
    lo, hi = float(lo), float(hi)
    inside = (low < lo if open_low else low <= lo) and lo <= hi <= high
    if not (inside and math.isfinite(lo) and math.isfinite(hi)):
        raise InputError(
            f"{name} must lie in {'(' if open_low else '['}{low:g}, {high:g}], got {value}"
        )
    return lo, hi


def draw(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    """A uniform draw from ``bounds``; a fixed value draws nothing from ``rng``."""
    return float(rng.uniform(*bounds)) if bounds[1] > bounds[0] else bounds[0]
