"""Where is the agent competent? The forecast probability of success on a grid over two
dimensions of the starting state, the cells the trust check flags, real-run checks at a few
grid points, and plain rules read from a shallow decision tree fitted on the forecasts
(Acharya et al., arXiv 2011.09004, explain outcomes with a tree over trajectory features;
here the tree is over the starting state, so its rules say where the agent fails).

A cell's probability averages over the dimensions the map does not show: each of its
forecasts (and each real check) starts from its own draw of them from the start distribution,
unless they are fixed. All the cells' forecasts of a pass step together in `forecast`'s row
chunks; a refined map (the default) spends them where they tell (`refined`)."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from sklearn.tree import DecisionTreeRegressor

from competency.errors import InputError
from competency.forecast import forecast
from competency.models import WorldModel
from competency.outcomes import interval, met, successes
from competency.policies import Policy
from competency.rollout import rollout
from competency.seeds import calibration_seeds
from competency.tasks import Task
from competency.trust import flagged


@dataclass(frozen=True)
class Check:
    """Real runs from one grid point: ``successes`` of ``runs``, with a Wilson interval."""

    x: float
    y: float
    forecast: float
    successes: int
    runs: int
    low: float
    high: float


@dataclass(frozen=True)
class Rule:
    """One leaf of the tree: where it holds, the forecast there, and the real checks in it."""

    conditions: tuple[str, ...]
    forecast: float
    """The mean forecast probability of the region's cells."""
    share: float
    """The share of the grid's cells in the region."""
    real: tuple[int, int] | None
    """Successes and runs of the real checks in the region (None: none there)."""

    def text(self) -> str:
        where = " and ".join(self.conditions) or "everywhere"
        real = f"; real {self.real[0]}/{self.real[1]}" if self.real else ""
        return f"{where}: forecast {self.forecast:.0%} ({self.share:.0%} of the map{real})"


@dataclass(frozen=True)
class CompetencyMap:
    """The forecast probability of success over a grid of two state dimensions
    (``probability [G_y, G_x]``, rows the y values), which cells the trust check flags, the
    real checks and the rules."""

    task: str
    agent: str
    model: str
    x_name: str
    y_name: str
    x: np.ndarray
    """``[G_x]`` the grid's values of the x dimension."""
    y: np.ndarray
    """``[G_y]``."""
    probability: np.ndarray
    flagged: np.ndarray
    n_samples: int
    """N, the forecasts of a cell that is neither settled nor uncertain (`refined`)."""
    samples: np.ndarray
    """``[G_y, G_x]`` the forecasts each cell got (all N without refinement)."""
    checks: tuple[Check, ...]
    rules: tuple[Rule, ...]
    seconds: float


def dim_name(task: Task, dim: int) -> str:
    """The name of state dimension ``dim`` (the task's `state_names`, else ``s[dim]``)."""
    return task.state_names[dim] if dim < len(task.state_names) else f"s[{dim}]"


def _conditions(bounds: tuple[tuple[float, float], ...], names: tuple[str, str]) -> tuple[str, ...]:
    """``"0.1 < pole angle (rad) <= 0.2"``: one condition per bounded dimension."""
    out = []
    for (lo, hi), name in zip(bounds, names, strict=True):
        if np.isfinite(lo) and np.isfinite(hi):
            out.append(f"{lo:.3g} < {name} <= {hi:.3g}")
        elif np.isfinite(lo):
            out.append(f"{name} > {lo:.3g}")
        elif np.isfinite(hi):
            out.append(f"{name} <= {hi:.3g}")
    return tuple(out)


def _rules(
    xs: np.ndarray, p: np.ndarray, names: tuple[str, str], depth: int, checks: list[Check]
) -> tuple[Rule, ...]:
    """A depth-``depth`` regression tree on the cells' ``xs [C, 2]`` and forecasts ``p
    [C]``; one `Rule` per leaf, most cells first."""
    tree = DecisionTreeRegressor(max_depth=depth, min_samples_leaf=max(1, len(p) // 20))
    tree.fit(xs, p)
    t = tree.tree_
    points = np.array([[c.x, c.y] for c in checks]).reshape(-1, 2)
    leaf_of_cell, leaf_of_check = tree.apply(xs), tree.apply(points) if len(checks) else []
    rules = []

    def walk(node: int, bounds: tuple[tuple[float, float], ...]) -> None:
        if t.children_left[node] == -1:  # a leaf
            cells = leaf_of_cell == node
            inside = [c for c, leaf in zip(checks, leaf_of_check, strict=True) if leaf == node]
            real = (sum(c.successes for c in inside), sum(c.runs for c in inside))
            rules.append(Rule(_conditions(bounds, names), float(p[cells].mean()),
                              float(cells.mean()), real if inside else None))  # fmt: skip
            return
        d, cut = t.feature[node], float(t.threshold[node])
        below = tuple(
            (lo, min(hi, cut)) if i == d else (lo, hi) for i, (lo, hi) in enumerate(bounds)
        )
        above = tuple(
            (max(lo, cut), hi) if i == d else (lo, hi) for i, (lo, hi) in enumerate(bounds)
        )
        walk(t.children_left[node], below)
        walk(t.children_right[node], above)

    walk(0, ((-np.inf, np.inf), (-np.inf, np.inf)))
    return tuple(sorted(rules, key=lambda r: -r.share))


def competency_map(
    model: WorldModel,
    task: Task,
    policy: Policy,
    x_dim: int,
    y_dim: int,
    *,
    agent: str = "",
    grid: int = 40,
    x_range: tuple[float, float] | None = None,
    y_range: tuple[float, float] | None = None,
    state: np.ndarray | None = None,
    n_samples: int = 20,
    refine: bool = True,
    checks: int = 0,
    n_real: int = 20,
    depth: int = 2,
    seed: int = 0,
    device: str = "cpu",
) -> CompetencyMap:
    """The `CompetencyMap` of ``model``'s forecasts of ``policy`` on ``task`` over state
    dimensions ``x_dim`` and ``y_dim``.

    Args:
        grid: cells per side, G.
        x_range: the grid's extent along ``x_dim`` (default: the 1st to 99th percentile
            of 1000 starts of the task's start distribution).
        y_range: the same along ``y_dim``.
        state: ``[S]`` the other dimensions' values; default: each cell's drawn from the
            start distribution (with its task parameters), so the map averages over them.
        n_samples: forecasts per cell, N.
        refine: spend the forecasts where they tell (`refined`): a quarter of N first, N
            where that is not settled, 2N where the cell is uncertain.
        checks: grid points (spread over the map, the most uncertain first) checked with
            ``n_real`` real runs each (envs that start from an exact state: ours).
        depth: the rules' tree depth.
    """
    t0 = time.perf_counter()
    S = model.state_dim
    for name, dim in (("--x", x_dim), ("--y", y_dim)):
        if not 0 <= dim < S:
            raise InputError(
                f"{name} {dim} is not a state dimension: the state has {S}, 0 to {S - 1}"
            )
    if x_dim == y_dim:
        raise InputError(f"--x and --y are the same dimension ({x_dim}): give two")
    if grid < 2:
        raise InputError(f"the grid needs at least 2 cells a side, got {grid}")
    if n_samples < 1 or checks < 0 or (checks and n_real < 1):
        raise InputError("--samples and --real must be at least 1, --checks at least 0")
    starts, start_params = task.instances(calibration_seeds(seed, max(1000, grid * grid), 1))
    ranges = []
    for dim, given in ((x_dim, x_range), (y_dim, y_range)):
        low, high = given or np.percentile(starts[:, dim], [1, 99])
        if not low < high:
            raise InputError(f"the range of dimension {dim} is empty: {low:g} to {high:g}")
        ranges.append(np.linspace(low, high, grid))
    xv, yv = ranges
    if state is not None and np.asarray(state).shape != (S,):
        raise InputError(f"--state has {np.asarray(state).size} values, the model's states {S}")
    gy, gx = np.meshgrid(yv, xv, indexing="ij")  # [G_y, G_x]
    cells = Cells(gx.ravel(), gy.ravel(), (x_dim, y_dim), starts, start_params, state, seed)
    k, n, low = refined(model, policy, task, cells, grid, n_samples, refine, seed, device)
    p = k / n  # [C]
    done = _checks(task, policy, cells, p, xv, yv, checks, n_real, device)
    names = (dim_name(task, x_dim), dim_name(task, y_dim))
    rules = _rules(np.stack([gx.ravel(), gy.ravel()], 1), p, names, depth, done)
    return CompetencyMap(
        task=task.name, agent=agent, model=model.name,
        x_name=names[0], y_name=names[1], x=xv, y=yv, probability=p.reshape(grid, grid),
        flagged=low.reshape(grid, grid), n_samples=n_samples, samples=n.reshape(grid, grid),
        checks=tuple(done),
        rules=rules, seconds=time.perf_counter() - t0,
    )  # fmt: skip


SETTLED_SHARE = 4
"""A refined map forecasts N / 4 samples per cell first."""
UNCERTAIN = (0.2, 0.8)
"""A cell whose N forecasts' success share lies here gets N more."""


@dataclass(frozen=True)
class Cells:
    """The starting states of a map's cells: the grid's two values, and the other dims
    fixed (``state``) or drawn from the start distribution for every forecast and every real
    run anew (a pool of its starts), so that a cell's probability is the average over them."""

    x: np.ndarray
    """``[C]`` each cell's value of the map's x dim."""
    y: np.ndarray
    dims: tuple[int, int]
    pool: np.ndarray
    """``[P, S]`` starts of the task's start distribution."""
    pool_params: dict[str, np.ndarray]
    state: np.ndarray | None
    seed: int

    def rows(self, cells: np.ndarray, n: int, salt: int) -> tuple[np.ndarray, dict]:
        """``[len(cells) n, S]`` starts, ``n`` per cell in turn, and their task parameters."""
        at = np.repeat(cells, n)
        if self.state is None:
            pick = np.random.default_rng([self.seed, salt]).integers(0, len(self.pool), len(at))
            s0, params = self.pool[pick].copy(), {k: v[pick] for k, v in self.pool_params.items()}
        else:
            s0, params = np.repeat(np.asarray(self.state, float)[None], len(at), 0), {}
        s0[:, self.dims[0]], s0[:, self.dims[1]] = self.x[at], self.y[at]
        return s0, params


SETTLED_SHARE = 4
"""A refined map forecasts N / 4 samples per cell first."""
UNCERTAIN = (0.2, 0.8)
"""A cell whose N forecasts' success share lies here gets N more."""


def refined(
    model: WorldModel,
    policy: Policy,
    task: Task,
    cells: Cells,
    grid: int,
    n_samples: int,
    refine: bool,
    seed: int,
    device: str,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each cell's forecast successes ``k [C]`` of ``n [C]`` samples, and whether the trust
    check flags it ``[C]`` (on the first pass's forecasts: half of them or more flagged).

    Refined, every cell first gets N / `SETTLED_SHARE` forecasts; a cell is settled where
    they all agree (all succeed or all fail) and so do its eight neighbours', the same way
    (deep inside a region the agent surely holds or surely loses); every other cell gets N
    in all, and one whose share lies in `UNCERTAIN` N more. Unrefined: N everywhere. Each
    forecast starts from its own draw of the other dims (`Cells.rows`)."""
    first = max(1, n_samples // SETTLED_SHARE) if refine else n_samples
    C = grid * grid

    def count(at: np.ndarray, n: int, salt: int, keep: bool = False):
        s0, params = cells.rows(at, n, salt)
        fc = forecast(model, policy, s0, task.horizon, 1, seed + salt, device=device,
                      params=params, evaluate=[task.success], keep=1)  # fmt: skip
        hits = successes(fc, task.success).reshape(len(at), n).sum(1)
        if not keep:
            return hits, None
        low = flagged(model, fc, task.dt, task.success).reshape(len(at), n).mean(1) >= 0.5
        return hits, low

    every = np.arange(C)
    k, low = count(every, first, 0, keep=True)
    k, n = k.astype(np.int64), np.full(C, first)
    if first == n_samples:
        return k, n, low
    share = (k / first).reshape(grid, grid)
    sure = (share == 0) | (share == 1)
    padded = np.pad(np.where(sure, share, np.nan), 1, mode="edge")
    settled = sure.copy()
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            settled &= padded[1 + di : 1 + di + grid, 1 + dj : 1 + dj + grid] == share
    rest = np.flatnonzero(~settled.ravel())
    if len(rest):
        k[rest] += count(rest, n_samples - first, 1)[0]
        n[rest] = n_samples
    p = k / n
    mid = np.flatnonzero((n == n_samples) & (p >= UNCERTAIN[0]) & (p <= UNCERTAIN[1]))
    if len(mid):
        k[mid] += count(mid, n_samples, 2)[0]
        n[mid] += n_samples
    return k, n, low


def _checks(task, policy, cells, p, xv, yv, n, n_real, device) -> list[Check]:
    """Real runs at ``n`` grid cells: the most uncertain forecasts first, no two cells
    within a tenth of the grid of each other; each run's other dims drawn as a forecast's."""
    if n == 0:
        return []
    G = len(xv)
    chosen: list[int] = []
    for c in np.argsort(np.abs(p - 0.5), kind="stable"):
        i, j = divmod(int(c), G)
        if all(max(abs(i - a // G), abs(j - a % G)) > G // 10 for a in chosen):
            chosen.append(int(c))
        if len(chosen) == n:
            break
    s0, params = cells.rows(np.array(chosen), n_real, 3)
    runs = rollout(task.make_env(), policy, calibration_seeds(0, len(s0), 2), task.horizon,
                   states=s0, params=params, device=device)  # fmt: skip
    k = met(task.success, runs).reshape(len(chosen), n_real).sum(1)
    out = []
    for c, k_c in zip(chosen, k, strict=True):
        low, high = interval(int(k_c), n_real)
        i, j = divmod(c, G)
        out.append(Check(float(xv[j]), float(yv[i]), float(p[c]), int(k_c), n_real, low, high))
    return out
