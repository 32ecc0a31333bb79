"""The ``competency`` command line (typer). The only place that touches global seeds, the
layout of files on disk, and logging. Every command is a thin wrapper over
`competency.experiment`; every error of the library reaches the user as one line on stderr
and a non-zero exit, never a traceback."""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape

from competency import _cli_options as opt
from competency import calibration, inputs, outcomes, report, trust
from competency import validate as validation
from competency.cli_calibrate import calibrate_cmd, checkpoint_sha256
from competency.cli_map import map_cmd
from competency.data import collect as collect_data
from competency.data import load_trajectories, save_trajectories
from competency.data.minari import collect_minari, load_data
from competency.errors import CompetencyError, InputError, unknown
from competency.experiment import Given, instance_statements, outcome_stage, prepare, run_variant
from competency.forecast import forecast
from competency.models import MODELS, load_model, make_model, train
from competency.outcomes import state_text
from competency.presets import get_preset
from competency.reproduce import reproduce
from competency.stages import store
from competency.tasks import VARIANTS

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Competency assessment of autonomous agents with probabilistic world models.",
)
console, _say = opt.console, opt.say
err = Console(stderr=True)


@app.command("collect", short_help="Collect episodes: random actions, or an agent with noise.")
def collect(
    variant: opt.Variant = "cartpole-stochastic",
    task: opt.TaskRef = None,
    out: Annotated[Path, typer.Option(help="Data file to write (.npz).")] = Path("data.npz"),
    preset: opt.PresetOpt = "quick",
    episodes: Annotated[int | None, typer.Option(help="Episodes (default: preset's).")] = None,
    horizon: Annotated[int | None, typer.Option(help="Steps per episode.")] = None,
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
    inputs.seed_everything(seed)
    the_task, p = inputs.task(variant, task), get_preset(preset)
    episodes = p.n_episodes if episodes is None else episodes
    horizon = p.collect_horizon if horizon is None else horizon
    if noise is not None and agent is None:
        raise InputError("--noise is the exploration noise of an agent's actions: give --agent")
    if noise is not None and not noise >= 0:
        raise InputError(f"--noise must be a std >= 0, got {noise}")
    t0 = time.perf_counter()
    if agent is not None:
        if minari is not None:
            raise InputError("--minari writes random-action episodes: leave out --agent")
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


@app.command("train", short_help="Train a world model (or an ensemble) on a data file.")
def train_cmd(
    data: Annotated[
        Path, typer.Argument(help="Data file from `competency collect`, or minari:<dataset id>.")
    ],
    model: Annotated[str, typer.Option(help=f"Model kind: {', '.join(MODELS)}.")] = "rvae",
    out: Annotated[Path | None, typer.Option(help="Checkpoint to write.")] = None,
    preset: opt.PresetOpt = "quick",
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
    inputs.seed_everything(seed)
    p = get_preset(preset)
    if model not in MODELS:
        raise unknown("model", model, MODELS)
    if bootstrap and ensemble is None:
        raise InputError("--bootstrap is for an ensemble's members: give --ensemble E too")
    episodes = load_data(data)
    m = make_model(
        model, episodes, p.model_config(model), seed=seed, ensemble=ensemble, bootstrap=bootstrap
    )
    out = out or Path(f"{model}.pt")
    state = out.with_name(out.name + ".train-state")
    if resume and not state.exists():
        raise InputError(f"nothing to resume: {state} does not exist")
    t0, dev = time.perf_counter(), inputs.device(device)
    result = train(
        m, episodes, p.train, epochs=epochs, seed=seed, device=dev, state_path=state, resume=resume
    )
    path = m.save(out)
    state.unlink(missing_ok=True)
    _say(
        f"trained {m.name} for {len(result.history)} epochs in "
        f"{time.perf_counter() - t0:.1f} s (best validation loss {result.best_val:.4f}"
        f" at epoch {result.best_epoch}) -> {path}"
    )


@app.command("assess", short_help="Competency statements for one starting state.")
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
    preset: opt.PresetOpt = "quick",
    samples: Annotated[int, typer.Option(help="Forecasts (N).")] = 100,
    standard: opt.Standards = None,
    seed: opt.Seed = 0,
    device: opt.Device = "cpu",
    stages: opt.StagesOpt = None,
) -> None:
    """Competency statements for one starting state."""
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
    cal = _calibration_of(model, the_task.name, setup.agent)
    for line in report.assessment_lines(m, fc, the_task, standards, cal):
        _say(f"  {line}")


def _calibration_of(model: Path, task: str, agent: str) -> calibration.Calibration | None:
    """The checkpoint's calibration (`competency calibrate`) where it has one for this task
    and agent; a note where it has one for another."""
    path = calibration.sidecar(model)
    if not path.exists():
        return None
    cal = calibration.load_calibration(path, checkpoint_sha256(model))
    if cal.applies_to(task, agent):
        return cal
    _say(f"(not using {path}: it calibrates agent {cal.agent} on {cal.task})")
    return None


app.command("calibrate", short_help="Calibrate a model on real runs: certificate, success rate.")(
    calibrate_cmd
)
app.command("map", short_help="Where the agent succeeds: a map over two state dimensions.")(map_cmd)


@app.command("evaluate", short_help="The Brier table of the three world models on one task.")
def evaluate(
    variant: opt.Variant = "cartpole-stochastic",
    task: opt.TaskRef = None,
    preset: opt.PresetOpt = "quick",
    model: opt.Models = None,
    out: Annotated[Path | None, typer.Option(help="Report folder.")] = None,
    agent: opt.Agent = None,
    planner: opt.Planner = None,
    instances: opt.Instances = None,
    samples: opt.Samples = None,
    real: opt.Real = None,
    ensemble: opt.Ensemble = None,
    standard: opt.Standards = None,
    seed: opt.Seed = 0,
    device: opt.Device = "cpu",
    stages: opt.StagesOpt = None,
    planner_precision: opt.PlannerPrecision = None,
) -> None:
    """The Brier table of the three world models on one task variant."""
    inputs.seed_everything(seed)
    the_task, dev = inputs.task(variant, task), inputs.device(device)
    standards = [outcomes.parse_standard(text, the_task.outcomes) for text in standard or []]
    p = inputs.sized(get_preset(preset), n_instances=instances, n_samples=samples, n_real=real)
    p = inputs.planning(p, planner_precision)
    t0 = time.perf_counter()
    with store(stages, _say) as cache:
        given, kinds = Given(agent, model, planner), inputs.kinds(ensemble)
        setup = prepare(the_task, p, cache, seed, dev, kinds, given)
        result = run_variant(setup, cache)
    ev, wall = result.evaluation, time.perf_counter() - t0
    console.print(report.rich_table(ev))
    if report.epistemic_text(ev):
        _say(report.epistemic_text(ev))
    console.print(report.summary_line(ev, f"wall time {wall:.0f} s on {dev}"))
    given = setup.checkpoints.items()
    found = {name: _calibration_of(path, the_task.name, setup.agent) for name, path in given}
    calibrations = {name: c for name, c in found.items() if c is not None}
    said = instance_statements(result, 2, p.n_samples, seed, standards, calibrations)
    lines = report.statement_lines(said)
    for line in lines:
        _say(line)
    if out is not None:
        header = (
            f"Command: `competency {' '.join(sys.argv[1:])}`; preset `{preset}`, seed "
            f"{seed}, device {dev}, wall time {wall:.0f} s."
        )
        _say(f"report -> {report.write_report(ev, out, header, lines)}")


@app.command("histogram", short_help="Every outcome of one start: real runs beside forecasts.")
def histogram(
    variant: opt.Variant = "pusher-stochastic",
    task: opt.TaskRef = None,
    instance: Annotated[int, typer.Option(help="The starting state: a reset seed.")] = 0,
    model: opt.Models = None,
    out: Annotated[Path, typer.Option(help="PNG to write.")] = Path("outcomes.png"),
    agent: opt.Agent = None,
    planner: opt.Planner = None,
    preset: opt.PresetOpt = "quick",
    real: Annotated[int, typer.Option(help="Real rollouts R.")] = 100,
    samples: Annotated[int, typer.Option(help="Forecasts per model N.")] = 100,
    seed: opt.Seed = 0,
    device: opt.Device = "cpu",
    stages: opt.StagesOpt = None,
) -> None:
    """Histograms of every outcome for one starting state: R real rollouts beside each
    model's N forecasts, the deterministic RNN as a single marker (paper Figure 5)."""
    inputs.seed_everything(seed)
    the_task, p, dev = inputs.task(variant, task), get_preset(preset), inputs.device(device)
    if not 0 <= instance < 2**32:
        raise InputError(f"--instance is a reset seed in [0, 2^32), got {instance}")
    t0 = time.perf_counter()
    with store(stages, _say) as cache:
        setup = prepare(the_task, p, cache, seed, dev, given=Given(agent, model, planner))
        drawn = outcome_stage(setup, cache, instance, real, samples)
    path = report.outcome_figure(the_task, drawn, out)
    said = report.median_lines(the_task, drawn) + report.self_confidence_lines(the_task, drawn)
    for line in said:
        _say(line)
    s0, params = the_task.instances([instance])
    _say(f"outcomes of {state_text(s0[0], params)} in {time.perf_counter() - t0:.0f} s -> {path}")


@app.command("reproduce", short_help="The paper's five variants: tables, figures, an HTML report.")
def reproduce_cmd(
    preset: opt.PresetOpt = "quick",
    out: Annotated[Path, typer.Option(help="Folder of stages and report.")] = Path("reproduce"),
    variant: Annotated[
        list[str] | None, typer.Option(help="Only these variants (repeatable); default: all five.")
    ] = None,
    task: Annotated[list[str] | None, typer.Option(help="Tasks of your own, module:attr.")] = None,
    instances: opt.Instances = None,
    samples: opt.Samples = None,
    real: opt.Real = None,
    ensemble: opt.Ensemble = None,
    seed: opt.Seed = 0,
    device: opt.Device = "cpu",
    backend: Annotated[
        str, typer.Option(help="Where stages run: local (this process) or ray (a cluster).")
    ] = "local",
    ray_address: Annotated[
        str | None,
        typer.Option(help="Ray cluster to join (default: RAY_ADDRESS, else a local Ray)."),
    ] = None,
    threads: Annotated[
        int | None,
        typer.Option(help="Torch threads (per Ray task: its CPUs); default: torch's, Ray's 1."),
    ] = None,
    planner_precision: opt.PlannerPrecision = None,
) -> None:
    """The paper's experiments on all five variants: data, the three models and the planner,
    ground truth with the agent in the loop, forecasts, tables, figures, an HTML report.
    Stages are cached under OUT: a rerun (after a kill, say) skips what is finished. Runs
    with the same --threads give the same artefacts on either backend. A run at another
    --samples or --real keeps the first's artefacts beside its own and reuses the rest."""
    inputs.seed_everything(seed)
    p = inputs.sized(get_preset(preset), n_instances=instances, n_samples=samples, n_real=real)
    p, dev = inputs.planning(p, planner_precision), inputs.device(device)
    tasks = [*(variant or ([] if task else VARIANTS)), *(inputs.task("", t) for t in task or [])]
    command = f"competency {' '.join(sys.argv[1:])}"
    runner = inputs.backend(backend, ray_address, threads)
    path = reproduce(p, out, seed, dev, tasks, command, _say, inputs.kinds(ensemble), runner)
    _say(f"report -> {path} and {path.with_suffix('.html')}")


@app.command("validate", short_help="Open-loop errors, coverage and MMD on held-out data.")
def validate_cmd(
    model: Annotated[Path, typer.Argument(help="Checkpoint from `competency train`.")],
    data: Annotated[Path, typer.Option(help="Held-out random-action data (`collect`).")],
    rollouts: Annotated[
        Path | None, typer.Option(help="Real runs of the agent, too (.npz).")
    ] = None,
    out: Annotated[Path, typer.Option(help="Plot to write.")] = Path("validation.png"),
    samples: Annotated[int, typer.Option(help="Samples per episode.")] = 20,
    seed: opt.Seed = 0,
) -> None:
    """Open-loop k-step errors, interval coverage and MMD of a model on held-out data."""
    m = load_model(model)
    sets = [(data.stem, data), *([(rollouts.stem, rollouts)] if rollouts else [])]
    runs = [validation.validate(m, load_trajectories(f, env_id=m.info.env_id), n, samples, seed)
            for n, f in sets]  # fmt: skip
    for line in validation.validation_lines(runs) + validation.skill_warnings(runs):
        _say(line)
    _say(f"plot -> {validation.validation_figure(runs, out)}")


@app.command("demo", short_help="What `make demo` runs: the three models on cartpole-stochastic.")
def demo(
    out: Annotated[Path, typer.Option(help="Report folder.")] = Path("demo-report"),
    preset: opt.PresetOpt = "demo",
    agent: opt.Agent = None,
    seed: opt.Seed = 0,
    device: opt.Device = "cpu",
) -> None:
    """What `make demo` runs: train the three models on cartpole-stochastic, print the Brier
    table with the oracle, statements for two starting states, and write a report."""
    evaluate("cartpole-stochastic", preset=preset, out=out, agent=agent, seed=seed, device=device)


def main() -> None:
    """Entry point: library errors, and any refusal of the operating system to read or write a
    file (no space, permission denied, a read-only filesystem), become one line and exit
    code 1."""
    try:
        app()
    except CompetencyError as e:
        err.print(f"[red]error:[/] {escape(str(e))}", highlight=False, soft_wrap=True)
        sys.exit(1)
    except OSError as e:  # one the library did not name (a report's figure, say)
        where = f"{e.filename}: " if e.filename else ""
        text = f"{where}{e.strerror or e}".replace("\n", " ")
        err.print(f"[red]error:[/] {escape(text)}", highlight=False, soft_wrap=True)
        sys.exit(1)
    except KeyboardInterrupt:
        err.print("interrupted")
        sys.exit(130)


if __name__ == "__main__":
    main()
