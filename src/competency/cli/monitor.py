"""``competency monitor``: is the running agent still on track? A thin wrapper over
`competency.monitor`."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from competency.cli import options as opt
from competency.errors import InputError

_say = opt.say


def monitor_cmd(
    model: Annotated[Path, typer.Argument(help="Checkpoint from `competency train`.")],
    variant: Annotated[str | None, typer.Option(help="Task (default: the model's).")] = None,
    task: opt.TaskRef = None,
    agent: opt.Agent = None,
    planner: opt.Planner = None,
    preset: opt.TaskPreset = None,
    alpha: Annotated[
        float, typer.Option(help="False-alarm rate on successful runs at most this.")
    ] = 0.05,
    calibration: Annotated[
        int, typer.Option(help="Real runs whose successes set the threshold.")
    ] = 100,
    calibration_runs: Annotated[
        Path | None, typer.Option(help="Logged real runs to set it on instead (a saved rollout).")
    ] = None,
    runs: Annotated[int, typer.Option(help="Real runs to watch.")] = 3,
    replay: Annotated[
        Path | None, typer.Option(help="Logged real runs to watch instead (a saved rollout).")
    ] = None,
    samples: Annotated[int, typer.Option(help="Forecasts per reassessment (N).")] = 100,
    particles: Annotated[int, typer.Option(help="Model particles behind the surprise.")] = 32,
    out: Annotated[Path, typer.Option(help="Figure to write (PNG).")] = Path("monitor.png"),
    seed: opt.Seed = 0,
    device: opt.Device = "cpu",
    stages: opt.StagesOpt = None,
) -> None:
    """Watch the agent's real runs: the surprise of each step under the model, and P(success)
    forecast again whenever it crosses a conformal threshold."""
    preset = opt.preset_for(preset, own_task=task is not None)
    opt.check(preset=preset, variant=variant if variant and not task else None, seed=seed,
              agent=agent)  # fmt: skip
    if not 0 < alpha < 1:
        raise InputError(f"--alpha is a false-alarm rate in (0, 1), got {alpha}")
    if min(calibration, runs, samples, particles) < 1:
        raise InputError("--calibration, --runs, --samples and --particles must be at least 1")
    from competency import inputs
    from competency.calibration import runs_of
    from competency.data import load_trajectories
    from competency.experiment import Given, prepare
    from competency.models import load_model
    from competency.monitor import calibrate_threshold, monitor
    from competency.presets import get_preset
    from competency.report.monitor import monitor_figure
    from competency.rollout import rollout
    from competency.seeds import monitor_seeds
    from competency.stages import store

    inputs.seed_everything(seed)
    dev, p = inputs.device(device), get_preset(preset)
    m = load_model(model, device=dev)
    the_task = inputs.task_of(m, model, variant, task)
    t0 = time.perf_counter()
    with store(stages, _say) as cache:
        setup = prepare(the_task, p, cache, seed=seed, device=dev, given=Given(agent, [], planner))

    def real(path: Path | None, n: int, part: int):
        if path is not None:
            logged = load_trajectories(path)
            runs_of(the_task, logged, str(path))  # of this task's env and horizon, finite
            return logged
        seeds = monitor_seeds(seed, n, part)
        return rollout(the_task.make_env(), setup.policy, seeds, the_task.horizon, device=dev)

    threshold = calibrate_threshold(m, the_task, real(calibration_runs, calibration, 0), alpha,
                                    particles, seed)  # fmt: skip
    _say(
        f"threshold {threshold.value:.2f} sd, from {threshold.runs} successful real runs: false "
        f"alarms on at most {alpha:.0%} of successful runs"
    )
    watched = monitor(m, the_task, setup.policy, real(replay, runs, 1), threshold, samples, seed)
    for i, run in enumerate(watched):
        _say(f"run {i + 1}:")
        for line in run.lines(the_task.state_names):
            _say(f"  {line}")
    failed = [r for r in watched if not r.success]
    _say(
        f"{sum(r.alarmed for r in watched)} of {len(watched)} runs alarmed; {len(failed)} "
        f"failed, {sum(r.alarmed for r in failed)} of them alarmed "
        f"({time.perf_counter() - t0:.0f} s)"
    )
    title = f"{the_task.name}, agent {setup.agent}: {m.name}"
    _say(f"figure -> {monitor_figure(watched, threshold, title, out)}")
