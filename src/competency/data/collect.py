"""Training-data collection: random actions (the paper's task-independent data, section
II-B), or an agent in the loop with Gaussian exploration noise, or a mixture of both."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from competency.agent import BoundPolicy, bind_policy
from competency.envs import EnvLike, as_env, env_config, env_id
from competency.envs.run import run_batched
from competency.errors import InputError
from competency.seeds import action_rng, episode_seeds, exploration_rng
from competency.types import Params, Trajectories, task_only
from competency.version import __version__

AGENT_NOISE = 0.1
"""The exploration noise (x half the action range) that served best for data with the agent
in the loop on the suite's falling rows (docs/results/models.md, robots that fall: on
InvertedDoublePendulum and both Hopper rows the agent alone at 0.1 beat random actions and
a half-random mix)."""


def collect(
    env: EnvLike,
    n_episodes: int = 500,
    horizon: int = 200,
    seed: int = 0,
    variant: str | None = None,
    *,
    policy: Any = None,
    noise: float = 0.0,
    mix: float = 0.0,
) -> Trajectories:
    """Collect episodes of i.i.d. uniform random actions, or of an agent with exploration
    noise.

    Without ``policy`` every episode takes uniform random actions (the paper's data; the
    same seed gives the same data as it always has). With one, the agent acts in the loop
    (as in mbrl-lib's PETS loop or Dreamer's replay) and each of its actions gets Gaussian
    noise of std ``noise`` times half the action range before it is clipped to the box;
    a share ``mix`` of the episodes takes random actions instead. Random data makes a robot
    that can fall fall within a few dozen steps, so it holds little of the long upright
    stretches an agent produces; the agent's own episodes cover them.

    Args:
        env: a Gymnasium id, an Env, or a factory; 1-D Box observation and action spaces.
        n_episodes: ``E``, episodes to collect.
        horizon: ``T``, steps per episode (shorter where the env ends an episode).
        seed: fixes the reset seeds, the actions and the noise; same seed, same data.
        variant: the task variant's name, recorded in the metadata.
        policy: an agent (`competency.policies.Policy`: ``reset(s0, task)``, ``act(carry,
            obs)``, torch tensors on the CPU) to act in the loop; None: random actions.
        noise: the exploration noise's std as a fraction of half the action range
            (``policy`` only).
        mix: the share of the episodes, the first ``round(mix E)`` reset seeds, that take
            random actions beside the agent's (``policy`` only); 1 is random data.

    Returns:
        `Trajectories` with obs ``[E, T+1, S]``, actions ``[E, T, A]``, lengths ``[E]``;
        an agent's episodes name it in ``meta["policy"]`` with the noise and the mix.
    """
    if n_episodes < 1:
        raise InputError(f"n_episodes must be >= 1, got {n_episodes}")
    if not 0 <= seed < 2**32:
        raise InputError(f"seed must lie in [0, 2^32), got {seed}")
    if not (math.isfinite(noise) and noise >= 0):
        raise InputError(f"the exploration noise must be a finite std >= 0, got {noise}")
    if not 0 <= mix <= 1:
        raise InputError(f"mix, the share of random-action episodes, must lie in [0, 1], got {mix}")
    if policy is None and (noise or mix):
        raise InputError("noise and mix are for an agent's episodes: give the policy too")
    agent = None if policy is None else bind_policy(policy)  # not a Policy: one line
    env = as_env(env)  # made once: an id would otherwise be made again by every helper
    space = env.action_space
    seeds = episode_seeds(seed, n_episodes)
    if policy is None:
        data = run_batched(env, _uniform(space, action_rng(seed)), seeds, horizon)
        meta = {**provenance(env, "uniform-random"), "variant": variant, "seed": seed}
        return Trajectories(data.obs, data.actions, data.lengths, meta, data.params)
    n_random = int(round(mix * n_episodes))
    parts = []
    if n_random:  # the random episodes' actions come from the same stream as random data's
        parts.append(run_batched(env, _uniform(space, action_rng(seed)), seeds[:n_random], horizon))
    if n_random < n_episodes:
        act = _noisy_agent(agent, space, noise, exploration_rng(seed))
        parts.append(run_batched(env, act, seeds[n_random:], horizon))
    name = agent.name
    meta = {
        **provenance(env, f"{name} + noise {noise:g}" + (f", {mix:g} random" if mix else "")),
        "variant": variant,
        "seed": seed,
        "agent": name,
        "noise": noise,
        "mix": mix,
    }
    return Trajectories(
        np.concatenate([p.obs for p in parts]),
        np.concatenate([p.actions for p in parts]),
        np.concatenate([p.lengths for p in parts]),
        meta,
        {k: np.concatenate([p.params[k] for p in parts]) for k in parts[0].params},
    )


def _uniform(space: gym.spaces.Box, rng: np.random.Generator) -> Any:
    """``act(t, obs, params)`` of i.i.d. uniform actions from ``rng``."""

    def act(t: int, obs: np.ndarray, params: Params) -> np.ndarray:
        return rng.uniform(space.low, space.high, (len(obs), *space.shape))

    return act


def _noisy_agent(
    policy: BoundPolicy, space: gym.spaces.Box, noise: float, rng: np.random.Generator
):
    """``act(t, obs, params)`` of ``policy`` in the loop with Gaussian noise of std
    ``noise`` x half the action range (drawn from ``rng``; the agent's own sampling from a
    torch stream of the same seed)."""
    half = (space.high - space.low) / 2
    generator = torch.Generator().manual_seed(int(rng.integers(2**63)))
    carry = None

    def act(t: int, obs: np.ndarray, params: Params) -> np.ndarray:
        nonlocal carry
        x = torch.as_tensor(obs)
        if t == 0:
            task = {k: torch.as_tensor(v) for k, v in task_only(params).items()}
            carry = policy.reset(x, task, generator)
        carry, a = policy.act(carry, x)
        a = torch.as_tensor(a).detach().cpu().numpy().astype(np.float64).reshape(len(obs), -1)
        if not np.all(np.isfinite(a)):
            raise InputError("the policy returned NaN or inf actions")
        return a + noise * half * rng.standard_normal(a.shape)

    return act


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
