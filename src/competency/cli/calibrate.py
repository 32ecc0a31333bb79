"""``competency calibrate``: a checkpoint's forecasts calibrated on real runs of the agent, its
certificate, the success rate by prediction-powered inference, and the sample-size plan;
and a checkpoint's calibration where `assess` and `evaluate` look for it. A thin wrapper
over `competency.calibration`."""

from __future__ import annotations

import hashlib
import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from competency.cli import options as opt
from competency.errors import InputError

if TYPE_CHECKING:
    from competency.calibration import Calibration

_say = opt.say


def checkpoint_sha256(path: Path) -> str:
    """The sha256 of a checkpoint's bytes: what a calibration is made for."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def calibration_of(model: Path, task: str, agent: str) -> Calibration | None:
    """The checkpoint's calibration (`competency calibrate`) where it has one for this task
    and agent; a note where it has one for another."""
    from competency import calibration

    path = calibration.sidecar(model)
    if not path.exists():
        return None
    cal = calibration.load_calibration(path, checkpoint_sha256(model))
    if cal.applies_to(task, agent):
        return cal
    _say(f"(not using {path}: it calibrates agent {cal.agent} on {cal.task})")
    return None


def _plan(model: Path | None, epsilon: float, bins: int, confidence: float) -> None:
    from competency import calibration

    p_starts, where = None, "forecasts spread evenly over [0, 1]"
    if model is not None:
        path = model if model.name.endswith(".json") else calibration.sidecar(model)
        cal = calibration.load_calibration(path)
        c = cal.certificate
        p_starts = calibration.planned_starts(c)
        where = f"forecasts spread as at {c.n_starts} starts of {cal.task} ({model})"
    n = calibration.runs_needed(epsilon, bins, confidence, p_starts)
    _say(
        f"{n} held-out real runs bound the ECE at {bins} bins by {epsilon:g} with "
        f"{100 * confidence:.0f}% confidence, for a calibrated model with {where}"
    )


def calibrate_cmd(
    model: Annotated[
        Path | None, typer.Argument(help="Checkpoint to calibrate (`competency train`).")
    ] = None,
    real: Annotated[
        int | None, typer.Option(help="Real runs K to make now from the task's starts.")
    ] = None,
    runs: Annotated[
        Path | None,
        typer.Option(help="Or: a file of logged real runs (a saved rollout, or s0 + outcomes)."),
    ] = None,
    variant: Annotated[str | None, typer.Option(help="Task (default: the model's).")] = None,
    task: opt.TaskRef = None,
    agent: opt.Agent = None,
    planner: opt.Planner = None,
    preset: opt.TaskPreset = None,
    starts: Annotated[int, typer.Option(help="Unlabelled starts forecast (M).")] = 1000,
    samples: Annotated[int, typer.Option(help="Forecasts per start (N).")] = 100,
    holdout: Annotated[float, typer.Option(help="Share of the runs held out to certify.")] = 0.5,
    bins: Annotated[int, typer.Option(help="Bins of the certificate's ECE.")] = opt.BINS,
    confidence: Annotated[float, typer.Option(help="Confidence of every bound.")] = 0.95,
    epsilon: Annotated[
        float, typer.Option(help="The ECE bound to plan for (with --plan, or after a run).")
    ] = 0.05,
    plan: Annotated[
        bool, typer.Option("--plan", help="Only say how many held-out runs bound the ECE.")
    ] = False,
    out: Annotated[
        Path | None, typer.Option(help="Calibration file (default: MODEL.calibration.json).")
    ] = None,
    plot: Annotated[Path | None, typer.Option(help="Reliability diagram to write (PNG).")] = None,
    save_runs: Annotated[
        Path | None, typer.Option(help="With --real: keep the real runs here (.npz).")
    ] = None,
    replace: Annotated[
        bool, typer.Option("--replace", help="Make an existing calibration file anew.")
    ] = False,
    seed: opt.Seed = 0,
    device: opt.Device = "cpu",
    stages: opt.StagesOpt = None,
) -> None:
    """Calibrate a model's forecasts on real runs of the agent: a certificate and the
    success rate, valid whatever the model's bias; --plan says how many runs are needed."""
    if not 0 < confidence < 1:
        raise InputError(f"--confidence must be in (0, 1), got {confidence}")
    if bins < 1:
        raise InputError(f"--bins must be at least 1, got {bins}")
    if plan:
        return _plan(model, epsilon, bins, confidence)
    if model is None:
        raise InputError("give the checkpoint to calibrate (or --plan)")
    if (real is None) == (runs is None):
        raise InputError("give --real K (runs to make now) or --runs FILE (logged runs), one")
    if real is not None and real < 1:
        raise InputError(f"--real needs at least one run, got {real}")
    if real is not None and bins > round(holdout * real):
        raise InputError(
            f"{bins} bins for {round(holdout * real)} held-out real runs: give fewer bins "
            "(--bins) or more runs"
        )
    if save_runs is not None and runs is not None:
        raise InputError("--save-runs keeps runs made with --real; --runs are yours already")
    preset = opt.preset_for(preset, own_task=task is not None)
    opt.check(preset=preset, variant=variant if variant and not task else None, seed=seed,
              checkpoints=[model], sizes={"samples": samples}, agent=agent)  # fmt: skip
    from competency import calibration, inputs
    from competency.data import save_trajectories
    from competency.experiment import Given, prepare
    from competency.models import load_model
    from competency.presets import get_preset
    from competency.report.calibration import reliability_figure
    from competency.rollout import rollout
    from competency.seeds import calibration_seeds
    from competency.stages import store

    inputs.seed_everything(seed)
    dev, p = inputs.device(device), get_preset(preset)
    m = load_model(model, device=dev)
    the_task = inputs.task_of(m, model, variant, task)
    out = out or calibration.sidecar(model)
    if out.exists() and not replace:
        raise InputError(f"{out} exists: give --replace to make it anew, or --out elsewhere")
    t0 = time.perf_counter()
    with store(stages, _say) as cache:
        setup = prepare(the_task, p, cache, seed, dev, given=Given(agent, [], planner))
    if runs is not None:
        the_runs = calibration.load_runs(runs, the_task, m.info.env_id)
    else:
        made = rollout(the_task.make_env(), setup.policy, calibration_seeds(seed, real, 0),
                       the_task.horizon, device=dev)  # fmt: skip
        if save_runs is not None:
            _say(f"real runs -> {save_trajectories(made, save_runs)}")
        the_runs = calibration.runs_of(the_task, made)
    cal = calibration.calibrate(
        m, the_task, setup.policy, the_runs, agent=setup.agent,
        checkpoint_sha256=checkpoint_sha256(model), n_starts=starts, n_samples=samples,
        holdout=holdout, bins=bins, confidence=confidence, seed=seed, device=str(dev),
    )  # fmt: skip
    _say(
        f"{cal.model} on {the_task.name} with agent {setup.agent}, {cal.n_real} real runs "
        f"({time.perf_counter() - t0:.0f} s):"
    )
    for line in calibration.certificate_lines(cal):
        _say(f"  {line}")
    if cal.certificate.bound > epsilon:
        n = calibration.runs_needed(
            epsilon, bins, confidence, calibration.planned_starts(cal.certificate)
        )
        _say(
            f"  too few runs for an ECE bound of {epsilon:g}: {cal.certificate.n_runs} held "
            f"out, about {n} needed (`competency calibrate {model} --plan --epsilon {epsilon:g}`)"
        )
    if plot is not None:
        _say(f"reliability diagram -> {reliability_figure(cal.certificate, plot)}")
    _say(f"calibration -> {cal.save(out)} (`competency assess {model}` uses it)")
