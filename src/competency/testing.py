"""The conformance kit: check a world model, a policy or a task against its protocol.

Run these on what you bring before a long evaluation, as scikit-learn's
``check_estimator`` and Gymnasium's ``check_env`` are run on an estimator or an env::

    from competency.testing import check_policy, check_task, check_world_model

    check_world_model(model, data=episodes)  # a few cheap calls of init_state, step, loss
    check_policy(policy, s0, action_dim=1)
    check_task(task)

Each makes a handful of small calls (K = 8 rows, a few steps) and checks shapes, dtypes,
finiteness, determinism where it is declared, that a generator is honoured (same stream,
same draws; the global RNG left alone) and that state or carry is passed in and out. A
broken contract raises `competency.errors.ContractError` with one line naming it, e.g.
``the mine WorldModel.step returned s_next of shape [8, 3]; the contract is [K, S] = [8, 4]``.
Each returns the names of the contracts it checked. The protocols themselves are declared
in `competency.models.WorldModel`, `competency.policies.Policy` and `competency.tasks.Task`.
"""

from __future__ import annotations

import copy
import math
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from competency._io import first_line
from competency.agent import BoundPolicy, bind_policy
from competency.errors import CompetencyError, ContractError
from competency.models.base import (
    Batch,
    WorldModel,
    check_states,
    check_step,
    init_model_state,
    map_state_s,
)
from competency.models.ensemble import members_of
from competency.outcomes import Criterion, Outcome, parse_standard
from competency.policies.base import from_callable
from competency.rollout import rollout
from competency.tasks import PLANNING_AGENTS, Task
from competency.types import Params, Trajectories, align_params, check_params, task_only

K_ROWS = 8
"""Rows each check steps together."""


def _call(what: str, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)``; an exception of the user's code becomes one line naming
    the call (our own one-line errors pass unchanged)."""
    try:
        return fn(*args, **kwargs)
    except CompetencyError:
        raise
    except Exception as e:
        raise ContractError(f"{what} raised {type(e).__name__}: {first_line(e)}") from e


def _equal(x: Tensor, y: Tensor) -> bool:
    return x.shape == y.shape and bool(torch.equal(x, y))


# ------------------------------------------------------------------ world models


def check_world_model(
    model: WorldModel,
    s0: Any = None,
    *,
    data: Trajectories | None = None,
    seed: int = 0,
    steps: int = 3,
) -> tuple[str, ...]:
    """Check ``model`` against the `WorldModel` protocol in a few cheap calls.

    Args:
        model: the model, trained or not.
        s0: ``[K, S]`` starting states to step from (default: K = 8 states drawn around
            the mean of the model's normaliser, or standard normal ones without one).
        data: training episodes; given, ``loss`` and ``fit_prior`` are checked on a few,
            on a copy of the model (an ensemble's: of its first member).
        seed: the generators' seed.
        steps: steps of each short forecast.

    Returns:
        The names of the contracts checked.

    Raises:
        ContractError: one line naming the first broken contract.
    """
    if not isinstance(model, WorldModel):
        raise ContractError(
            f"a {type(model).__name__} is not a WorldModel: subclass "
            "competency.models.WorldModel and implement init_state and step"
        )
    who = f"the {model.name}"
    info = model.info
    S, A = info.state_dim, info.action_dim
    if S < 1 or A < 1:
        raise ContractError(f"{who} model's ModelInfo has state/action dims {S}/{A}; both >= 1")
    if len(info.action_low) != A or len(info.action_high) != A:
        raise ContractError(
            f"{who} model's ModelInfo has {len(info.action_low)}/{len(info.action_high)} "
            f"action bounds; the contract is one low and one high per action dim ({A})"
        )
    low = torch.tensor(info.action_low, dtype=torch.float32)
    high = torch.tensor(info.action_high, dtype=torch.float32)
    if not bool((low <= high).all()):
        raise ContractError(f"{who} model's ModelInfo has an action low above its high")
    device = model.device
    g = torch.Generator().manual_seed(seed)
    if s0 is None:
        norm = model.norm
        noise = torch.randn(K_ROWS, S, generator=g)
        s0 = noise if norm is None else norm.s_mean.cpu() + 0.5 * norm.s_std.cpu() * noise
    x0 = check_states(s0, S, "check_world_model's s0").to(device)
    K = len(x0)
    u = torch.rand(steps, K, A, generator=g)
    finite = torch.isfinite(low) & torch.isfinite(high)
    a = torch.where(finite, low + u * (high - low), torch.randn(steps, K, A, generator=g))
    a = a.to(device)
    was_training = model.training
    model.eval()
    try:
        checked = _check_steps(model, who, x0, a, seed)
        if data is not None:
            checked += _check_loss(model, who, data, seed)
    finally:
        model.train(was_training)
    return checked


def _forecast(
    model: WorldModel, who: str, s0: Tensor, a: Tensor, generator: torch.Generator | None
) -> tuple[Tensor, Any]:
    """``[steps, K, S]`` states of a short forecast under the actions ``a [steps, K, A]``,
    every contract of init_state and step checked; and the last state."""
    K, S = s0.shape
    with torch.no_grad():
        state = _call(f"{who} WorldModel.init_state", init_model_state, model, s0, generator)
        out = []
        for t in range(len(a)):
            ret = _call(f"{who} WorldModel.step", model.step, state, a[t], generator)
            state, s = check_step(ret, K, S, who)
            if s.dtype != torch.float32:
                raise ContractError(
                    f"{who} WorldModel.step returned s_next of dtype {s.dtype}; the contract "
                    "is float32"
                )
            if s.device != s0.device:
                raise ContractError(
                    f"{who} WorldModel.step returned s_next on {s.device}; the contract is the "
                    f"actions' device ({s0.device})"
                )
            if not bool(torch.isfinite(s).all()):
                raise ContractError(
                    f"{who} WorldModel.step returned NaN or inf states at step {t + 1} from "
                    "finite states; the contract is finite"
                )
            current = state
            state = map_state_s(state, s)  # what a forecast does to keep states in bounds
            if not isinstance(current, Tensor):  # a NamedTuple with the current state s
                current = current.s
            if not isinstance(current, Tensor) or not _equal(current, s):
                raise ContractError(
                    f"{who} WorldModel.step returned a state whose s is not its s_next; the "
                    "contract is state.s == s_next (a bare tensor state is s_next)"
                )
            out.append(s)
    return torch.stack(out), state


def _check_steps(model: WorldModel, who: str, s0: Tensor, a: Tensor, seed: int) -> tuple[str, ...]:
    device = s0.device

    def run(generator_seed: int | None, global_seed: int) -> Tensor:
        with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
            torch.manual_seed(global_seed)
            g = None
            if generator_seed is not None:
                g = torch.Generator(device=device).manual_seed(generator_seed)
            return _forecast(model, who, s0, a, g)[0]

    mean = run(None, 1)
    if not _equal(mean, run(None, 2)):
        raise ContractError(
            f"{who} WorldModel.step with generator=None differs between two calls; the "
            "contract is its deterministic (mean) prediction"
        )
    drawn = run(seed, 1)
    if not _equal(drawn, run(seed, 2)):
        raise ContractError(
            f"{who} WorldModel draws from the global RNG; the contract is the generator "
            "passed to init_state and step only (same stream, same draws)"
        )
    other = run(seed + 1, 1)
    if not model.stochastic and not _equal(drawn, other):
        raise ContractError(
            f"{who} WorldModel declares stochastic = False but two generators gave different "
            "s_next; the contract is that step ignores its generator"
        )
    if model.stochastic and _equal(drawn, other):
        warnings.warn(
            f"{who} model declares stochastic = True but two generators gave the same "
            "forecast; declare stochastic = False to forecast once per instance",
            stacklevel=3,
        )
    with torch.no_grad():
        state = _call(f"{who} WorldModel.init_state", init_model_state, model, s0, None)
        actions = a.transpose(0, 1)  # [K, steps, A]
        states = _call(f"{who} WorldModel.rollout", model.rollout, state, actions)
    K, steps, S = len(s0), len(a), s0.shape[1]
    if not isinstance(states, Tensor) or states.shape != (K, steps, S):
        shape = list(states.shape) if isinstance(states, Tensor) else type(states).__name__
        raise ContractError(
            f"{who} WorldModel.rollout returned {shape}; the contract is [K, T, S] = "
            f"[{K}, {steps}, {S}]"
        )
    if not torch.allclose(states.float(), mean.transpose(0, 1), rtol=1e-3, atol=1e-4):
        raise ContractError(
            f"{who} WorldModel.rollout differs from step with generator=None; the contract is "
            "the deterministic mode's states"
        )
    return (
        "init_state/step shapes, dtype, device, finite",
        "state passed in and out",
        "deterministic mode",
        "generator honoured",
        "stochastic declared" if model.stochastic else "deterministic declared",
        "rollout",
    )


def _check_loss(model: WorldModel, who: str, data: Trajectories, seed: int) -> tuple[str, ...]:
    if data.state_dim != model.state_dim or data.action_dim != model.action_dim:
        raise ContractError(
            f"check_world_model's data have state/action dims {data.state_dim}/"
            f"{data.action_dim}, the model {model.state_dim}/{model.action_dim}"
        )
    few = slice(0, min(4, len(data.obs)))
    T = data.horizon
    mask = (np.arange(T)[None, :] < data.lengths[few, None]).astype(np.float32)
    batch = Batch(
        torch.as_tensor(data.obs[few], device=model.device),
        torch.as_tensor(data.actions[few], device=model.device),
        torch.as_tensor(mask, device=model.device),
    )
    g = torch.Generator(device=model.device).manual_seed(seed)
    # on a copy: a loss in training mode and fit_prior may change what they run on
    model = copy.deepcopy(members_of(model)[0]).train()
    out = _call(f"{who} WorldModel.loss", model.loss, batch, 1.0, g)
    if type(out) not in (tuple, list) or len(out) != 2:
        raise ContractError(
            f"{who} WorldModel.loss returned a {type(out).__name__}; the contract is "
            "(scalar tensor, metrics dict)"
        )
    loss, metrics = out
    if not isinstance(loss, Tensor) or loss.ndim != 0:
        shape = list(loss.shape) if isinstance(loss, Tensor) else type(loss).__name__
        raise ContractError(
            f"{who} WorldModel.loss returned a loss of shape {shape}; the contract is a scalar "
            "tensor"
        )
    if not bool(torch.isfinite(loss)):
        raise ContractError(f"{who} WorldModel.loss is NaN or inf on the data")
    if not loss.requires_grad:
        raise ContractError(
            f"{who} WorldModel.loss has no gradient; the contract is a loss that trains "
            "the model's parameters"
        )
    if not isinstance(metrics, dict) or not all(
        isinstance(k, str) and isinstance(v, int | float) for k, v in metrics.items()
    ):
        raise ContractError(
            f"{who} WorldModel.loss returned metrics that are not a dict of name -> float"
        )
    model.eval()
    with torch.no_grad():
        _call(f"{who} WorldModel.fit_prior", model.fit_prior, batch)
    return ("loss", "fit_prior")


# ------------------------------------------------------------------ policies


def check_policy(
    policy: Any,
    s0: Any,
    params: Params | None = None,
    *,
    action_dim: int | None = None,
    seed: int = 0,
    steps: int = 3,
) -> tuple[str, ...]:
    """Check ``policy`` against the `Policy` protocol in a few cheap calls.

    Args:
        policy: the agent.
        s0: ``[K, S]`` states of the policy's env to act on (``task.instances(seeds)[0]``).
        params: the states' task parameters, name -> ``[K, P]`` (the Pusher's target).
        action_dim: ``A``, the env's action dims (unchecked where None).
        seed: the generators' seed.
        steps: acts per episode.

    Returns:
        The names of the contracts checked.

    Raises:
        ContractError: one line naming the first broken contract.
    """
    agent = bind_policy(policy)
    t = s0 if isinstance(s0, Tensor) else torch.as_tensor(np.asarray(s0, np.float32))
    if t.ndim != 2:
        raise ContractError(f"check_policy's s0 must have shape [K, S], got {list(t.shape)}")
    x0 = check_states(t, t.shape[1], "check_policy's s0")
    K = len(x0)
    task = {
        k: torch.as_tensor(v) for k, v in check_params(params, K, "check_policy's params").items()
    }
    acted = _act(agent, x0, task, seed, steps)  # [steps, K, A]
    A = acted.shape[-1]
    if action_dim is not None and A != action_dim:
        raise ContractError(
            f"policy {agent.name!r}: Policy.act returned {A} action dims; the env's are "
            f"{action_dim}"
        )
    one = _act(agent, x0[:1], {k: v[:1] for k, v in task.items()}, seed, 1)
    if one.shape != (1, 1, A):
        raise ContractError(
            f"policy {agent.name!r}: Policy.act on one state returned shape "
            f"{list(one.shape[1:])}; the contract is [K, A] = [1, {A}]"
        )
    checked = ["reset/act shapes, finite", "carry passed in and out", "input left alone", "K = 1"]
    if agent.deterministic:
        if not _equal(acted, _act(agent, x0, task, seed + 1, steps, global_seed=2)):
            raise ContractError(
                f"policy {agent.name!r} declares deterministic = True but two runs gave "
                "different actions; the contract is a fixed function of its inputs"
            )
        checked.append("deterministic declared")
    if agent.samples:
        if not _equal(acted, _act(agent, x0, task, seed, steps, global_seed=2)):
            raise ContractError(
                f"policy {agent.name!r} draws from the global RNG; the contract is the "
                "generator given to reset only (same stream, same actions)"
            )
        checked.append("generator honoured")
    return tuple(checked)


def _act(
    agent: BoundPolicy,
    s0: Tensor,
    task: dict[str, Tensor],
    seed: int,
    steps: int,
    global_seed: int = 1,
) -> Tensor:
    """``[steps, K, A]`` actions of ``agent`` acting ``steps`` times on ``s0`` from one
    reset, the carry passed on; each act's input checked to be left as it was."""
    who = f"policy {agent.name!r}:"
    cuda = [s0.device] if s0.device.type == "cuda" else []
    with torch.random.fork_rng(devices=cuda), torch.no_grad():
        torch.manual_seed(global_seed)
        g = torch.Generator(device=s0.device).manual_seed(seed)
        carry = _call(f"{who} Policy.reset", agent.reset, s0.clone(), dict(task), g)
        out = []
        for _ in range(steps):
            obs = s0.clone()
            carry, a = _call(f"{who} Policy.act", agent.act, carry, obs)
            if not _equal(obs, s0):
                raise ContractError(
                    f"{who} Policy.act changed its observations in place; the contract is to "
                    "leave them as they are"
                )
            if out and a.shape != out[0].shape:
                raise ContractError(
                    f"{who} Policy.act returned shape {list(a.shape)} after "
                    f"{list(out[0].shape)}; the contract is [K, A] at every step"
                )
            out.append(a)
    return torch.stack(out)


# ------------------------------------------------------------------ tasks


def check_task(
    task: Task,
    seeds: Sequence[int] = tuple(range(K_ROWS)),
    *,
    planner: WorldModel | None = None,
    steps: int = 5,
) -> tuple[str, ...]:
    """Check ``task``: its env, instances, criteria, outcomes, reward, parameters, standards
    and agents (those that plan only where ``planner`` is given), on a few short episodes of
    random actions.

    Args:
        task: the task.
        seeds: reset seeds of the instances to try.
        planner: a planning model of the task's env, to check its planning agents too.
        steps: steps of the short episodes (at most the task's horizon).

    Returns:
        The names of the contracts checked.

    Raises:
        ContractError: one line naming the first broken contract.
    """
    if not isinstance(task, Task):
        raise ContractError(f"a {type(task).__name__} is not a competency.Task")
    who = f"task {task.name!r}:"
    if not isinstance(task.horizon, int) or task.horizon < 1:
        raise ContractError(f"{who} Task.horizon is {task.horizon!r}; the contract is an int >= 1")
    if not (isinstance(task.dt, int | float) and math.isfinite(task.dt) and task.dt > 0):
        raise ContractError(f"{who} Task.dt is {task.dt!r}; the contract is seconds > 0")
    if not isinstance(task.success, Criterion):
        raise ContractError(
            f"{who} Task.success is a {type(task.success).__name__}; the contract is a Criterion"
        )
    bad = [type(o).__name__ for o in task.outcomes if not isinstance(o, Outcome)]
    if bad:
        raise ContractError(f"{who} Task.outcomes holds a {bad[0]}; the contract is Outcomes")
    names = [o.name for o in task.outcomes]
    if len(set(names)) != len(names):
        raise ContractError(f"{who} Task.outcomes repeats a name: {names}")
    for text in task.standards:
        _call(f"{who} Task.standards {text!r}", parse_standard, text, task.outcomes)
    env = _call(f"{who} Task.make_env", task.make_env)
    for space in ("observation_space", "action_space"):
        box = env.observation_space if space == "observation_space" else env.action_space
        if not isinstance(box, gym.spaces.Box) or len(box.shape) != 1:
            raise ContractError(
                f"{who} the env's {space} is {box}; the contract is a 1-D gymnasium Box"
            )
    S, A = env.observation_space.shape[0], env.action_space.shape[0]
    s0, params = _call(f"{who} Task.instances", task.instances, list(seeds))
    s0 = np.asarray(s0)
    K = len(seeds)
    if s0.shape != (K, S):
        raise ContractError(
            f"{who} Task.instances returned states of shape {list(s0.shape)}; the contract "
            f"is [K, S] = [{K}, {S}]"
        )
    if not np.isfinite(s0).all():
        raise ContractError(f"{who} Task.instances returned NaN or inf states")
    params = check_params(params, K, f"{who} Task.instances' parameters")
    if task.check_params is not None:
        kept = _call(f"{who} Task.check_params", task.check_params, task_only(params))
        if not isinstance(kept, dict) or set(kept) != set(task_only(params)):
            raise ContractError(
                f"{who} Task.check_params changed the parameters' names; the contract is "
                "the parameters it was given, checked"
            )
    checked = ["env spaces", "instances", "standards"]
    rng = np.random.default_rng(0)
    low, high = env.action_space.low, env.action_space.high

    def random_actions(obs: np.ndarray) -> np.ndarray:
        return rng.uniform(low, high, (len(obs), A)).astype(np.float32)

    T = min(steps, task.horizon)
    runs = rollout(env, from_callable(random_actions, "random"), seeds, T)
    if not np.allclose(runs.obs[:, 0], s0, atol=1e-6):
        raise ContractError(
            f"{who} Task.instances' states differ from the starting states of rollouts with "
            "the same seeds; the contract is the env's reset(seed) states"
        )
    _check_outcomes(task, who, runs)
    checked.append("criteria and outcomes")
    if task.reward is not None:
        _check_reward(task, who, runs)
        checked.append("reward")
    x0, tp = torch.as_tensor(s0), {k: torch.as_tensor(v) for k, v in task_only(params).items()}
    for name in task.agents:
        if name in PLANNING_AGENTS and planner is None:
            continue
        agent = _call(f"{who} agent {name!r}", task.make_agent, name, planner)
        check_policy(agent, x0, tp, action_dim=A)
        checked.append(f"agent {name}")
    return tuple(checked)


def _check_outcomes(task: Task, who: str, runs: Trajectories) -> None:
    shaped = {  # as trajectories [K, ...] and as a forecast [B, N, ...] of N = 1
        "[K]": (runs.obs, runs.actions, runs.params),
        "[B, N]": (runs.obs[:, None], runs.actions[:, None], runs.params),
    }
    for how, (obs, actions, params) in shaped.items():
        met = _call(f"{who} criterion {task.success.name!r}", task.success, obs, actions, params)
        if met.shape != obs.shape[:-2]:
            raise ContractError(
                f"{who} criterion {task.success.name!r} returned shape {list(met.shape)} on "
                f"{how} trajectories; the contract is one bool per trajectory"
            )
        for o in task.outcomes:
            v = _call(f"{who} outcome {o.name!r}", o, obs, actions, params)
            if np.isnan(v).any():
                raise ContractError(
                    f"{who} outcome {o.name!r} returned NaN on {how} trajectories; the "
                    "contract is a number per trajectory (inf where it never happens)"
                )


def _check_reward(task: Task, who: str, runs: Trajectories) -> None:
    H = min(3, runs.horizon)
    states = torch.as_tensor(runs.obs[:, 1 : H + 1])[:, None].repeat(1, 2, 1, 1)  # [K, M, H, S]
    actions = torch.as_tensor(runs.actions[:, :H])[:, None].repeat(1, 2, 1, 1)
    params = {k: torch.as_tensor(v) for k, v in align_params(runs.params, states).items()}
    r = _call(f"{who} Task.reward", task.reward, states, actions, **params)
    expected = tuple(states.shape[:3])
    if not isinstance(r, Tensor) or tuple(r.shape) != expected:
        shape = list(r.shape) if isinstance(r, Tensor) else type(r).__name__
        raise ContractError(
            f"{who} Task.reward returned {shape}; the contract is [k, M, H] = {list(expected)}"
        )
    if not bool(torch.isfinite(r).all()):
        raise ContractError(f"{who} Task.reward returned NaN or inf rewards")
