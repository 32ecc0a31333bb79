"""Real episodes with the agent in the loop, the real twin of `competency.forecast`: the
scored rollouts of the instances and their R re-runs from the same starting state with fresh
hidden draws (each from the simulator snapshot its reset recorded)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from competency import seeds as streams
from competency._progress import progress_bar
from competency.agent import Policy, bind_policy
from competency.data.collect import provenance
from competency.envs import EnvLike, as_env
from competency.envs.run import run_batched
from competency.errors import InputError
from competency.outcomes import Criterion, CriterionFn, met
from competency.types import Params, Trajectories

MAX_ROWS = 20_000
"""Real episodes stepped together at most."""

oracle_seeds = streams.rerun_seeds
"""``[B, R]`` reset seeds of each instance's R re-runs (`competency.seeds.rerun_seeds`)."""


def rollout(
    env: EnvLike,
    policy: Policy,
    seeds: Sequence[int] | np.ndarray,
    horizon: int,
    *,
    states: np.ndarray | None = None,
    params: Params | None = None,
    device: str | torch.device = "cpu",
    progress: bool = False,
) -> Trajectories:
    """Real episodes of ``policy`` in ``env``, all K stepped together.

    Args:
        env: a Gymnasium id, an Env, or a factory (1-D Box spaces).
        policy: the agent; ``policy.reset`` gets the episodes' task parameters.
        seeds: ``[K]`` reset seeds, one per episode (the instances).
        horizon: ``T``.
        states: optional ``[K, S]`` exact starting states (envs that support it, like ours).
        params: optional task parameters, name -> ``[K, P]`` (the Pusher's target), in
            place of those the seeds draw.
        device: where the policy runs.
        progress: show a progress bar with ETA.

    Returns:
        `Trajectories` obs ``[K, T+1, S]``, actions ``[K, T, A]``, the task parameters
        the episodes ran with; an episode that ended early is padded with its last
        observation, ``lengths`` says where.
    """
    seeds = np.asarray(list(seeds), dtype=np.int64)
    if len(seeds) == 0 or seeds.min() < 0 or seeds.max() >= 2**32:
        raise InputError("rollout needs at least one reset seed, each in [0, 2^32)")
    agent, carry = bind_policy(policy), None
    # the agent's own sampling (an MPC planner) is fixed by the episodes' seeds
    generator = torch.Generator(device=device).manual_seed(streams.rollout_stream(seeds))

    def act(t: int, obs: np.ndarray, task: Params) -> np.ndarray:
        nonlocal carry
        x = torch.as_tensor(obs, device=device)
        if t == 0:
            task = {k: torch.as_tensor(v, device=device) for k, v in task.items()}
            carry = agent.reset(x, task, generator)
        carry, a = agent.act(carry, x)
        return a.cpu().numpy()

    env = as_env(env)  # made once, for the episodes and their record
    with progress_bar("real rollouts", horizon, progress) as advance:
        data = run_batched(env, act, seeds, horizon, states, params, advance)
    # recorded as `collect` records its data, so a saved rollout loads for `validate`
    meta = provenance(env, agent.name)
    return Trajectories(data.obs, data.actions, data.lengths, meta, data.params)


def real_successes(
    env: EnvLike,
    policy: Policy,
    criterion: Criterion | CriterionFn,
    s0: np.ndarray,
    instance_seeds: np.ndarray,
    n_real: int,
    horizon: int,
    device: str | torch.device = "cpu",
    params: Params | None = None,
    progress: bool = False,
) -> np.ndarray:
    """``[B]`` successes in R real rollouts from each starting state ``s0 [B, S]`` with its
    task parameters (name -> ``[B, P]``), with fresh hidden draws (seeds from
    `oracle_seeds`)."""
    B, S = s0.shape
    params = params or {}
    seeds = oracle_seeds(instance_seeds, n_real)  # [B, R]
    per_chunk = max(1, MAX_ROWS // n_real)
    out = np.zeros(B, np.int64)
    for i in range(0, B, per_chunk):
        j = min(B, i + per_chunk)
        traj = rollout(
            env,
            policy,
            seeds[i:j].reshape(-1),
            horizon,
            states=np.repeat(s0[i:j], n_real, 0),
            params={k: np.repeat(v[i:j], n_real, 0) for k, v in params.items()},
            device=device,
            progress=progress,
        )
        out[i:j] = met(criterion, traj).reshape(j - i, n_real).sum(1)  # [(j-i) R]
    return out
