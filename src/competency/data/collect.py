"""Random-action collection (the paper's task-independent data, section II-B)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from competency.envs import EnvLike, as_env, env_config, env_id, make_batched
from competency.errors import InputError
from competency.seeds import action_rng, episode_seeds
from competency.types import Params, Trajectories, check_params
from competency.version import __version__


def run_batched(
    env: EnvLike,
    act: Callable[[int, np.ndarray, Params], np.ndarray],
    seeds: np.ndarray,
    horizon: int,
    states: np.ndarray | None = None,
    params: Params | None = None,
    on_step: Callable[[], None] | None = None,
) -> Trajectories:
    """Step ``len(seeds)`` episodes together with ``act(t, obs[K, S], params) -> actions[K, A]``
    (``params``: the episodes' task parameters, name -> ``[K, P]``).

    ``states [K, S]`` and ``params`` replace the starting states and task parameters the
    seeds would draw. An episode that ends early is padded with its last observation and
    zero actions; ``lengths`` says where it ended.
    """
    if horizon < 1:
        raise InputError(f"horizon must be >= 1, got {horizon}")
    K = len(seeds)
    env = as_env(env)
    batch = make_batched(env, K)
    S, A = batch.state_dim, batch.action_dim
    if states is not None:
        states = np.asarray(states, dtype=np.float64)
        if states.shape != (K, S) or not np.all(np.isfinite(states)):
            raise InputError(f"starting states must be finite [{K}, {S}], got {states.shape}")
    space = env.action_space
    obs = np.zeros((K, horizon + 1, S), np.float32)
    actions = np.zeros((K, horizon, A), np.float32)
    lengths = np.full(K, horizon, np.int64)
    alive = np.ones(K, bool)
    obs[:, 0] = batch.reset(np.asarray(seeds), states, check_params(params, K) or None)
    task = batch.task_params()
    for t in range(horizon):
        a = np.asarray(act(t, obs[:, t], task), np.float32)
        if a.shape != (K, A) and not (A == 1 and a.shape == (K,)):
            raise InputError(
                f"the policy returned actions of shape {list(a.shape)}; the env takes [{K}, {A}]"
            )
        a = np.clip(a.reshape(K, A), space.low, space.high)
        actions[alive, t] = a[alive]
        nxt, done = batch.step(a)
        obs[:, t + 1] = np.where(alive[:, None], nxt, obs[:, t])
        ended = alive & done
        lengths[ended] = t + 1
        alive &= ~done
        if on_step is not None:
            on_step()
    return Trajectories(obs, actions, lengths, params=task)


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
    meta = {
        "env_id": env_id(env),
        "variant": variant,
        "env_config": env_config(env),
        "seed": seed,
        "policy": "uniform-random",
        "package_version": __version__,
        "action_low": space.low.tolist(),
        "action_high": space.high.tolist(),
    }
    return Trajectories(data.obs, data.actions, data.lengths, meta, data.params)
