"""Algorithm 1 of the paper, batched: forecast N trajectories per starting state with the
agent's policy in the loop and a world model standing in for the environment.

All B instances x N samples step together as one batch (in chunks of ``chunk_size`` rows,
as a GRU step is fastest at a few thousand rows on a CPU) on one torch device. Only the real
starting state is observed; the policy acts on the forecast states; the RVAE's inference
network is not used (its decoder samples ``z_t`` from the prior).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch

from competency._progress import progress_bar
from competency.agent import Policy, bind_policy
from competency.errors import ContractError, InputError
from competency.models.base import (
    WorldModel,
    action_bounds,
    check_states,
    check_step,
    init_model_state,
    map_state_s,
)
from competency.models.ensemble import member_of_rows
from competency.outcomes import Criterion, Outcome
from competency.types import Forecast, Params, check_params

CPU_CHUNK, GPU_CHUNK = 8192, 65536
"""Rows stepped together by default: a GRU step is fastest at a few thousand rows on a CPU;
a GPU wants many more."""


@torch.inference_mode()
def forecast_rows(
    model: WorldModel,
    policy: Policy,
    s0: torch.Tensor,
    horizon: int,
    generator: torch.Generator | None,
    task: Params | None = None,
    on_step: Callable[[], None] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Roll K independent forecasts forward from ``s0 [K, S]`` (already on the device);
    ``task`` holds the rows' task parameters (``[K, P]`` tensors) for ``policy.reset``;
    ``on_step()`` is called after every step (a progress bar).

    Returns:
        obs ``[K, T+1, S]`` and actions ``[K, T, A]`` as tensors on the model's device.
    """
    K, S = s0.shape
    agent = bind_policy(policy)
    low, high = action_bounds(model, s0.device)
    obs = s0.new_empty(K, horizon + 1, S)
    actions = s0.new_empty(K, horizon, model.action_dim)
    obs[:, 0] = s0
    state, s = init_model_state(model, s0, generator), s0
    s_low, s_high = state_bounds(model)
    carry = agent.reset(s0, task or {}, generator)
    for t in range(horizon):
        carry, a = agent.act(carry, s, finite=t == 0)  # a GPU waits on nothing after step 0
        if a.shape[1] != model.action_dim:
            raise ContractError(
                f"the policy gives {a.shape[1]} action dims, the model expects {model.action_dim}"
            )
        a = torch.clamp(a, low, high)
        state, s = check_step(model.step(state, a, generator), K, S, f"the {model.name}")
        if s_low is not None:  # a model driven off its data cannot overflow
            s = torch.maximum(torch.minimum(s, s_high), s_low)
            state = map_state_s(state, s)
        obs[:, t + 1], actions[:, t] = s, a
        if on_step is not None:
            on_step()
    bad_s = ~torch.isfinite(obs[:, 1:]).flatten(2).all(-1).all(0)  # [T] after step t
    bad_a = ~torch.isfinite(actions).flatten(2).all(-1).all(0)  # [T] at step t
    # whichever went bad first is to blame: NaN states make NaN actions and the other way round
    first_a = int(bad_a.int().argmax()) if bad_a.any() else horizon
    if bad_a.any() and not bad_s[:first_a].any():
        raise ContractError(
            f"policy {agent.name!r} returned NaN or inf actions during the forecast; the "
            "contract is finite"
        )
    if bad_s.any():
        raise InputError(
            f"the {model.kind} model's forecast became NaN or inf (is the model "
            "trained on this env?)"
        )
    return obs, actions


STATE_BOUND = 20.0
"""Forecast states are kept within this many training-data stds of its mean, per dim."""


def state_bounds(model: WorldModel) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """``[S]`` low and high bounds of forecast states (None for a model without a
    normaliser): mean +- `STATE_BOUND` std of the training data, far beyond anything seen
    there, so that a trajectory extrapolating off the data stays finite instead of
    overflowing into NaN (such a trajectory meets no success criterion anyway)."""
    norm = model.norm
    if norm is None:
        return None, None
    return norm.s_mean - STATE_BOUND * norm.s_std, norm.s_mean + STATE_BOUND * norm.s_std


def forecast(
    model: WorldModel,
    policy: Policy,
    s0: np.ndarray | torch.Tensor,
    horizon: int,
    n_samples: int = 100,
    seed: int = 0,
    *,
    device: str | torch.device | None = None,
    chunk_size: int | None = None,
    params: Params | None = None,
    progress: bool = False,
    evaluate: Sequence[Criterion | Outcome] = (),
    keep: int | None = None,
) -> Forecast:
    """Forecast ``n_samples`` trajectories from each starting state (Algorithm 1).

    Args:
        model: a trained `WorldModel`.
        policy: the agent (`competency.policies.Policy`), acting on forecast states.
        s0: ``[B, S]`` real starting states, one per instance.
        horizon: ``T``, steps to forecast.
        n_samples: ``N``, forecasts per instance (computed once when both the model and
            the policy are deterministic: a policy says so with ``deterministic = True``).
        seed: fixes the model's sampling; same seed, same forecast.
        device: where to run (default: the model's device).
        chunk_size: rows stepped together at most (default: 8,192 on a CPU, 65,536 on
            a GPU).
        params: the instances' task parameters, name -> ``[B, P]`` (the Pusher's target),
            given to ``policy.reset`` and kept in the `Forecast` for its criteria.
        progress: show a progress bar with ETA.
        evaluate: criteria and outcomes to evaluate on every trajectory as soon as its
            chunk of rows is forecast (`Forecast.results`, read by `competency.met`,
            `competency.probability` and `competency.values`).
        keep: keep the trajectories of only the first ``keep`` samples of each instance
            (default: all N). With ``evaluate``, memory then grows as B x N, not as
            B x N x T: two million samples of CartPole need megabytes, not gigabytes.

    Returns:
        `Forecast` with obs ``[B, N, T+1, S]``, actions ``[B, N, T, A]`` (numpy), params and,
        from an `Ensemble`, each sample's member (sample ``j`` of instance ``b`` is row
        ``b N + j``: member ``(b N + j) mod E``).
    """
    if horizon < 1:
        raise InputError(f"horizon must be >= 1, got {horizon}")
    if n_samples < 1:
        raise InputError(f"n_samples must be >= 1, got {n_samples}")
    if not isinstance(model, WorldModel):
        raise ContractError(
            f"a {type(model).__name__} is not a WorldModel: a model subclasses "
            "competency.models.WorldModel (see competency.testing.check_world_model)"
        )
    agent = bind_policy(policy)
    x0 = check_states(s0, model.state_dim)
    device = torch.device(device) if device is not None else model.device
    chunk_size = chunk_size or (GPU_CHUNK if device.type == "cuda" else CPU_CHUNK)
    if chunk_size < 1:
        raise InputError(f"chunk_size must be >= 1, got {chunk_size}")
    E = model.n_members
    chunk_size = max(E, chunk_size - chunk_size % E)  # row r of every chunk: member r mod E
    model.to(device).eval()
    B, S = x0.shape
    params = check_params(params, B, "the instances' task parameters")
    # a deterministic model under a deterministic policy makes one trajectory per instance;
    # a policy that samples (the MPC planner) needs all N even with a deterministic model
    one = not model.stochastic and agent.deterministic
    N = 1 if one else n_samples
    rows = x0.to(device).repeat_interleave(N, 0)  # [B*N, S], instance-major
    generator = torch.Generator(device=device).manual_seed(seed)
    task = {k: torch.as_tensor(v, device=device).repeat_interleave(N, 0) for k, v in params.items()}
    if keep is not None and not 1 <= keep <= n_samples:
        raise InputError(f"keep must lie in [1, n_samples = {n_samples}], got {keep}")
    kept = N if keep is None else min(keep, N)  # of each instance's rows
    obs = np.empty((B, kept, horizon + 1, S), np.float32)
    actions = np.empty((B, kept, horizon, model.action_dim), np.float32)
    results = {item: np.empty(B * N, _result_dtype(item)) for item in evaluate}
    n_chunks = -(-B * N // chunk_size)
    with progress_bar(f"forecast {model.kind}", n_chunks * horizon, progress) as advance:
        for i in range(0, B * N, chunk_size):
            chunk = {k: v[i : i + chunk_size] for k, v in task.items()}
            rows_i = rows[i : i + chunk_size]
            o, a = forecast_rows(model, agent, rows_i, horizon, generator, chunk, advance)
            o, a = o.cpu().numpy(), a.cpu().numpy()
            if kept == N:  # every row kept: a plain copy
                obs.reshape(B * N, *o.shape[1:])[i : i + len(o)] = o
                actions.reshape(B * N, *a.shape[1:])[i : i + len(a)] = a
            else:
                row = np.arange(i, i + len(o))
                mine = row % N < kept
                obs[row[mine] // N, row[mine] % N] = o[mine]
                actions[row[mine] // N, row[mine] % N] = a[mine]
            if results:  # the chunk's task parameters go to the host only to be used
                rows_params = {k: v.cpu().numpy() for k, v in chunk.items()}
                for item, out in results.items():
                    out[i : i + len(o)] = item(o, a, rows_params)
    if N != n_samples:  # deterministic model and policy: every sample is the same trajectory
        obs = np.broadcast_to(obs, (B, keep or n_samples, *obs.shape[2:]))
        actions = np.broadcast_to(actions, (B, keep or n_samples, *actions.shape[2:]))
    results = {k: np.broadcast_to(v.reshape(B, N), (B, n_samples)) for k, v in results.items()}
    members = member_of_rows(B * n_samples, E).reshape(B, n_samples) if E > 1 else None
    return Forecast(obs, actions, model.name, params, members, results, n_samples)


def _result_dtype(item: Criterion | Outcome) -> type:
    if isinstance(item, Outcome):
        return np.float64
    if isinstance(item, Criterion):
        return np.bool_
    raise InputError(f"evaluate takes Criterion and Outcome objects, got {type(item).__name__}")
