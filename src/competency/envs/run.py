"""Stepping K episodes of an env together with any act function: what random-action
collection (`competency.data.collect`) and real rollouts (`competency.rollout`) share."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from competency.envs import EnvLike, as_env, make_batched
from competency.errors import InputError
from competency.types import Params, Trajectories, check_params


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
