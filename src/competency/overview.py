"""Where, when and which, for an evaluation's report: a map of the variant's start space,
one monitored run, and the task's agents compared, each at sizes scaled to the run's preset
(`sizes`), with the model the evaluation scored best."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from competency.agent import Policy
from competency.compare import Comparison, compare
from competency.errors import CompetencyError, InputError
from competency.evaluate import Evaluation, rerun_scores
from competency.maps import CompetencyMap, competency_map
from competency.models import WorldModel
from competency.monitor import MonitoredRun, Threshold, calibrate_threshold, monitor
from competency.presets import Preset
from competency.rollout import rollout
from competency.seeds import instance_seeds, monitor_seeds
from competency.tasks import PLANNING_AGENTS, Task

ALPHA = 0.1
"""The monitor's false-alarm rate in a report (it needs 9 successful calibration runs)."""
MAP_DIMS = {"cartpole": (2, 3)}
"""The two state dims a report maps, by env family (the pole's angle and its rate); others:
the two the start distribution spreads most."""


@dataclass(frozen=True)
class Sizes:
    grid: int
    samples: int
    checks: int
    real: int
    calibration: int
    starts: int


def sizes(preset: Preset) -> Sizes:
    """A report's sizes: a 12 x 12 map of up to 10 forecasts a cell and 100 calibration runs
    at a CPU preset (quick: a minute or so beside its evaluation), a few cells and runs at
    ``tiny``."""
    small = preset.n_instances < 50
    return Sizes(
        grid=5 if small else 12,
        samples=min(preset.n_samples, 10),
        checks=2 if small else 3,
        real=min(preset.n_real, 10),
        calibration=30 if small else 100,
        starts=preset.n_instances if small else 20,
    )


@dataclass(frozen=True)
class Overview:
    """What the report shows of where, when and which (None: not made, with ``why``)."""

    model: str
    map: CompetencyMap | None
    threshold: Threshold | None
    watched: list[MonitoredRun]
    comparison: Comparison | None
    why: dict[str, str]
    """Section -> why it is missing."""


def best_model(ev: Evaluation) -> str:
    """The model with the lowest Brier against the re-runs in ``ev``."""
    scores = rerun_scores(ev)
    return min(scores, key=lambda k: float(scores[k].mean()))


def map_dims(task: Task, dims: int, seed: int = 0) -> tuple[int, int]:
    """The two state dims a report maps (`MAP_DIMS`)."""
    for family, pair in MAP_DIMS.items():
        if family in task.name and max(pair) < dims:
            return pair
    s0, _ = task.instances(instance_seeds(seed, 200))
    first, second = np.argsort(-s0.std(0), kind="stable")[:2]
    return int(first), int(second)


def overview(
    model: WorldModel,
    task: Task,
    agent: str,
    policy: Policy,
    preset: Preset,
    seed: int = 0,
    device: str = "cpu",
) -> Overview:
    """The map (for a task that names its state dims), a monitored run and the comparison of
    ``task``'s agents that need no planner of their own (beside ``agent``), for ``model``
    (the one the evaluation scored best)."""
    n, why = sizes(preset), {}
    cmap = None
    if task.state_names:
        x, y = map_dims(task, model.state_dim, seed)
        args = {"agent": agent, "grid": n.grid, "n_samples": n.samples, "n_real": n.real,
                "seed": seed, "device": device}  # fmt: skip
        try:
            cmap = competency_map(model, task, policy, x, y, checks=n.checks, **args)
        except CompetencyError as e:  # an env that cannot start at a map's states
            why["checks"] = f"no real checks: {e}"
            cmap = competency_map(model, task, policy, x, y, checks=0, **args)
    else:
        why["map"] = (
            f"{task.name} names no state dims (Task.state_names), so the report does not "
            "guess which two to map: `competency map MODEL --x DIM --y DIM` maps any two"
        )
    threshold, watched = None, []
    env = task.make_env()
    cal = rollout(env, policy, monitor_seeds(seed, n.calibration, 0), task.horizon, device=device)
    try:
        threshold = calibrate_threshold(model, task, cal, ALPHA, seed=seed)
    except InputError as e:
        why["monitor"] = str(e)
    if threshold is not None:
        runs = rollout(env, policy, monitor_seeds(seed, 8, 1), task.horizon, device=device)
        watched = monitor(model, task, policy, runs, threshold, n.samples, seed)
        failed = [r for r in watched if not r.success]
        watched = (failed + [r for r in watched if r.success])[:3]  # failures first, if any
    others = {
        name: task.make_agent(name)
        for name in task.agents
        if name != agent and name not in PLANNING_AGENTS
    }
    comparison = None
    if others:
        s0, params = task.instances(instance_seeds(seed, n.starts))
        comparison = compare(model, task, {agent: policy, **others}, s0, n.samples, seed,
                             params=params, device=device)  # fmt: skip
    else:
        why["compare"] = (
            f"{task.name} has no other agent that runs without a planner of its own: "
            "`competency compare --agent A --agent B` trains one"
        )
    return Overview(model.name, cmap, threshold, watched, comparison, why)
