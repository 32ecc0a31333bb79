"""``competency train`` and ``competency assess``: a world model from a data file, and its
statements for one starting state."""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from competency.cli import options as opt
from competency.cli.calibrate import calibration_of
from competency.errors import InputError, unknown

if TYPE_CHECKING:
    from competency.models import WorldModel
    from competency.types import Trajectories

_say = opt.say


def train_cmd(
    data: Annotated[
        Path, typer.Argument(help="Data file from `competency collect`, or minari:<dataset id>.")
    ],
    model: Annotated[str, typer.Option(help=f"Model kind: {', '.join(opt.MODELS)}.")] = "rvae",
    out: Annotated[Path | None, typer.Option(help="Checkpoint to write.")] = None,
    preset: Annotated[
        str | None,
        typer.Option(
            help=f"Sizes: {', '.join(opt.PRESETS)} (default: quick; demo for the data of a "
            "task of one's own).",
            show_default=False,
        ),
    ] = None,
    epochs: Annotated[int | None, typer.Option(help="Epochs (default: preset's).")] = None,
    resume: Annotated[
        bool, typer.Option(help="Continue a killed run from its training state (OUT.train-state).")
    ] = False,
    seed: opt.Seed = 0,
    device: opt.Device = "cpu",
    ensemble: Annotated[
        int | None, typer.Option(help="Train an ensemble of this many models (one checkpoint).")
    ] = None,
    bootstrap: Annotated[
        bool,
        typer.Option(
            help="An ensemble's members each train on their own bootstrap resample of the "
            "episodes, as PETS's do (default: all on every episode, differing in seed only)."
        ),
    ] = False,
) -> None:
    """Train one world model (or an ensemble) on a data file and save its checkpoint.

    The full training state is written to OUT.train-state after every epoch, so that
    --resume continues a killed run; it is removed when training finishes."""
    opt.check(preset=preset, seed=seed, sizes={"epochs": epochs})
    if model not in opt.MODELS:
        raise unknown("model", model, opt.MODELS)
    if bootstrap and ensemble is None:
        raise InputError("--bootstrap is for an ensemble's members: give --ensemble E too")
    from competency import inputs
    from competency.data.minari import load_data
    from competency.models import make_model, train
    from competency.presets import get_preset

    inputs.seed_everything(seed)
    episodes = load_data(data)
    own = episodes.meta.get("variant") not in opt.VARIANTS
    p = get_preset(opt.preset_for(preset, own_task=own))
    train_on, window = episodes, ""
    if "agent" in episodes.meta and episodes.horizon > p.collect_horizon:
        # as the training stage of evaluate: an agent's episodes of the task's horizon train
        # on their first steps (competency.experiment._collection says why)
        train_on = episodes.head(p.collect_horizon)
        window = f" on each episode's first {p.collect_horizon} of {episodes.horizon} steps"
    m = make_model(
        model, train_on, p.model_config(model), seed=seed, ensemble=ensemble, bootstrap=bootstrap
    )
    out = out or Path(f"{model}.pt")
    state = out.with_name(out.name + ".train-state")
    if resume and not state.exists():
        raise InputError(f"nothing to resume: {state} does not exist")
    t0, dev = time.perf_counter(), inputs.device(device)
    result = train(
        m, train_on, p.train, epochs=epochs, seed=seed, device=dev, state_path=state, resume=resume
    )
    fitted = _fit_noise(m, episodes, seed)
    path = m.save(out)
    state.unlink(missing_ok=True)
    _say(
        f"trained {m.name}{window} for {len(result.history)} epochs in "
        f"{time.perf_counter() - t0:.1f} s (best validation loss {result.best_val:.4f}"
        f" at epoch {result.best_epoch}) -> {path}"
    )
    if fitted:
        _say(fitted)


def _fit_noise(model: WorldModel, episodes: Trajectories, seed: int) -> str:
    """Fit the forecasts' noise of random-action data whose episodes end (`fit_dispersion`);
    the line to say about it ("" where there is nothing to say)."""
    from competency.dispersion import fit_dispersion

    if "agent" in episodes.meta:  # the agent that collected them is not in the file
        if (episodes.lengths < episodes.horizon).any():
            return (
                f"the forecasts' noise is not fitted: the data's episodes end, and the agent "
                f"{episodes.meta['agent']!r} that collected them is needed to fit it "
                "(competency evaluate and reproduce fit it; cp.fit_dispersion(model, data, "
                "policy))"
            )
        return ""
    fit = fit_dispersion(model, episodes, seed=seed)
    if fit.reason:
        return ""
    return f"forecasts' noise scale {fit.scale:g} (fitted to how the data's episodes end)"


def assess(
    model: Annotated[Path, typer.Argument(help="Checkpoint from `competency train`.")],
    state: Annotated[str | None, typer.Option(help="Starting state, comma separated.")] = None,
    param: Annotated[
        list[str] | None,
        typer.Option(help="With --state: a task parameter, e.g. --param target=0.1,-0.1."),
    ] = None,
    instance: Annotated[int | None, typer.Option(help="Or: a reset seed of the task.")] = None,
    variant: Annotated[str | None, typer.Option(help="Task (default: the model's).")] = None,
    task: opt.TaskRef = None,
    agent: opt.Agent = None,
    planner: opt.Planner = None,
    preset: opt.TaskPreset = None,
    samples: Annotated[int, typer.Option(help="Forecasts (N).")] = 100,
    standard: opt.Standards = None,
    seed: opt.Seed = 0,
    device: opt.Device = "cpu",
    stages: opt.StagesOpt = None,
) -> None:
    """Competency statements for one starting state."""
    preset = opt.preset_for(preset, own_task=task is not None)
    opt.check(preset=preset, variant=variant if variant and not task else None, seed=seed,
              checkpoints=[model], sizes={"samples": samples}, agent=agent)  # fmt: skip
    from competency import inputs, outcomes, report, trust
    from competency.experiment import Given, prepare
    from competency.forecast import forecast
    from competency.models import load_model
    from competency.outcomes import state_text
    from competency.presets import get_preset
    from competency.stages import store

    inputs.seed_everything(seed)
    dev, p = inputs.device(device), get_preset(preset)
    m = load_model(model, device=dev)
    the_task = inputs.task_of(m, model, variant, task)
    standards = [outcomes.parse_standard(text, the_task.outcomes) for text in standard or []]
    s0, params = inputs.start(the_task, m.state_dim, state, param, instance)
    with store(stages, _say) as cache:
        setup = prepare(the_task, p, cache, seed, dev, given=Given(agent, [], planner))
    fc = forecast(
        m, setup.policy, s0[None], the_task.horizon, samples, seed, device=dev, params=params,
        evaluate=[the_task.success, *the_task.outcomes], keep=min(samples, trust.SAMPLES),
    )  # fmt: skip
    where = f"{the_task.name} from {state_text(s0, params)}"
    _say(f"{report.model_name(fc.model)} forecasts of {where} with agent {setup.agent}:")
    cal = calibration_of(model, the_task.name, setup.agent)
    for line in report.assessment_lines(m, fc, the_task, standards, cal):
        _say(f"  {line}")
