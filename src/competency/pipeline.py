"""End-to-end runs as free functions: data, the three models, ground truth, scores."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from competency.data import collect
from competency.evaluate import Evaluation, ground_truth, score_model
from competency.models import MODELS, WorldModel, make_model, train
from competency.policies import Policy
from competency.presets import Preset
from competency.tasks import Task
from competency.types import Trajectories


@dataclass
class Experiment:
    """What `run_experiment` made: the data, trained models and their evaluation."""

    data: Trajectories | None
    models: dict[str, WorldModel]
    evaluation: Evaluation


def train_models(data: Trajectories, preset: Preset, kinds: Sequence[str] = tuple(MODELS),
                 seed: int = 0, device: str | torch.device = "cpu", progress: bool = True
                 ) -> tuple[dict[str, WorldModel], dict[str, float]]:
    """Make and train one model of each kind with the preset's configs."""
    models, seconds = {}, {}
    for kind in kinds:
        t0 = time.perf_counter()
        model = make_model(kind, data, preset.model_config(kind), seed=seed)
        train(model, data, preset.train, seed=seed, device=device, progress=progress)
        models[kind], seconds[kind] = model, time.perf_counter() - t0
    return models, seconds


def run_experiment(task: Task, preset: Preset, policy: Policy | None = None, seed: int = 0,
                   device: str | torch.device = "cpu", progress: bool = True,
                   models: dict[str, WorldModel] | None = None) -> Experiment:
    """Collect random-action data, train the three models (unless given), draw the
    instances and their real outcomes, and score every model on them."""
    policy = policy or task.make_agent()
    seconds: dict[str, float] = {}
    data = None
    if models is None:
        t0 = time.perf_counter()
        data = collect(task.make_env(), preset.n_episodes, preset.collect_horizon, seed,
                       task.name)
        seconds["collect"] = time.perf_counter() - t0
        models, train_s = train_models(data, preset, seed=seed, device=device, progress=progress)
        seconds.update({f"train {k}": v for k, v in train_s.items()})
    ev = ground_truth(task, policy, preset.n_instances, preset.n_real, seed=seed)
    ev.seconds = {**seconds, **ev.seconds}
    for kind, model in models.items():
        score = score_model(ev, task, model, policy, preset.n_samples, seed=seed, device=device,
                            name=kind)
        ev.seconds[f"forecast {kind}"] = score.seconds
    return Experiment(data, models, ev)
