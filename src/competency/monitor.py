"""Is the agent still on track? Event-triggered reassessment during execution.

At every real step the model scores the transition the world made under its one-step
predictive: K particles of the model step from the real state with the real action, and
the surprise is the largest z-score over the state's dims, ``|s - mean| / sd`` with the
particles' spread (floored, so that a deterministic model has a scale too). When the surprise
crosses a threshold the agent's success is forecast again from the current real state over
the rest of the horizon, the real path so far kept in front of every forecast, so that the
criterion is judged on whole trajectories (ET-GOA, Conlon et al., arXiv 2303.01646).

The threshold is conformal (as FIPER, arXiv 2510.09459, and FAIL-Detect, arXiv 2503.08558,
set theirs): the ``ceil((n + 1)(1 - alpha))``-th smallest of the largest surprises of n real
runs that succeeded. A new successful run exchangeable with them then raises an alarm with
probability at most ``alpha``, whatever the model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from competency.agent import Policy, bind_policy
from competency.errors import InputError
from competency.forecast import CPU_CHUNK, forecast_rows
from competency.models.base import (
    WorldModel,
    action_bounds,
    check_step,
    floored_std,
    init_model_state,
    map_state_s,
)
from competency.outcomes import met
from competency.seeds import monitor_stream
from competency.tasks import Task
from competency.types import Trajectories

PARTICLES = 32
"""Model particles behind each run's one-step predictive."""
FLOOR = 0.05
"""The predictive's sd is at least this share of the sd of the calibration runs' real
one-step changes, per dim: a deterministic model (or one sure of itself) still has a scale."""
MAX_ALARMS = 5
"""Reassessments of one run at most (an alarm is a rise through the threshold)."""
REARM = 10
"""Steps after an alarm before the next rise counts: a surprise that flickers about the
threshold is one event, not many."""


@dataclass(frozen=True)
class Threshold:
    """A conformal alarm threshold on the surprise, from real runs that succeeded."""

    value: float
    """An alarm is raised where a step's surprise exceeds this."""
    alpha: float
    """The false-alarm rate it guarantees on successful runs."""
    runs: int
    """How many successful runs set it."""
    floor: np.ndarray
    """``[S]`` the predictive sd's floor per dim."""
    particles: int = PARTICLES


@dataclass(frozen=True)
class Reassessment:
    """The forecast again at one step of a real run, after an alarm."""

    step: int
    """The real step (the state the forecast starts from)."""
    time: float
    """Seconds into the run."""
    probability: float
    """P(success) given the real path so far."""
    previous: float
    """P(success) before this alarm."""
    surprise: float
    """The step's surprise (sd)."""
    dim: int
    """The state dim furthest off the one-step forecast."""

    def text(self, names: tuple[str, ...] = ()) -> str:
        """``"t = 1.20 s: 41%, down from 86%: the pole angle moved 3.1 sd off the forecast"``."""
        name = names[self.dim].split(" (")[0] if self.dim < len(names) else f"s[{self.dim}]"
        way = (
            "down"
            if self.probability < self.previous
            else "up"
            if self.probability > self.previous
            else "unchanged"
        )
        change = f"{way} from {self.previous:.0%}" if way != "unchanged" else "unchanged"
        return (
            f"t = {self.time:.2f} s: {self.probability:.0%}, {change}: the {name} moved "
            f"{self.surprise:.1f} sd off the one-step forecast"
        )


@dataclass(frozen=True)
class MonitoredRun:
    """One real run watched by the model: its surprise at every step and its alarms."""

    start: float
    """P(success) forecast from the starting state."""
    surprise: np.ndarray
    """``[T]`` the surprise of each real transition (nan past the run's end)."""
    reassessments: tuple[Reassessment, ...]
    success: bool
    """Whether the real run met the task's success criterion."""
    length: int
    dt: float
    horizon: int = field(default=0)

    @property
    def alarmed(self) -> bool:
        return bool(self.reassessments)

    def probability(self) -> np.ndarray:
        """``[T + 1]`` P(success) at every step: the start's forecast, then each
        reassessment's from its step on."""
        p = np.full(self.horizon + 1, self.start)
        for r in self.reassessments:
            p[r.step :] = r.probability
        return p

    def lines(self, names: tuple[str, ...] = ()) -> list[str]:
        head = f"t = 0.00 s: {self.start:.0%} forecast from the start"
        tail = f"real outcome: {'success' if self.success else 'failure'}"
        if not self.reassessments:
            tail += " (no alarm)"
        return [head, *(r.text(names) for r in self.reassessments), tail]


def _checked(model: WorldModel, task: Task, runs: Trajectories) -> None:
    if runs.horizon != task.horizon:
        raise InputError(
            f"the runs have {runs.horizon} steps, task {task.name} {task.horizon}: the success "
            "criterion is judged over the task's horizon"
        )
    if runs.state_dim != model.state_dim or runs.action_dim != model.action_dim:
        raise InputError(
            f"the runs have {runs.state_dim} state and {runs.action_dim} action dims, the "
            f"{model.name} model {model.state_dim} and {model.action_dim}"
        )
    if not (np.isfinite(runs.obs).all() and np.isfinite(runs.actions).all()):
        raise InputError("the runs hold NaN or infinite states or actions")


def floor_of(runs: Trajectories) -> np.ndarray:
    """``[S]`` `FLOOR` x the sd of ``runs``' real one-step changes (floored where a dim
    never moves)."""
    T = runs.horizon
    real = np.arange(T)[None, :] < runs.lengths[:, None]  # [E, T] transitions that happened
    d = (runs.obs[:, 1:] - runs.obs[:, :-1])[real]
    return FLOOR * floored_std(d if len(d) else np.zeros((1, runs.state_dim)))


def _particle_step(
    model: WorldModel,
    state: object,
    a: torch.Tensor,
    real: torch.Tensor,
    K: int,
    scale2: torch.Tensor,
    bounds: tuple[torch.Tensor, torch.Tensor],
    generator: torch.Generator,
) -> tuple[object, torch.Tensor]:
    """One real step of ``e`` runs, K particles each: the particles step with the real
    actions ``a [e, A]`` (clamped to ``bounds``, the model's `action_bounds`), the z-score
    ``[e, S]`` of the real states ``real [e, S]`` under their spread (with the floor's square
    ``scale2``), and the particles' state put on the real states."""
    e, S = real.shape
    x = torch.clamp(a, *bounds).repeat_interleave(K, 0)
    state, s = check_step(model.step(state, x, generator), e * K, S, f"the {model.name}")
    pred = s.view(e, K, S)
    var = pred.var(1, unbiased=False) if K > 1 else torch.zeros_like(pred[:, 0])
    z = (real - pred.mean(1)).abs() / torch.sqrt(var + scale2)
    return map_state_s(state, real.repeat_interleave(K, 0)), z


def step_levels(z: np.ndarray) -> np.ndarray:
    """``[E, T]`` each step's surprise, the largest z-score over the dims of ``surprise``'s
    ``[E, T, S]`` (-inf past a run's end)."""
    return np.where(np.isnan(z), -np.inf, z).max(-1)


@torch.inference_mode()
def surprise(
    model: WorldModel,
    runs: Trajectories,
    floor: np.ndarray,
    particles: int = PARTICLES,
    seed: int = 0,
) -> np.ndarray:
    """``[E, T, S]`` the z-score of every real transition of ``runs`` under the model's
    one-step predictive (nan past each run's end).

    The model's K particles follow each run: each step starts from the real state (put into
    the model's state as a forecast's bounds are) with the real action, so a recurrent
    model's memory is of the real path.
    """
    if particles < 1:
        raise InputError(f"particles must be >= 1, got {particles}")
    E, T, S = runs.n_episodes, runs.horizon, runs.state_dim
    K = particles if model.stochastic else 1
    device = model.device
    model.eval()
    scale2 = torch.as_tensor(np.asarray(floor, np.float32), device=device) ** 2
    bounds = action_bounds(model, device)
    out = np.full((E, T, S), np.nan, np.float32)
    per = max(1, CPU_CHUNK // K)  # runs stepped together
    for i in range(0, E, per):
        obs = torch.as_tensor(runs.obs[i : i + per], dtype=torch.float32, device=device)
        act = torch.as_tensor(runs.actions[i : i + per], dtype=torch.float32, device=device)
        e = len(obs)
        generator = torch.Generator(device=device).manual_seed(monitor_stream(seed, i))
        state = init_model_state(model, obs[:, 0].repeat_interleave(K, 0), generator)
        steps = int(runs.lengths[i : i + per].max())
        for t in range(steps):
            state, z = _particle_step(
                model, state, act[:, t], obs[:, t + 1], K, scale2, bounds, generator
            )
            out[i : i + e, t] = z.cpu().numpy()
    out[np.arange(T)[None, :] >= runs.lengths[:, None]] = np.nan
    return out


def check_alpha(alpha: float) -> float:
    """``alpha``, refused in one line unless a rate in (0, 1)."""
    if not 0 < alpha < 1:
        raise InputError(f"alpha is a false-alarm rate in (0, 1), got {alpha}")
    return alpha


def run_scores(z: np.ndarray) -> np.ndarray:
    """``[E]`` each run's largest surprise, of ``surprise``'s ``[E, T, S]``."""
    return step_levels(z).max(-1)


def conformal_threshold(scores: np.ndarray, alpha: float, of: str = "") -> float:
    """The ``ceil((n + 1)(1 - alpha))``-th smallest of the n successful runs' ``scores``: a
    new run exchangeable with them exceeds it with probability at most ``alpha``.

    Raises:
        InputError: ``alpha`` outside (0, 1), or too few runs for it.
    """
    check_alpha(alpha)
    n = len(scores)
    need = math.ceil((1 - alpha) / alpha - 1e-9)  # the least n with ceil((n + 1)(1 - alpha)) <= n
    if n < need:
        raise InputError(
            f"alpha = {alpha:g} needs at least {need} successful real runs to set the "
            f"threshold, got {n}{of}"
        )
    return float(np.sort(scores)[math.ceil((n + 1) * (1 - alpha)) - 1])


def calibrate_threshold(
    model: WorldModel,
    task: Task,
    runs: Trajectories,
    alpha: float,
    particles: int = PARTICLES,
    seed: int = 0,
) -> Threshold:
    """The conformal alarm threshold for a false-alarm rate of at most ``alpha`` on
    successful runs, from the real ``runs`` of the agent that met ``task.success``.

    Raises:
        InputError: ``alpha`` outside (0, 1), or too few successful runs for it
            (``ceil((n + 1)(1 - alpha)) > n``).
    """
    check_alpha(alpha)
    _checked(model, task, runs)
    good = runs.subset(np.flatnonzero(met(task.success, runs)))
    floor = floor_of(good) if len(good) else np.ones(runs.state_dim)
    scores = run_scores(surprise(model, good, floor, particles, seed)) if len(good) else []
    value = conformal_threshold(np.asarray(scores), alpha, f" of {len(runs)}")
    return Threshold(value, alpha, len(good), floor, particles)


@torch.inference_mode()
def reassess(
    model: WorldModel,
    task: Task,
    policy: Policy,
    runs: Trajectories,
    steps: np.ndarray,
    n_samples: int = 100,
    seed: int = 0,
) -> np.ndarray:
    """``[E]`` P(success) of each run given its real path up to ``steps[e]``: N forecasts
    from the real state there over the rest of the horizon, each behind the real path so far.
    A run that has ended by then (or at the horizon) is judged on its real path alone."""
    steps = np.asarray(steps, dtype=np.int64)
    if (
        steps.shape != (len(runs),)
        or steps.min(initial=0) < 0
        or steps.max(initial=0) > runs.horizon
    ):
        raise InputError(f"steps must be one per run in [0, {runs.horizon}], got {steps.shape}")
    if n_samples < 1:
        raise InputError(f"n_samples must be >= 1, got {n_samples}")
    agent = bind_policy(policy)
    T, device = runs.horizon, model.device
    model.eval()
    N = 1 if not model.stochastic and agent.deterministic else n_samples
    p = met(task.success, runs).astype(np.float64)  # the real outcome where nothing is left
    live = (steps < T) & (steps < runs.lengths)
    for t in np.unique(steps[live]):
        idx = np.flatnonzero(live & (steps == t))
        for j in range(0, len(idx), max(1, CPU_CHUNK // N)):
            group = idx[j : j + max(1, CPU_CHUNK // N)]
            g = len(group)
            s = torch.as_tensor(runs.obs[group, t], dtype=torch.float32, device=device)
            params = {
                k: torch.as_tensor(v[group], device=device).repeat_interleave(N, 0)
                for k, v in runs.params.items()
            }
            generator = torch.Generator(device=device).manual_seed(
                monitor_stream(seed, int(group[0]), int(t))
            )
            o, a = forecast_rows(
                model, agent, s.repeat_interleave(N, 0), int(T - t), generator, params
            )
            o = o.cpu().numpy().reshape(g, N, T - t + 1, -1)
            a = a.cpu().numpy().reshape(g, N, T - t, -1)
            obs = np.concatenate(
                [np.repeat(runs.obs[group, None, : t + 1], N, 1), o[:, :, 1:]], axis=2
            )
            actions = np.concatenate([np.repeat(runs.actions[group, None, :t], N, 1), a], axis=2)
            ok = task.success(obs, actions, {k: v[group] for k, v in runs.params.items()})
            p[group] = ok.mean(1)
    return p


def _spaced(rises: np.ndarray) -> list[int]:
    """The rises at least `REARM` steps after the alarm before, `MAX_ALARMS` at most."""
    kept: list[int] = []
    for t in rises:
        if len(kept) < MAX_ALARMS and (not kept or t - kept[-1] >= REARM):
            kept.append(int(t))
    return kept


def monitor(
    model: WorldModel,
    task: Task,
    policy: Policy,
    runs: Trajectories,
    threshold: Threshold,
    n_samples: int = 100,
    seed: int = 0,
) -> list[MonitoredRun]:
    """Watch each of the real ``runs`` of ``policy``: the surprise of every step, and a
    reassessment of P(success) at each rise of the surprise through ``threshold`` (at most
    `MAX_ALARMS` per run), beside the forecast from the start.

    Args:
        model: the world model; ``threshold`` from `calibrate_threshold` with it.
        task: what success is; the runs must be of its horizon.
        policy: the agent the runs are of (it acts in the reassessments' forecasts).
        runs: real runs (`cp.rollout`'s, or logged and loaded with `load_trajectories`).
        n_samples: forecasts per reassessment.
        seed: fixes the particles' and the forecasts' sampling.
    """
    _checked(model, task, runs)
    if len(threshold.floor) != runs.state_dim:
        raise InputError(
            f"the threshold was set on {len(threshold.floor)} state dims, the runs have "
            f"{runs.state_dim}"
        )
    E, T = len(runs), runs.horizon
    z = surprise(model, runs, threshold.floor, threshold.particles, seed)  # [E, T, S]
    level = step_levels(z)
    over = level > threshold.value
    rise = over & ~np.concatenate([np.zeros((E, 1), bool), over[:, :-1]], 1)
    start = reassess(model, task, policy, runs, np.zeros(E, np.int64), n_samples, seed)
    alarms = [_spaced(np.flatnonzero(rise[e])) for e in range(E)]
    # transition t is seen at step t + 1: the reassessment forecasts from there
    pairs = [(e, int(t) + 1) for e in range(E) for t in alarms[e]]
    probs = np.empty(0)
    if pairs:
        rows = runs.subset(np.array([e for e, _ in pairs]))
        probs = reassess(
            model, task, policy, rows, np.array([s for _, s in pairs]), n_samples, seed + 1
        )
    success = met(task.success, runs)
    out, k = [], 0
    for e in range(E):
        items, previous = [], float(start[e])
        for t in alarms[e]:
            p = float(probs[k])
            dim = int(np.nanargmax(z[e, t]))
            items.append(
                Reassessment(int(t) + 1, (t + 1) * task.dt, p, previous, float(z[e, t, dim]), dim)
            )
            previous, k = p, k + 1
        out.append(
            MonitoredRun(
                float(start[e]),
                np.where(np.isfinite(level[e]), level[e], np.nan),
                tuple(items),
                bool(success[e]),
                int(runs.lengths[e]),
                task.dt,
                T,
            )
        )
    return out


class Watcher:
    """One real run watched as it happens, beside the robot: `start` with the real starting
    state, then `observe` after every real step. The same surprise, threshold and
    reassessments as `monitor` (which watches logged runs in a batch)."""

    def __init__(
        self,
        model: WorldModel,
        task: Task,
        policy: Policy,
        threshold: Threshold,
        n_samples: int = 100,
        seed: int = 0,
    ):
        if len(threshold.floor) != model.state_dim:
            raise InputError(
                f"the threshold was set on {len(threshold.floor)} state dims, the model has "
                f"{model.state_dim}"
            )
        self.model, self.task, self.policy, self.threshold = model, task, policy, threshold
        self.n_samples, self.seed = n_samples, seed
        self.K = threshold.particles if model.stochastic else 1
        self.bounds = action_bounds(model, model.device)
        floor = np.asarray(threshold.floor, np.float32)
        self.scale2 = torch.as_tensor(floor, device=model.device) ** 2

    @torch.inference_mode()
    def start(self, s0: np.ndarray, params: dict[str, np.ndarray] | None = None) -> float:
        """Begin a run at ``s0 [S]`` (task parameters name -> ``[P]``); returns the forecast
        P(success) from there."""
        s0 = np.asarray(s0, np.float32)
        if s0.shape != (self.model.state_dim,) or not np.isfinite(s0).all():
            raise InputError(f"the start must be {self.model.state_dim} finite values")
        self.params = {k: np.asarray(v)[None] for k, v in (params or {}).items()}
        self.obs, self.actions, self.alarms, self.over = [s0], [], 0, False
        self.last_alarm = -REARM
        device = self.model.device
        self.generator = torch.Generator(device=device).manual_seed(monitor_stream(self.seed))
        x = torch.as_tensor(s0, device=device)[None].repeat_interleave(self.K, 0)
        self.state = init_model_state(self.model, x, self.generator)
        self.probability = float(self._reassess(0))
        return self.probability

    @torch.inference_mode()
    def observe(self, a: np.ndarray, s: np.ndarray) -> Reassessment | None:
        """The real step: the action ``a [A]`` taken and the state ``s [S]`` it led to.
        Returns the reassessment where this step raises an alarm, else None."""
        t = len(self.actions)
        if t >= self.task.horizon:
            raise InputError(f"the run is over: {self.task.horizon} steps observed")
        a, s = np.asarray(a, np.float32), np.asarray(s, np.float32)
        if a.shape != (self.model.action_dim,) or s.shape != (self.model.state_dim,):
            raise InputError(
                f"a step is an action of {self.model.action_dim} and a state of "
                f"{self.model.state_dim} values, got {a.shape} and {s.shape}"
            )
        device = self.model.device
        self.state, z = _particle_step(
            self.model, self.state, torch.as_tensor(a, device=device)[None],
            torch.as_tensor(s, device=device)[None], self.K, self.scale2, self.bounds,
            self.generator,
        )  # fmt: skip
        z = z[0].cpu().numpy()
        self.obs.append(s)
        self.actions.append(a)
        over = bool(z.max() > self.threshold.value)
        rise, self.over = over and not self.over, over
        if not rise or self.alarms >= MAX_ALARMS or t - self.last_alarm < REARM:
            return None
        self.alarms, self.last_alarm = self.alarms + 1, t
        p, previous = float(self._reassess(t + 1)), self.probability
        self.probability = p
        dim = int(z.argmax())
        return Reassessment(t + 1, (t + 1) * self.task.dt, p, previous, float(z[dim]), dim)

    def _reassess(self, step: int) -> float:
        T = self.task.horizon
        obs = np.repeat(self.obs[-1][None], T + 1, 0)
        obs[: len(self.obs)] = self.obs
        actions = np.zeros((T, self.model.action_dim), np.float32)
        if self.actions:
            actions[: len(self.actions)] = self.actions
        run = Trajectories(obs[None], actions[None], np.array([T]), {}, self.params)
        seed = monitor_stream(self.seed, step)
        return reassess(self.model, self.task, self.policy, run, np.array([step]),
                        self.n_samples, seed)[0]  # fmt: skip
