"""Hidden per-episode factors (an action-noise level, an arm strength): checked once, drawn
from the episode's own rng in a fixed order, so that a reset seed fixes an episode; and the
record of an env's settings, its ranges among them, that recreates it."""

from __future__ import annotations

import math
from dataclasses import asdict
from typing import Any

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


def config_record(params: Any, **settings: Any) -> dict[str, Any]:
    """What recreates one of our envs, for data files and checkpoints: its ``params``
    dataclass as a dict, then each other constructor argument, a range as a list."""
    ranges_as_lists = {k: list(v) if isinstance(v, tuple) else v for k, v in settings.items()}
    return {"params": asdict(params), **ranges_as_lists}


def draw(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    """A uniform draw from ``bounds``; a fixed value draws nothing from ``rng``."""
    return float(rng.uniform(*bounds)) if bounds[1] > bounds[0] else bounds[0]


class NoiseBlocks:
    """An episode's action noise: standard normals drawn from its rng ``block`` at a time
    and handed out ``width`` per step, so that a scalar env and its batched twin consume the
    stream identically whichever of them steps the episode."""

    def __init__(self, rng: np.random.Generator, block: int, width: int = 1):
        self.rng, self.block, self.width = rng, block, width
        self._rows = np.empty((0, width))
        self._i = 0

    def next(self) -> np.ndarray:
        """``[width]`` the next step's normals."""
        if self._i == len(self._rows):
            self._rows = self.rng.standard_normal(self.block).reshape(-1, self.width)
            self._i = 0
        self._i += 1
        return self._rows[self._i - 1]
