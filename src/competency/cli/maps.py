"""``competency map``: where in the start space the agent is competent. A thin wrapper over
`competency.maps`."""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from competency.cli import options as opt
from competency.errors import InputError

if TYPE_CHECKING:
    from competency.tasks import Task

_say = opt.say


def _dim(task: Task, dims: int, text: str, option: str) -> int:
    """A state dimension by index or by (a unique part of) its name."""
    from competency.maps import dim_name

    if text.lstrip("-").isdigit():
        return int(text)
    found = [d for d in range(dims) if text.lower() in dim_name(task, d).lower()]
    if len(found) != 1:
        names = ", ".join(f"{d}: {dim_name(task, d)}" for d in range(dims))
        raise InputError(
            f"{option} {text!r} names {len(found)} state dimensions; choose one of {names}"
        )
    return found[0]


def _range(text: str | None, option: str) -> tuple[float, float] | None:
    if text is None:
        return None
    try:
        low, high = (float(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"{option} is LOW,HIGH, got {text!r}") from None
    return low, high


def map_cmd(
    model: Annotated[Path, typer.Argument(help="Checkpoint from `competency train`.")],
    x: Annotated[str, typer.Option("--x", help="State dimension across: index or name.")],
    y: Annotated[str, typer.Option("--y", help="State dimension up: index or name.")],
    variant: Annotated[str | None, typer.Option(help="Task (default: the model's).")] = None,
    task: opt.TaskRef = None,
    agent: opt.Agent = None,
    planner: opt.Planner = None,
    preset: opt.TaskPreset = None,
    grid: Annotated[int, typer.Option(help="Cells per side.")] = 40,
    x_range: Annotated[str | None, typer.Option(help="LOW,HIGH of --x.")] = None,
    y_range: Annotated[str | None, typer.Option(help="LOW,HIGH of --y.")] = None,
    state: Annotated[
        str | None, typer.Option(help="The other dimensions' values (default: drawn per cell).")
    ] = None,
    samples: Annotated[int, typer.Option(help="Forecasts per cell (N).")] = 20,
    refine: Annotated[
        bool, typer.Option(help="N / 4 where a region is settled, 2N where a cell is uncertain.")
    ] = True,
    checks: Annotated[int, typer.Option(help="Grid points checked with real runs.")] = 5,
    real: Annotated[int, typer.Option(help="Real runs per checked point.")] = 20,
    depth: Annotated[int, typer.Option(help="Depth of the rules' tree.")] = 2,
    out: Annotated[Path, typer.Option(help="Heat map to write (PNG).")] = Path("map.png"),
    seed: opt.Seed = 0,
    device: opt.Device = "cpu",
    stages: opt.StagesOpt = None,
) -> None:
    """Where the agent is competent: a heat map of the forecast P(success) over two state
    dimensions, low-trust cells marked, real-run checks, and rules read from a tree."""
    preset = opt.preset_for(preset, own_task=task is not None)
    opt.check(preset=preset, variant=variant if variant and not task else None, seed=seed,
              checkpoints=[model], sizes={"samples": samples}, agent=agent)  # fmt: skip
    x_span, y_span = _range(x_range, "--x-range"), _range(y_range, "--y-range")
    from competency import inputs
    from competency.experiment import Given, prepare
    from competency.maps import competency_map
    from competency.models import load_model
    from competency.presets import get_preset
    from competency.report.maps import map_figure, samples_text
    from competency.stages import store

    inputs.seed_everything(seed)
    dev, p = inputs.device(device), get_preset(preset)
    m = load_model(model, device=dev)
    the_task = inputs.task_of(m, model, variant, task)
    xd, yd = _dim(the_task, m.state_dim, x, "--x"), _dim(the_task, m.state_dim, y, "--y")
    s0 = None if state is None else inputs.parse_state(state, m.state_dim)
    t0 = time.perf_counter()
    with store(stages, _say) as cache:
        setup = prepare(the_task, p, cache, seed, dev, given=Given(agent, [], planner))
    cmap = competency_map(
        m, the_task, setup.policy, xd, yd, agent=setup.agent, grid=grid,
        x_range=x_span, y_range=y_span, state=s0,
        n_samples=samples, refine=refine, checks=checks, n_real=real, depth=depth, seed=seed,
        device=str(dev),
    )  # fmt: skip
    _say(
        f"{cmap.model} on {the_task.name} with agent {setup.agent}: {grid} x {grid} cells, "
        f"{samples_text(cmap)}, {int(cmap.samples.sum())} forecasts in {cmap.seconds:.1f} s "
        f"({time.perf_counter() - t0:.0f} s in all); "
        f"{cmap.flagged.mean():.0%} of the cells low trust"
    )
    for rule in cmap.rules:
        _say(f"  {rule.text()}")
    for c in cmap.checks:
        _say(
            f"  real check at ({c.x:.3g}, {c.y:.3g}): {c.successes}/{c.runs} "
            f"({100 * c.low:.0f}-{100 * c.high:.0f}%), forecast {c.forecast:.0%}"
        )
    _say(f"map -> {map_figure(cmap, out)}")
