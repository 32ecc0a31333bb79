"""``competency collect``: training data, random-action episodes or an agent's."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from competency.cli import options as opt
from competency.errors import InputError

_say = opt.say


def collect(
    variant: opt.Variant = "cartpole-stochastic",
    task: opt.TaskRef = None,
    out: Annotated[Path, typer.Option(help="Data file to write (.npz).")] = Path("data.npz"),
    preset: opt.TaskPreset = None,
    episodes: Annotated[int | None, typer.Option(help="Episodes (default: preset's).")] = None,
    horizon: Annotated[
        int | None,
        typer.Option(
            help="Steps per episode (default: the preset's; with --agent, the task's horizon)."
        ),
    ] = None,
    minari: Annotated[
        str | None, typer.Option(help="Write a local Minari dataset of this id instead.")
    ] = None,
    agent: Annotated[
        str | None,
        typer.Option(
            help="Collect with this agent of the task in the loop (default: random actions); "
            "a planning agent's model is trained on random-action data first."
        ),
    ] = None,
    noise: Annotated[
        float | None,
        typer.Option(help="With --agent: exploration noise std, x half the action range."),
    ] = None,
    seed: opt.Seed = 0,
) -> None:
    """Collect random-action episodes (task-independent training data), or episodes of an
    agent with exploration noise (--agent, --noise)."""
    preset = opt.preset_for(preset, own_task=task is not None)
    opt.check(preset=preset, variant=None if task else variant, seed=seed,
              sizes={"episodes": episodes, "horizon": horizon}, agent=agent)  # fmt: skip
    if noise is not None and agent is None:
        raise InputError("--noise is the exploration noise of an agent's actions: give --agent")
    if noise is not None and not noise >= 0:
        raise InputError(f"--noise must be a std >= 0, got {noise}")
    if agent is not None and minari is not None:
        raise InputError("--minari writes random-action episodes: leave out --agent")
    from competency import inputs
    from competency.data import collect as collect_data
    from competency.data import save_trajectories
    from competency.presets import get_preset

    inputs.seed_everything(seed)
    the_task, p = inputs.task(variant, task), get_preset(preset)
    from competency.tasks import PLANNING_AGENTS

    # an agent's episodes cover what its forecasts must, the whole task, as evaluate's do
    # (a planning agent's stay at the preset's horizon: competency.experiment._collection)
    whole = agent is not None and agent not in PLANNING_AGENTS
    if horizon is None:
        horizon = the_task.horizon if whole else p.collect_horizon
    episodes = p.n_episodes if episodes is None else episodes
    t0 = time.perf_counter()
    if agent is not None:
        from competency.experiment import Given, prepare
        from competency.stages import store

        with store(None, _say) as cache:
            setup = prepare(the_task, p, cache, seed, given=Given(agent, []))
        data = collect_data(the_task.make_env(), episodes, horizon, seed, the_task.name,
                            policy=setup.policy, noise=noise or 0.0)  # fmt: skip
        save_trajectories(data, out)
        _say(
            f"collected {data.n_episodes} episodes x {data.horizon} steps of {the_task.name} "
            f"with agent {setup.agent} (noise {noise or 0:g}) in "
            f"{time.perf_counter() - t0:.1f} s -> {out}"
        )
        return
    if minari is not None:
        from competency.data.minari import collect_minari

        folder = collect_minari(the_task.make_env(), minari, episodes, horizon, seed)
        _say(f"collected {episodes} episodes of {the_task.name} in "
             f"{time.perf_counter() - t0:.1f} s -> Minari dataset {minari} ({folder})")  # fmt: skip
        return
    data = collect_data(the_task.make_env(), episodes, horizon, seed, the_task.name)
    save_trajectories(data, out)
    _say(
        f"collected {data.n_episodes} episodes x {data.horizon} steps of {the_task.name} "
        f"in {time.perf_counter() - t0:.1f} s -> {out}"
    )
