"""``competency validate``: a model's open-loop scores on held-out data."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from competency.cli import options as opt

_say = opt.say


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
    opt.check(checkpoints=[model])
    from competency import validate as validation
    from competency.data import load_trajectories
    from competency.models import load_model

    m = load_model(model)
    sets = [(data.stem, data), *([(rollouts.stem, rollouts)] if rollouts else [])]
    runs = [validation.validate(m, load_trajectories(f, env_id=m.info.env_id), n, samples, seed)
            for n, f in sets]  # fmt: skip
    for line in validation.validation_lines(runs) + validation.skill_warnings(runs):
        _say(line)
    _say(f"plot -> {validation.validation_figure(runs, out)}")
