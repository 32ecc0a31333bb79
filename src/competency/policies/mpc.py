"""The paper's agent: model-predictive control with PDDM's filtering and reward-weighted
refinement (Nagabandi et al. 2019; paper section III-B), batched over K planning problems.

Per step and problem: shift the previous mean one step (warm start); sample
``eps ~ N(0, sigma^2)`` of shape ``[M, H, A]``; filter the *actions*, as PDDM's public code
does, ``a_0 = beta (mu_0 + eps_0) + (1 - beta) a_prev`` and
``a_i = beta (mu_i + eps_i) + (1 - beta) a_{i-1}``; clip; score each candidate by its return
under the planning model; the new mean is the ``exp(gamma (R_k - max R))``-weighted average
of the candidates; execute its first action. (PDDM's paper filters the noise instead,
``n_i = beta u_i + (1 - beta) n_{i-1}``, ``a_i = mu_i + n_i``; filtering the actions also
smooths the executed sequence against the previous action, which the code's authors chose
and docs/design.md records.)

The planning model is a `WorldModel` stepped in its deterministic mode (``generator=None``):
the deterministic RNN of the paper, or any other model's mean. Its recurrent state follows
the real (or forecast) trajectory: the carry holds it, and the planner advances it with the
action actually taken from the state actually observed. Everything stays on the model's
device; nothing goes to numpy inside the loop.
"""

from __future__ import annotations

import functools
import zlib
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import Tensor

from competency.errors import InputError
from competency.models.base import WorldModel, action_bounds, map_state_s
from competency.types import check_params, missing_params

DEFAULT_SIGMA = 0.9
"""PDDM's sampling std, where neither the config nor the task sets one."""

CPU_ROWS, GPU_ROWS = 2048, 2**20
"""Candidate sequences scored together at most (``max_rows`` unset). On a CPU a chunk is
rolled out on one core while its hidden states sit in that core's L2 cache, the chunks
side by side on torch's threads: that runs the planner at about 1.6 times the share of
the FLOP rate of one chunk of 16,384 rows split across the cores (`benchmarks/planner.py`;
docs/results/speed.md). A GPU wants far more rows."""


@functools.cache
def _pool(threads: int) -> ThreadPoolExecutor:
    """The threads that roll out a CPU planner's chunks side by side (torch releases the
    GIL in its ops)."""
    return ThreadPoolExecutor(threads, thread_name_prefix="competency-mpc")


PRECISIONS = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}
"""`MPCConfig.precision`'s names and dtypes."""

Reward = Callable[..., Tensor]
"""``reward(states[k, M, H, S], actions[k, M, H, A], **params) -> [k, M, H]`` per-step
rewards; each task parameter ``[k, P]`` arrives as ``[k, 1, 1, P]`` (the Pusher's target)."""


@dataclass(frozen=True)
class MPCConfig:
    """PDDM planner settings (its task defaults in brackets)."""

    horizon: int = 15
    """H, planning horizon in steps [7-20]."""
    candidates: int = 500
    """M, action sequences sampled per problem and step [500-1000]."""
    gamma: float = 10.0
    """Reward-weighting temperature [0.5-20]; larger trusts the best candidate more."""
    sigma: float | None = None
    """Std of the sampling noise, in action units [0.8-0.9]; None: the task's
    (`competency.tasks.Task.planner_sigma`), else 0.9."""
    beta: float = 0.7
    """Filter coefficient in (0, 1] [0.6-0.9]; 1 disables the smoothing."""
    max_rows: int | None = None
    """Model rows rolled out at once (problems x candidates are chunked to this); None:
    2,048 on a CPU (`CPU_ROWS`: each chunk on one core), 2^20 on a GPU."""
    precision: str = "float32"
    """The candidates' rollout: ``"float32"``, or ``"bfloat16"`` / ``"float16"`` to run the
    planning model's matmuls in that precision under `torch.autocast` (tensor cores on a
    GPU); the states it returns, the rewards and the weighting stay float32."""

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise InputError(f"MPC horizon must be >= 1, got {self.horizon}")
        if self.candidates < 1:
            raise InputError(f"MPC candidates M must be >= 1, got {self.candidates}")
        if not 0.0 < self.beta <= 1.0:
            raise InputError(f"MPC beta must lie in (0, 1], got {self.beta}")
        if not (self.sigma is None or self.sigma >= 0.0) or not self.gamma >= 0.0:
            raise InputError(f"MPC sigma and gamma must be >= 0, got {self.sigma}, {self.gamma}")
        if self.max_rows is not None and self.max_rows < 1:
            raise InputError(f"MPC max_rows must be >= 1, got {self.max_rows}")
        if self.precision not in PRECISIONS:
            raise InputError(
                f"MPC precision must be one of {', '.join(PRECISIONS)}, got {self.precision!r}"
            )


class MPCCarry(NamedTuple):
    """What the planner remembers per problem.

    mean ``[K, H, A]`` warm start; prev ``[K, A]`` last executed action; model_state the
    planning model's state after the real history (its ``s`` is replaced by each new obs);
    generator the planner's sampling stream; params the problems' task parameters
    (name -> ``[K, P]``, e.g. the Pusher's target) for the reward.
    """

    mean: Tensor
    prev: Tensor
    model_state: Any
    generator: torch.Generator
    params: dict[str, Tensor]


def map_state(fn: Callable[[Tensor], Tensor], state: Any) -> Any:
    """Apply ``fn`` to every tensor of a model state (a tensor or a NamedTuple of them)."""
    if isinstance(state, Tensor):
        return fn(state)
    return type(state)(*(map_state(fn, x) for x in state))


class MPCPolicy:
    """PDDM's planner over K problems at once; a `competency.policies.Policy`."""

    name = "mpc"

    deterministic = False  # it samples candidates: forecasts need N runs of any model
    samples = True  # from the forecast's or the rollout's stream (reset's generator)

    def __init__(
        self, model: WorldModel, reward: Reward, config: MPCConfig | None = None, seed: int = 0
    ):
        self.model = model.eval()
        self.reward = reward
        self.config = config or MPCConfig()
        self.seed = seed
        self._bounds: tuple[Tensor, Tensor] | None = None

    def reset(
        self,
        s0: Tensor,
        task: dict[str, Tensor] | None = None,
        generator: torch.Generator | None = None,
    ) -> MPCCarry:
        """Start K problems at ``s0 [K, S]`` with task parameters ``task`` (name ->
        ``[K, P]``, given to the reward).

        ``generator`` is the planner's sampling stream (`forecast` passes its own, `rollout`
        one seeded by the episodes' seeds); without one, the stream is fixed by ``seed``
        and the starting states.
        """
        K = len(s0)
        H, A = self.config.horizon, self.model.action_dim
        self.model.to(s0.device)
        if generator is None:
            key = zlib.crc32(s0.detach().cpu().numpy().tobytes())
            stream = int(np.random.SeedSequence([self.seed, key]).generate_state(1)[0])
            generator = torch.Generator(device=s0.device).manual_seed(stream)
        zeros = s0.new_zeros(K, A)
        task = task or {}
        missing = missing_params(self.reward, task)
        if missing:
            raise InputError(
                f"the planner's reward needs the task parameter {missing[0]!r} (forecast and "
                "rollout take params=)"
            )
        shapes = {
            k: v.detach().cpu().numpy() if isinstance(v, Tensor) else v for k, v in task.items()
        }
        check_params(shapes, K, "the planner's task parameters")
        params = {}
        for name, value in task.items():
            v = torch.as_tensor(value, dtype=s0.dtype, device=s0.device)
            params[name] = v[:, None] if v.ndim == 1 else v
        return MPCCarry(s0.new_zeros(K, H, A), zeros, self.model.init_state(s0), generator, params)

    @torch.inference_mode()
    def act(self, carry: MPCCarry, obs: Tensor) -> tuple[MPCCarry, Tensor]:
        c = self.config
        K, S = obs.shape
        state = map_state_s(carry.model_state, obs)
        # warm start: shift the previous mean one step, repeat its last action
        mean = torch.cat([carry.mean[:, 1:], carry.mean[:, -1:]], 1)  # [K, H, A]
        cuda = obs.device.type == "cuda"
        per_chunk = max(1, (c.max_rows or (GPU_ROWS if cuda else CPU_ROWS)) // c.candidates)
        chunks = [(i, min(K, i + per_chunk)) for i in range(0, K, per_chunk)]
        sigma = DEFAULT_SIGMA if c.sigma is None else c.sigma
        new_mean = torch.empty_like(mean)

        @torch.inference_mode()  # a pool thread's mode is its own
        def refine(chunk: tuple[int, int, Tensor]) -> None:
            i, j, eps = chunk
            new_mean[i:j] = self._refine(
                mean[i:j],
                carry.prev[i:j],
                map_state(lambda x: x[i:j], state),
                eps,
                {name: v[i:j] for name, v in carry.params.items()},
            )

        threads = 1 if cuda else torch.get_num_threads()
        pool = _pool(threads) if threads > 1 and len(chunks) > 1 else None
        wave = 8 * threads  # chunks whose noise is drawn at once
        if pool is not None:  # each chunk on one core and one thread, as on one thread alone
            torch.set_num_threads(1)
        try:
            for w in range(0, len(chunks), wave):
                todo = []
                for i, j in chunks[w : w + wave]:  # the noise drawn in order, here
                    shape = (j - i, c.candidates, *mean.shape[1:])
                    eps = torch.randn(shape, generator=carry.generator, device=obs.device)
                    todo.append((i, j, sigma * eps))
                list(pool.map(refine, todo) if pool else map(refine, todo))
        finally:
            if pool is not None:
                torch.set_num_threads(threads)
        a = new_mean[:, 0]
        next_state, _ = self.model.step(state, a, None)  # follow the real history
        return carry._replace(mean=new_mean, prev=a, model_state=next_state), a

    def _action_bounds(self, device: torch.device) -> tuple[Tensor, Tensor]:
        """The model's action bounds on ``device``, made once: a copy from the host at every
        refinement would wait on a GPU's queue (a copy from pageable memory synchronises)."""
        if self._bounds is None or self._bounds[0].device != device:
            self._bounds = action_bounds(self.model, device)
        return self._bounds

    def _refine(
        self, mean: Tensor, prev: Tensor, state: Any, eps: Tensor, params: dict[str, Tensor]
    ) -> Tensor:
        """One PDDM refinement for k problems: ``mean [k, H, A]`` -> new mean, from the
        candidates' sampling noise ``eps [k, M, H, A]``."""
        c = self.config
        k, H, A = mean.shape
        M = c.candidates
        cand = torch.empty_like(eps)
        last = prev[:, None].expand(k, M, A)
        for t in range(H):  # the action filter of PDDM's code
            last = c.beta * (mean[:, None, t] + eps[:, :, t]) + (1 - c.beta) * last
            cand[:, :, t] = last
        low, high = self._action_bounds(mean.device)
        cand = torch.maximum(torch.minimum(cand, high), low)
        rows = map_state(lambda x: x.repeat_interleave(M, 0), state)
        dtype = PRECISIONS[c.precision]
        with torch.autocast(mean.device.type, dtype, enabled=dtype != torch.float32):
            states = self.model.rollout(rows, cand.reshape(k * M, H, A)).float()
        r = self.reward(
            states.reshape(k, M, H, -1),
            cand,
            **{name: v[:, None, None] for name, v in params.items()},
        )
        if r.shape != (k, M, H):
            raise InputError(
                f"the task reward returned shape {list(r.shape)}; expected "
                f"per-step rewards [{k}, {M}, {H}]"
            )
        # a candidate whose predicted return is not finite (a model driven off its data)
        # weighs nothing; where none is finite the weights are uniform
        ret = torch.nan_to_num(r.sum(-1), nan=-1e30, posinf=-1e30, neginf=-1e30)  # [k, M]
        w = torch.softmax(c.gamma * (ret - ret.max(1, keepdim=True).values), 1)  # [k, M]
        return torch.einsum("km,kmha->kha", w, cand)
