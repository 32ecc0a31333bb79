"""Every named random stream derived from a run's seed, in one place.

Each stream mixes the seed with its own salt through `numpy.random.SeedSequence`, so that
streams of the same seed never coincide; the salts are fixed forever (same seed, same
numbers).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

COLLECT_RESETS = 0xC011EC7
"""Salt of the reset seeds of random-action collection (`episode_seeds`)."""
COLLECT_ACTIONS = 0xAC7
"""Salt of the uniform random actions of collection (`action_rng`)."""
COLLECT_EXPLORE = 0xE7A
"""Salt of the exploration noise of collection with an agent in the loop (`exploration_rng`)."""
ROLLOUT_AGENT = 0xA6E
"""Salt of an agent's own sampling (the MPC planner's) in real rollouts (`rollout_stream`)."""
RERUNS = 0x0AC1E
"""Salt of the reset seeds of an instance's R re-runs (`rerun_seeds`)."""
MEMBERS = 0xE45E
"""Salt of the seeds of an ensemble's members after the first (`member_seed`)."""
BOOTSTRAP = 0xB007
"""Salt of an ensemble member's resample of the training episodes (`bootstrap_rng`)."""
FORECAST = 0xF0CA
"""Salt of a model's sampling in the forecasts of one chunk of instances (`chunk_seed`)."""
CALIBRATION = 0xCA1B
"""Salt of the reset seeds of calibration's real runs and unlabelled starts
(`calibration_seeds`)."""
MONITOR = 0x3017
"""Salt of a monitor's runs and sampling (`monitor_seeds`, `monitor_stream`)."""
INSTANCE_BLOCK = 1_000_000
"""Instances of seed ``s`` are the reset seeds ``INSTANCE_BLOCK * (s + 1) + i``: apart from
small ids and from each other seed's first million."""


def episode_seeds(seed: int, n: int) -> np.ndarray:
    """``[n]`` distinct reset seeds of random-action collection."""
    return np.random.SeedSequence([seed, COLLECT_RESETS]).generate_state(n, dtype=np.uint32)


def action_rng(seed: int) -> np.random.Generator:
    """The stream of collection's uniform random actions."""
    return np.random.default_rng([seed, COLLECT_ACTIONS])


def exploration_rng(seed: int) -> np.random.Generator:
    """The stream of collection's exploration noise on an agent's actions (and the seed of
    the agent's own sampling there)."""
    return np.random.default_rng([seed, COLLECT_EXPLORE])


def instance_seeds(seed: int, n: int) -> np.ndarray:
    """``[n]`` reset seeds of an evaluation's instances."""
    return np.arange(n, dtype=np.int64) + INSTANCE_BLOCK * (seed + 1)


def calibration_seeds(seed: int, n: int, part: int) -> np.ndarray:
    """``[n]`` distinct reset seeds of calibration's real runs (``part`` 0) or unlabelled
    starts (``part`` 1): draws of the start distribution apart from the instances."""
    state = np.random.SeedSequence([seed, CALIBRATION, part]).generate_state(2 * n + 16)
    return np.unique(state.astype(np.int64))[:n] if n else state[:0].astype(np.int64)


def rerun_seeds(instances: np.ndarray | Sequence[int], n_real: int) -> np.ndarray:
    """``[B, R]`` reset seeds for the R re-runs of each instance, none equal to an instance's."""
    return np.stack(
        [np.random.SeedSequence([int(s), RERUNS]).generate_state(n_real) for s in instances]
    ).astype(np.int64)


def rollout_stream(seeds: np.ndarray) -> int:
    """The seed of an agent's own sampling in the real episodes of reset seeds ``[K]``."""
    return int(np.random.SeedSequence([*seeds.tolist(), ROLLOUT_AGENT]).generate_state(1)[0])


def chunk_seed(seed: int, first_instance: int) -> int:
    """The seed of a model's sampling in the forecasts of the chunk of instances whose first
    reset seed is ``first_instance``: fixed by the instances, whichever worker runs them."""
    return int(np.random.SeedSequence([seed, FORECAST, first_instance]).generate_state(1)[0])


def planner_seed(seed: int) -> int:
    """The planning RNN's seed: its own, beside the world models' ``seed``."""
    return seed + 1


def member_seed(seed: int, i: int) -> int:
    """The seed of an ensemble's member ``i`` (its initial weights, its training): the
    first member's is ``seed`` itself, so that an ensemble of one is the single model."""
    if i == 0:
        return seed
    return int(np.random.SeedSequence([seed, MEMBERS, i]).generate_state(1)[0] >> 1)


def bootstrap_rng(seed: int) -> np.random.Generator:
    """The stream of an ensemble member's resample of the training episodes (``seed``: the
    member's own)."""
    return np.random.default_rng([seed, BOOTSTRAP])


def monitor_stream(seed: int, *where: int) -> int:
    """The seed of a monitor's sampling (its particles, its reassessments' forecasts) at
    ``where`` (a run's index, a step): fixed by the runs, not by the order of the work."""
    return int(np.random.SeedSequence([seed, MONITOR, *where]).generate_state(1)[0])


def monitor_seeds(seed: int, n: int, part: int) -> np.ndarray:
    """``[n]`` distinct reset seeds of a monitor's calibration runs (``part`` 0) and of the
    runs it watches (``part`` 1): draws of the start distribution apart from the instances
    and from calibration's."""
    state = np.random.SeedSequence([seed, MONITOR, part]).generate_state(2 * n + 16)
    return np.unique(state.astype(np.int64))[:n] if n else state[:0].astype(np.int64)
