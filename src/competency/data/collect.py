"""Random-action collection (the paper's task-independent data, section II-B)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from competency.envs import EnvLike, as_env, env_config, env_id
from competency.envs.run import run_batched
from competency.errors import InputError
from competency.seeds import action_rng, episode_seeds
from competency.types import Params, Trajectories
from competency.version import __version__


def collect(
    env: EnvLike,
    n_episodes: int = 500,
    horizon: int = 200,
    seed: int = 0,
    variant: str | None = None,
) -> Trajectories:
    """Collect episodes of i.i.d. uniform random actions.

    Args:
        env: a Gymnasium id, an Env, or a factory; 1-D Box observation and action spaces.
        n_episodes: ``E``, episodes to collect.
        horizon: ``T``, steps per episode (shorter where the env ends an episode).
        seed: fixes the reset seeds and the actions; same seed, same data.
        variant: the task variant's name, recorded in the metadata.

    Returns:
        `Trajectories` with obs ``[E, T+1, S]``, actions ``[E, T, A]``, lengths ``[E]``.
    """
    if n_episodes < 1:
        raise InputError(f"n_episodes must be >= 1, got {n_episodes}")
    if not 0 <= seed < 2**32:
        raise InputError(f"seed must lie in [0, 2^32), got {seed}")
    env = as_env(env)  # made once: an id would otherwise be made again by every helper
    space = env.action_space
    rng = action_rng(seed)

    def random_actions(t: int, obs: np.ndarray, params: Params) -> np.ndarray:
        return rng.uniform(space.low, space.high, (len(obs), *space.shape))

    data = run_batched(env, random_actions, episode_seeds(seed, n_episodes), horizon)
    meta = {**provenance(env, "uniform-random"), "variant": variant, "seed": seed}
    return Trajectories(data.obs, data.actions, data.lengths, meta, data.params)


def provenance(env: gym.Env, policy: str) -> dict[str, Any]:
    """What produced a set of episodes, for its metadata: the env's id and config (which
    `load_trajectories` checks against a model's), the policy's name, the package version
    and the action bounds (which `ModelInfo.from_data` reads)."""
    space = env.action_space
    return {
        "env_id": env_id(env),
        "env_config": env_config(env),
        "policy": policy,
        "package_version": __version__,
        "action_low": space.low.tolist(),
        "action_high": space.high.tolist(),
    }
