"""``competency evaluate``, ``histogram``, ``reproduce`` and ``demo``: the experiment on one
task, Figure 5 for one start, the paper's five variants, and what `make demo` runs."""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Annotated

import typer

from competency.cli import options as opt
from competency.cli.calibrate import calibration_of
from competency.errors import InputError

_say = opt.say


def evaluate(
    variant: opt.Variant = "cartpole-stochastic",
    task: opt.TaskRef = None,
    preset: opt.TaskPreset = None,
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
    overview: Annotated[
        bool, typer.Option(help="With --out: a map, monitored runs and the agents compared.")
    ] = True,
    data: Annotated[
        str,
        typer.Option(
            help="What the models train on: random, agent (the agent with exploration noise) "
            "or auto (agent where random-action episodes end early)."
        ),
    ] = "auto",
) -> None:
    """The Brier table of the three world models on one task variant."""
    preset = opt.preset_for(preset, own_task=task is not None)
    opt.check(preset=preset, variant=None if task else variant, seed=seed,
              sizes={"instances": instances, "samples": samples, "real": real},
              ensemble=ensemble, agent=agent, precision=planner_precision,
              data=data)  # fmt: skip
    from competency import inputs, outcomes, report
    from competency.experiment import Given, instance_statements, prepare, run_variant
    from competency.presets import get_preset
    from competency.stages import store

    inputs.seed_everything(seed)
    the_task, dev = inputs.task(variant, task), inputs.device(device)
    standards = [outcomes.parse_standard(text, the_task.outcomes) for text in standard or []]
    p = inputs.sized(get_preset(preset), n_instances=instances, n_samples=samples, n_real=real)
    p = inputs.planning(p, planner_precision)
    t0 = time.perf_counter()
    with store(stages, _say) as cache:
        given, kinds = Given(agent, model, planner, data), inputs.kinds(ensemble)
        setup = prepare(the_task, p, cache, seed, dev, kinds, given)
        if setup.data:
            _say(f"world models trained on {setup.data}")
        result = run_variant(setup, cache)
    ev, wall = result.evaluation, time.perf_counter() - t0
    opt.console.print(report.rich_table(ev))
    if report.epistemic_text(ev):
        _say(report.epistemic_text(ev))
    opt.console.print(report.summary_line(ev, f"wall time {wall:.0f} s on {dev}"))
    given = setup.checkpoints.items()
    found = {name: calibration_of(path, the_task.name, setup.agent) for name, path in given}
    calibrations = {name: c for name, c in found.items() if c is not None}
    said = instance_statements(result, 2, p.n_samples, seed, standards, calibrations)
    lines = report.statement_lines(said)
    for line in lines:
        _say(line)
    if out is not None:
        header = (
            f"Command: `competency {' '.join(sys.argv[1:])}`; preset `{preset}`, seed "
            f"{seed}, device {dev}, wall time {wall:.0f} s."
            + (f" World models trained on {setup.data}." if setup.data else "")
        )
        sections = []
        if overview:
            from competency.overview import best_model
            from competency.overview import overview as where_when_which
            from competency.report.where import overview_sections

            best = best_model(ev)
            ov = where_when_which(setup.models[best], the_task, setup.agent, setup.policy, p,
                                  seed, str(dev))  # fmt: skip
            Path(out).mkdir(parents=True, exist_ok=True)
            sections = overview_sections(ov, the_task, Path(out))
        _say(f"report -> {report.write_report(ev, out, header, lines, sections)}")


def histogram(
    variant: opt.Variant = "pusher-stochastic",
    task: opt.TaskRef = None,
    instance: Annotated[int, typer.Option(help="The starting state: a reset seed.")] = 0,
    model: opt.Models = None,
    out: Annotated[Path, typer.Option(help="PNG to write.")] = Path("outcomes.png"),
    agent: opt.Agent = None,
    planner: opt.Planner = None,
    preset: opt.TaskPreset = None,
    real: Annotated[int, typer.Option(help="Real rollouts R.")] = 100,
    samples: Annotated[int, typer.Option(help="Forecasts per model N.")] = 100,
    seed: opt.Seed = 0,
    device: opt.Device = "cpu",
    stages: opt.StagesOpt = None,
) -> None:
    """Histograms of every outcome for one starting state: R real rollouts beside each
    model's N forecasts, the deterministic RNN as a single marker (paper Figure 5)."""
    preset = opt.preset_for(preset, own_task=task is not None)
    opt.check(preset=preset, variant=None if task else variant, seed=seed,
              sizes={"samples": samples}, agent=agent)  # fmt: skip
    if not 0 <= instance < 2**32:
        raise InputError(f"--instance is a reset seed in [0, 2^32), got {instance}")
    from competency import inputs, report
    from competency.experiment import Given, outcome_stage, prepare
    from competency.outcomes import state_text
    from competency.presets import get_preset
    from competency.stages import store

    inputs.seed_everything(seed)
    the_task, p, dev = inputs.task(variant, task), get_preset(preset), inputs.device(device)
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
        typer.Option(
            help="Torch threads (per Ray task: its CPUs); default: torch's, on either backend."
        ),
    ] = None,
    planner_precision: opt.PlannerPrecision = None,
) -> None:
    """The paper's experiments on all five variants: data, the three models and the planner,
    ground truth with the agent in the loop, forecasts, tables, figures, an HTML report.
    Stages are cached under OUT: a rerun (after a kill, say) skips what is finished. Runs
    with the same --threads give the same artefacts on either backend. A run at another
    --samples or --real keeps the first's artefacts beside its own and reuses the rest."""
    opt.check(preset=preset, seed=seed, sizes={"instances": instances, "samples": samples,
              "real": real}, ensemble=ensemble, precision=planner_precision, backend=backend,
              threads=threads, ray_address=ray_address)  # fmt: skip
    for name in variant or []:
        opt.check(variant=name)
    from competency import inputs
    from competency.presets import get_preset
    from competency.reproduce import reproduce
    from competency.tasks import VARIANTS

    inputs.seed_everything(seed)
    p = inputs.sized(get_preset(preset), n_instances=instances, n_samples=samples, n_real=real)
    p, dev = inputs.planning(p, planner_precision), inputs.device(device)
    tasks = [*(variant or ([] if task else VARIANTS)), *(inputs.task("", t) for t in task or [])]
    command = f"competency {' '.join(sys.argv[1:])}"
    runner = inputs.backend(backend, ray_address, threads)
    path = reproduce(p, out, seed, dev, tasks, command, _say, inputs.kinds(ensemble), runner)
    _say(f"report -> {path} and {path.with_suffix('.html')}")


def demo(
    out: Annotated[Path, typer.Option(help="Report folder.")] = Path("demo-report"),
    preset: opt.PresetOpt = "demo",
    agent: Annotated[
        str,
        typer.Option(help="Agent to assess: lqr (about 4 min), or mpc, the paper's (twice that)."),
    ] = "lqr",
    seed: opt.Seed = 0,
    device: opt.Device = "cpu",
) -> None:
    """What `make demo` runs: train the three models on cartpole-stochastic, print the Brier
    table with the oracle, statements for two starting states, and write a report with a
    map, monitored runs and the agents compared. The LQR agent keeps it within a few
    minutes on a 2-core CPU; `--agent mpc` assesses the paper's planner."""
    evaluate("cartpole-stochastic", preset=preset, out=out, agent=agent, seed=seed, device=device)
