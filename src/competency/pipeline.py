"""End-to-end runs as free functions: data, the three models, ground truth, scores."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from competency.data import collect
from competency.evaluate import Evaluation, ground_truth, score_model
from competency.models import COMPARED, WorldModel, make_model, train
from competency.policies import Policy
from competency.presets import Preset
from competency.tasks import PLANNING_AGENTS, Task
from competency.types import Trajectories


@dataclass
class Experiment:
    """What `run_experiment` made: the data, trained models, their evaluation, and the
    planning model of a planning agent."""

    data: Trajectories | None
    models: dict[str, WorldModel]
    evaluation: Evaluation
    agent: Policy
    planner: WorldModel | None = None


def train_models(
    data: Trajectories,
    preset: Preset,
    kinds: Sequence[str] = COMPARED,
    seed: int = 0,
    device: str | torch.device = "cpu",
    progress: bool = True,
) -> tuple[dict[str, WorldModel], dict[str, float]]:
    """Make and train one model of each kind with the preset's configs."""
    models, seconds = {}, {}
    for kind in kinds:
        t0 = time.perf_counter()
        model = make_model(kind, data, preset.model_config(kind), seed=seed)
        train(model, data, preset.train, seed=seed, device=device, progress=progress)
        models[kind], seconds[kind] = model, time.perf_counter() - t0
    return models, seconds


def train_planner(
    data: Trajectories,
    preset: Preset,
    seed: int = 0,
    device: str | torch.device = "cpu",
    progress: bool = True,
) -> WorldModel:
    """The MPC agent's planning RNN (``preset.planner``), trained on the same random-action
    data as the PWMs with its own seed ``seed + 1`` (paper section III-B)."""
    model = make_model("rnn", data, preset.planner, seed=seed + 1)
    train(model, data, preset.train, seed=seed + 1, device=device, progress=progress)
    return model


def run_experiment(
    task: Task,
    preset: Preset,
    agent: str | None = None,
    seed: int = 0,
    device: str | torch.device = "cpu",
    progress: bool = True,
    models: dict[str, WorldModel] | None = None,
    planner: WorldModel | None = None,
) -> Experiment:
    """Collect random-action data, train the three models (unless given) and, for a
    planning agent, its planning RNN (unless given); draw the instances and their real
    outcomes with that agent, and score every model on them.

    Args:
        task: the task variant.
        preset: sizes of data, models, agent and evaluation.
        agent: the task's agent to assess (default: the preset's, else the task's first).
        seed: fixes every random stream.
        device: where models, planner and forecasts run.
        progress: show training progress bars.
        models: trained world models to score instead of training new ones.
        planner: a trained planning model for a planning agent (``"mpc"``).
    """
    agent = task.agent_name(preset, agent)
    seconds: dict[str, float] = {}
    data = None
    if models is None or (agent in PLANNING_AGENTS and planner is None):
        t0 = time.perf_counter()
        data = collect(task.make_env(), preset.n_episodes, preset.collect_horizon, seed, task.name)
        seconds["collect"] = time.perf_counter() - t0
    if models is None:
        models, train_s = train_models(data, preset, seed=seed, device=device, progress=progress)
        seconds.update({f"train {k}": v for k, v in train_s.items()})
    if agent in PLANNING_AGENTS and planner is None:
        t0 = time.perf_counter()
        planner = train_planner(data, preset, seed, device, progress)
        seconds["train planner"] = time.perf_counter() - t0
    policy = task.build_agent(preset, planner, agent)
    ev = ground_truth(task, policy, preset.n_instances, preset.n_real, seed=seed, device=device)
    ev.seconds = {**seconds, **ev.seconds}
    for kind, model in models.items():
        score = score_model(
            ev, task, model, policy, preset.n_samples, seed=seed, device=device, name=kind
        )
        ev.seconds[f"forecast {kind}"] = score.seconds
    return Experiment(data, models, ev, policy, planner)
