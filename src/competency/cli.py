"""The ``competency`` command line (typer). The only place that touches global seeds, the
layout of files on disk, and logging. Every error of the library reaches the user as one
line on stderr and a non-zero exit, never a traceback."""

from __future__ import annotations

import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Annotated

import numpy as np
import torch
import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from competency.data import collect as collect_data
from competency.data import load_trajectories, save_trajectories
from competency.errors import CompetencyError, InputError, unknown
from competency.evaluate import Evaluation, outcome_samples
from competency.forecast import forecast
from competency.models import MODELS, WorldModel, load_model, make_model, train
from competency.outcomes import statement, statements
from competency.outcomes import values as outcome_values
from competency.pipeline import run_experiment, train_models, train_planner
from competency.policies import Policy
from competency.presets import PRESETS, get_preset
from competency.report import (
    MODEL_NAMES,
    TABLE_HEADER,
    outcome_histograms,
    table_cells,
    write_report,
)
from competency.tasks import PLANNING_AGENTS, TASKS, Task, get_task
from competency.types import Params

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Competency assessment of autonomous agents with probabilistic world models.",
)
console = Console()
err = Console(stderr=True)

Variant = Annotated[str, typer.Option(help=f"Task variant: {', '.join(TASKS)}.")]
PresetOpt = Annotated[str, typer.Option(help=f"Sizes of the run: {', '.join(PRESETS)}.")]
Seed = Annotated[int, typer.Option(help="Seed of every random stream.")]
Device = Annotated[str, typer.Option(help="Torch device for models and forecasts.")]
Agent = Annotated[
    str | None,
    typer.Option(help="Agent to assess: lqr | mpc (default: the preset's, else the task's first)."),
]
Planner = Annotated[
    Path | None,
    typer.Option(help="Planning model (an rnn checkpoint) for --agent mpc; default: train one."),
]


def _seed_everything(seed: int) -> None:
    if not 0 <= seed < 2**32:
        raise InputError(f"--seed must lie in [0, 2^32), got {seed}")
    np.random.seed(seed)
    torch.manual_seed(seed)


def _device(name: str) -> torch.device:
    try:
        device = torch.device(name)
    except RuntimeError:
        raise InputError(f"unknown device {name!r}; use cpu or cuda") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise InputError("device cuda requested but no CUDA GPU is available")
    return device


def _parse_state(text: str, dim: int) -> np.ndarray:
    try:
        values = [float(v) for v in text.replace(",", " ").split()]
    except ValueError:
        raise InputError(
            f"--state must be {dim} numbers separated by commas, got {text!r}"
        ) from None
    s = np.array(values, np.float32)
    if s.shape != (dim,):
        raise InputError(f"--state needs {dim} numbers for this model, got {len(values)}")
    if not np.all(np.isfinite(s)):
        raise InputError("--state contains NaN or inf")
    return s


def _parse_params(texts: list[str] | None, task: Task) -> Params:
    """``--param name=v1,v2`` options as task parameters ``[1, P]``; the task's own names only."""
    _, expected = task.instances([0])
    out: Params = {}
    for text in texts or []:
        name, _, values = text.partition("=")
        if name not in expected:
            raise unknown(f"task parameter of {task.name}", name, expected)
        dim = expected[name].shape[1]
        try:
            p = np.array([float(v) for v in values.replace(",", " ").split()], np.float32)
        except ValueError:
            p = np.zeros(0, np.float32)
        if p.shape != (dim,) or not np.all(np.isfinite(p)):
            raise InputError(
                f"--param {name} needs {dim} finite numbers, e.g. --param {name}=0.1,-0.1"
            )
        out[name] = p[None]
    missing = sorted(set(expected) - set(out))
    if missing:
        raise InputError(
            f"{task.name} needs its task parameters with --state: --param {missing[0]}=..."
        )
    return task.check_params(out) if task.check_params else out


def _describe(s0: np.ndarray, params: Params) -> str:
    text = f"({', '.join(f'{v:.3f}' for v in s0)})"
    for name, v in params.items():
        text += f", {name} ({', '.join(f'{x:.3f}' for x in np.ravel(v))})"
    return text


def _print_table(ev: Evaluation) -> None:
    table = Table(
        title=f"Brier score on {ev.task} ({len(ev.outcomes)} instances, "
        f"{ev.n_samples} forecasts, {ev.n_real} real rollouts each)"
    )
    for col in TABLE_HEADER:
        table.add_column(col, justify="left" if col == "model" else "right")
    for row in table_cells(ev):
        table.add_row(*(escape(c) for c in row))  # "[-0.002, +0.010]" is no markup
    console.print(table)


def _instance_statements(
    ev: Evaluation,
    task: Task,
    models: dict[str, WorldModel],
    policy: Policy,
    which: list[int],
    n_samples: int,
    seed: int,
) -> list[str]:
    """Statements of each model for instances ``which``, next to what really happened."""
    lines = []
    for i in which:
        s0 = ev.s0[i]
        params = {k: v[i : i + 1] for k, v in ev.params.items()}
        lines.append(f"Starting state {i}: {_describe(s0, params)}:")
        for kind, model in models.items():
            fc = forecast(
                model,
                policy,
                s0[None],
                task.horizon,
                n_samples,
                seed,
                device=model.device,
                params=params,
            )
            lines.append(f"  {MODEL_NAMES.get(kind, kind)}: {statements(fc, task.success)[0]}")
        k = int(ev.true_successes[i])
        real = statement(k, ev.n_real, task.success.description, runs="real runs")
        lines.append(
            f"  Real environment: {real.text.replace('confidence', 'of runs')}; "
            f"the scored run {'succeeded' if ev.outcomes[i] else 'failed'}"
        )
    return lines


@app.command()
def collect(
    variant: Variant = "cartpole-stochastic",
    out: Annotated[Path, typer.Option(help="Data file to write (.npz).")] = Path("data.npz"),
    preset: PresetOpt = "quick",
    episodes: Annotated[int | None, typer.Option(help="Episodes (default: preset's).")] = None,
    horizon: Annotated[int | None, typer.Option(help="Steps per episode.")] = None,
    seed: Seed = 0,
) -> None:
    """Collect random-action episodes (task-independent training data)."""
    _seed_everything(seed)
    task, p = get_task(variant), get_preset(preset)
    t0 = time.perf_counter()
    data = collect_data(
        task.make_env(),
        p.n_episodes if episodes is None else episodes,
        p.collect_horizon if horizon is None else horizon,
        seed,
        task.name,
    )
    save_trajectories(data, out)
    console.print(
        f"collected {data.n_episodes} episodes x {data.horizon} steps of {variant} "
        f"in {time.perf_counter() - t0:.1f} s -> {out}"
    )


@app.command("train")
def train_cmd(
    data: Annotated[Path, typer.Argument(help="Data file from `competency collect`.")],
    model: Annotated[str, typer.Option(help=f"Model kind: {', '.join(MODELS)}.")] = "rvae",
    out: Annotated[Path | None, typer.Option(help="Checkpoint to write.")] = None,
    preset: PresetOpt = "quick",
    epochs: Annotated[int | None, typer.Option(help="Epochs (default: preset's).")] = None,
    resume: Annotated[
        bool, typer.Option(help="Continue a killed run from its training state (OUT.train-state).")
    ] = False,
    seed: Seed = 0,
    device: Device = "cpu",
) -> None:
    """Train one world model on a data file and save its checkpoint.

    The full training state is written to OUT.train-state after every epoch, so that
    --resume continues a killed run; it is removed when training finishes."""
    _seed_everything(seed)
    p = get_preset(preset)
    if model not in MODELS:
        raise unknown("model", model, MODELS)
    trajectories = load_trajectories(data)
    m = make_model(model, trajectories, p.model_config(model), seed=seed)
    out = out or Path(f"{model}.pt")
    state = out.with_name(out.name + ".train-state")
    if resume and not state.exists():
        raise InputError(f"nothing to resume: {state} does not exist")
    t0 = time.perf_counter()
    result = train(
        m,
        trajectories,
        p.train,
        epochs=epochs,
        seed=seed,
        device=_device(device),
        state_path=state,
        resume=resume,
    )
    path = m.save(out)
    state.unlink(missing_ok=True)
    console.print(
        f"trained {model} for {len(result.history)} epochs in "
        f"{time.perf_counter() - t0:.1f} s (best validation loss {result.best_val:.4f}"
        f" at epoch {result.best_epoch}) -> {path}"
    )


@app.command()
def assess(
    model: Annotated[Path, typer.Argument(help="Checkpoint from `competency train`.")],
    state: Annotated[str | None, typer.Option(help="Starting state, comma separated.")] = None,
    param: Annotated[
        list[str] | None,
        typer.Option(help="With --state: a task parameter, e.g. --param target=0.1,-0.1."),
    ] = None,
    instance: Annotated[int | None, typer.Option(help="Or: a reset seed of the task.")] = None,
    variant: Annotated[str | None, typer.Option(help="Task (default: the model's).")] = None,
    agent: Agent = None,
    planner: Planner = None,
    preset: PresetOpt = "quick",
    samples: Annotated[int, typer.Option(help="Forecasts (N).")] = 100,
    seed: Seed = 0,
    device: Device = "cpu",
) -> None:
    """Competency statements for one starting state."""
    _seed_everything(seed)
    m = load_model(model, device=_device(device))
    task = get_task(variant or m.info.variant or "cartpole-stochastic")
    if m.info.env_id != task.env_id:
        raise InputError(
            f"{model} is a model of {m.info.env_id}, task {task.name} runs {task.env_id}"
        )
    if param and state is None:
        raise InputError("--param goes with --state; an --instance draws its own parameters")
    if state is not None:
        s0, params = _parse_state(state, m.state_dim), _parse_params(param, task)
    else:
        if not 0 <= (instance or 0) < 2**32:
            raise InputError(f"--instance is a reset seed in [0, 2^32), got {instance}")
        starts, params = task.instances([instance or 0])
        s0 = starts[0]
    plan = (
        load_model(planner, device=_device(device), env_id=task.env_id)
        if planner is not None
        else None
    )
    agent = task.agent_name(get_preset(preset), agent)
    policy = task.build_agent(get_preset(preset), plan, agent)
    fc = forecast(
        m, policy, s0[None], task.horizon, samples, seed, device=_device(device), params=params
    )
    console.print(
        f"{MODEL_NAMES.get(m.kind, m.kind)} forecasts of {task.name} from "
        f"{_describe(s0, params)} with agent {agent}:",
        soft_wrap=True,
        highlight=False,
    )
    console.print(f"  {statements(fc, task.success)[0]}", soft_wrap=True, highlight=False)
    for outcome in task.outcomes:
        values = outcome_values(outcome, fc)[0]
        finite = values[np.isfinite(values)]
        never = (
            "" if len(finite) == len(values) else f", never in {1 - len(finite) / len(values):.0%}"
        )
        spread = (
            f"median {np.median(finite):.2f} {outcome.unit}, 5-95% "
            f"{np.quantile(finite, 0.05):.2f}-{np.quantile(finite, 0.95):.2f} {outcome.unit}"
            if len(finite)
            else "never"
        )
        console.print(f"  {outcome.description}: {spread}{never}", highlight=False)


def _evaluate(
    variant: str,
    preset: str,
    seed: int,
    device: str,
    out: Path | None,
    model_paths: list[Path] | None,
    n_statements: int,
    agent: str | None = None,
    planner: Path | None = None,
    **sizes: int | None,
) -> Evaluation:
    _seed_everything(seed)
    task, p = get_task(variant), get_preset(preset)
    overrides = {k: v for k, v in sizes.items() if v is not None}
    bad = [k for k, v in overrides.items() if v < (2 if k == "n_real" else 1)]
    if bad:
        raise InputError(
            f"--{bad[0].removeprefix('n_')} must be >= "
            f"{2 if bad[0] == 'n_real' else 1}, got {overrides[bad[0]]}"
        )
    p = replace(p, **overrides)
    dev = _device(device)
    t0 = time.perf_counter()
    models = None
    if model_paths:
        models = {}
        for path in model_paths:
            m = load_model(path, device=dev, env_id=task.env_id)
            models[m.kind if m.kind not in models else f"{m.kind}:{path.name}"] = m
    plan = load_model(planner, device=dev, env_id=task.env_id) if planner is not None else None
    exp = run_experiment(task, p, agent, seed=seed, device=dev, models=models, planner=plan)
    ev = exp.evaluation
    wall = time.perf_counter() - t0
    _print_table(ev)
    p_true = ev.true_p
    console.print(
        f"real success rate {ev.outcomes.mean():.1%}; true probabilities strictly "
        f"between 5% and 95% for {np.mean((p_true > 0.05) & (p_true < 0.95)):.0%} of "
        f"instances; wall time {wall:.0f} s on {dev}"
    )
    lines: list[str] = []
    if n_statements:
        # the instances whose true probability is closest to a half: the interesting ones
        which = [int(i) for i in np.argsort(np.abs(p_true - 0.5), kind="stable")[:n_statements]]
        lines = _instance_statements(ev, task, exp.models, exp.agent, which, p.n_samples, seed)
        for line in lines:
            console.print(line, soft_wrap=True, highlight=False)
    if out is not None:
        header = (
            f"Command: `competency {' '.join(sys.argv[1:])}`; preset `{preset}`, seed "
            f"{seed}, device {dev}, wall time {wall:.0f} s."
        )
        extra = "## Competency statements\n\n```\n" + "\n".join(lines) + "\n```" if lines else ""
        path = write_report(ev, out, header, extra)
        console.print(f"report -> {path}")
    return ev


@app.command()
def evaluate(
    variant: Variant = "cartpole-stochastic",
    preset: PresetOpt = "quick",
    model: Annotated[
        list[Path] | None,
        typer.Option(help="Checkpoints to score (repeatable); default: train all three."),
    ] = None,
    out: Annotated[Path | None, typer.Option(help="Report folder.")] = None,
    agent: Agent = None,
    planner: Planner = None,
    instances: Annotated[int | None, typer.Option(help="Instances B (default: preset's).")] = None,
    samples: Annotated[int | None, typer.Option(help="Forecasts per instance N.")] = None,
    real: Annotated[int | None, typer.Option(help="Real rollouts per instance R.")] = None,
    seed: Seed = 0,
    device: Device = "cpu",
) -> None:
    """The Brier table of the three world models on one task variant."""
    _evaluate(
        variant,
        preset,
        seed,
        device,
        out,
        model,
        2,
        agent,
        planner,
        n_instances=instances,
        n_samples=samples,
        n_real=real,
    )


@app.command()
def histogram(
    variant: Variant = "pusher-stochastic",
    instance: Annotated[int, typer.Option(help="The starting state: a reset seed.")] = 0,
    model: Annotated[
        list[Path] | None,
        typer.Option(help="Checkpoints to compare (repeatable); default: train all three."),
    ] = None,
    out: Annotated[Path, typer.Option(help="PNG to write.")] = Path("outcomes.png"),
    agent: Agent = None,
    planner: Planner = None,
    preset: PresetOpt = "quick",
    real: Annotated[int, typer.Option(help="Real rollouts R.")] = 100,
    samples: Annotated[int, typer.Option(help="Forecasts per model N.")] = 100,
    seed: Seed = 0,
    device: Device = "cpu",
) -> None:
    """Histograms of every outcome for one starting state: R real rollouts beside each
    model's N forecasts, the deterministic RNN as a single marker (paper Figure 5)."""
    _seed_everything(seed)
    task, p, dev = get_task(variant), get_preset(preset), _device(device)
    if not 0 <= instance < 2**32:
        raise InputError(f"--instance is a reset seed in [0, 2^32), got {instance}")
    t0 = time.perf_counter()
    models = {}
    for path in model or []:
        m = load_model(path, device=dev, env_id=task.env_id)
        models[m.kind if m.kind not in models else f"{m.kind}:{path.name}"] = m
    agent = task.agent_name(p, agent)
    plan = load_model(planner, device=dev, env_id=task.env_id) if planner is not None else None
    needs_plan = agent in PLANNING_AGENTS and plan is None
    if not models or needs_plan:
        data = collect_data(task.make_env(), p.n_episodes, p.collect_horizon, seed, task.name)
        if not models:
            models, _ = train_models(data, p, seed=seed, device=dev)
        if needs_plan:
            plan = train_planner(data, p, seed, dev)
    policy = task.build_agent(p, plan, agent)
    values, forecasts = outcome_samples(task, policy, models, instance, real, samples, seed, dev)
    s0, params = task.instances([instance])
    title = f"{task.name}, instance {instance}: {real} real runs, {samples} forecasts per model"
    path = outcome_histograms(task.outcomes, values, forecasts, out, title, task.horizon * task.dt)
    for o in task.outcomes:
        r = values[o.name]
        line = f"  {o.description}: real median {np.median(r):.2f}"
        for kind, f in forecasts.items():
            line += f", {MODEL_NAMES.get(kind, kind)} {np.median(f[o.name]):.2f}"
        console.print(line + f" {o.unit}", highlight=False, soft_wrap=True)
    console.print(
        f"outcomes of {_describe(s0[0], params)} in {time.perf_counter() - t0:.0f} s -> {path}",
        highlight=False,
        soft_wrap=True,
    )


@app.command("reproduce")
def reproduce_cmd(
    preset: PresetOpt = "quick",
    out: Annotated[
        Path, typer.Option(help="Folder of every stage's artefacts and the report.")
    ] = Path("reproduce"),
    variant: Annotated[
        list[str] | None, typer.Option(help="Only these variants (repeatable); default: all five.")
    ] = None,
    seed: Seed = 0,
    device: Device = "cpu",
) -> None:
    """The paper's experiments on all five variants: data, the three models and the planner,
    ground truth with the agent in the loop, forecasts, tables, figures, an HTML report.
    Stages are cached under OUT: a rerun (after a kill, say) skips what is finished."""
    from competency.reproduce import VARIANTS, reproduce

    _seed_everything(seed)
    dev = _device(device)
    path = reproduce(
        get_preset(preset),
        out,
        seed,
        dev,
        tuple(variant) if variant else VARIANTS,
        command=f"competency {' '.join(sys.argv[1:])}",
        log=lambda line: console.print(line, highlight=False, soft_wrap=True),
    )
    console.print(f"report -> {path} and {path.with_suffix('.html')}")


@app.command()
def demo(
    out: Annotated[Path, typer.Option(help="Report folder.")] = Path("demo-report"),
    preset: PresetOpt = "demo",
    agent: Agent = None,
    seed: Seed = 0,
    device: Device = "cpu",
) -> None:
    """The README's main job: train the three models on cartpole-stochastic, print the Brier
    table with the oracle, statements for two starting states, and write a report."""
    _evaluate("cartpole-stochastic", preset, seed, device, out, None, 2, agent)


def main() -> None:
    """Entry point: library errors become one line and exit code 1."""
    try:
        app()
    except CompetencyError as e:
        err.print(f"[red]error:[/] {escape(str(e))}", highlight=False, soft_wrap=True)
        sys.exit(1)
    except KeyboardInterrupt:
        err.print("interrupted")
        sys.exit(130)


if __name__ == "__main__":
    main()
