"""The options several `competency` commands share, declared once, and the checks of the
arguments that need no library (so that a wrong name answers at once)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from competency.errors import InputError, unknown

# The names the help lists, spelled here so that `--help` imports no torch
# (tests/test_cli_speed.py checks them against the library's registries).
VARIANTS = (
    "cartpole-deterministic",
    "cartpole-stochastic",
    "pusher-deterministic",
    "pusher-stochastic",
    "pusher-partially-observable",
)
"""`competency.tasks.TASKS`."""
PRESETS = ("tiny", "demo", "quick", "cartpole-lqr", "paper")
"""`competency.presets.PRESETS`."""
MODELS = ("rvae", "rnn", "mlp", "rvae-paper")
"""`competency.models.MODELS`."""
BINS = 10
"""`competency.calibration.BINS`."""
AGENTS = {v: ("lqr", "mpc") if v.startswith("cartpole") else ("mpc",) for v in VARIANTS}
"""Each variant's `competency.tasks.Task.agents`."""
PRECISIONS = ("float32", "bfloat16", "float16")
"""`competency.policies.mpc.PRECISIONS`."""
DATA = ("auto", "random", "agent")
"""`competency.experiment.DATA`."""
BACKENDS = ("local", "ray")
"""Where `competency reproduce` runs its stages (`competency.inputs.backend`)."""

Variant = Annotated[str, typer.Option(help=f"Task variant: {', '.join(VARIANTS)}.")]
TaskRef = Annotated[
    str | None,
    typer.Option("--task", help="A Task of your own, module:attr (instead of --variant)."),
]
PresetOpt = Annotated[str, typer.Option(help=f"Sizes of the run: {', '.join(PRESETS)}.")]
TaskPreset = Annotated[
    str | None,
    typer.Option(
        help=f"Sizes of the run: {', '.join(PRESETS)} (default: quick; demo for --task).",
        show_default=False,
    ),
]
FIRST_TRY = "demo"
"""The preset of a task of one's own unless ``--preset`` says otherwise: quick's data and
models at half its training, about 2 minutes an RVAE on a 2-core CPU."""


def preset_for(preset: str | None, own_task: bool) -> str:
    """``--preset``, else `FIRST_TRY` for a task of one's own, else quick."""
    if preset is not None:
        return preset
    return FIRST_TRY if own_task else "quick"


Seed = Annotated[int, typer.Option(help="Seed of every random stream.")]
Device = Annotated[str, typer.Option(help="Torch device for models and forecasts.")]
Agent = Annotated[
    str | None, typer.Option(help="Agent to assess (default: the preset's, else the task's first).")
]
Planner = Annotated[
    Path | None,
    typer.Option(help="Planning model (an rnn checkpoint) for --agent mpc; default: train one."),
]
PlannerPrecision = Annotated[
    str | None,
    typer.Option(
        help="The MPC planner's rollouts in float32, bfloat16 or float16 (default: the preset's)."
    ),
]
Instances = Annotated[int | None, typer.Option(help="Instances B (default: preset's).")]
Samples = Annotated[int | None, typer.Option(help="Forecasts per instance N (default: preset's).")]
Real = Annotated[int | None, typer.Option(help="Real rollouts per instance R (default: preset's).")]
Models = Annotated[
    list[Path] | None,
    typer.Option("--model", help="Checkpoints to score (repeatable); default: train all three."),
]
StagesOpt = Annotated[
    Path | None,
    typer.Option(help="Keep every stage's artefacts here and reuse them (default: a temp folder)."),
]
Ensemble = Annotated[
    int | None,
    typer.Option(help="Also score an ensemble of this many models of each kind (rvae-xE ...)."),
]
Standards = Annotated[
    list[str] | None,
    typer.Option(
        "--standard", help='Self-confidence against a standard, e.g. "time_to_target<=8".'
    ),
]

console = Console()


def say(text: str) -> None:
    """Print one line of a command's output: no highlighting, long lines not wrapped."""
    console.print(text, highlight=False, soft_wrap=True)


def check(
    *,
    preset: str | None = None,
    variant: str | None = None,
    seed: int | None = None,
    checkpoints: list[Path | None] | None = None,
    sizes: dict[str, int | None] | None = None,
    ensemble: int | None = None,
    agent: str | None = None,
    precision: str | None = None,
    backend: str | None = None,
    threads: int | None = None,
    ray_address: str | None = None,
    data: str | None = None,
) -> None:
    """Refuse what the arguments alone show to be wrong before the library is imported, so
    that the answer comes at once: an unknown preset, variant, agent of a variant, planner
    precision, training data or backend; a seed out of range; a size (``sizes``:
    ``{"instances": n}``) below one (``real`` below two: the oracle needs two re-runs); an
    ensemble of none; a checkpoint that is not there."""
    if preset is not None and preset not in PRESETS:
        raise unknown("preset", preset, PRESETS)
    if variant is not None and variant not in VARIANTS:
        raise unknown("variant", variant, VARIANTS)
    if seed is not None and not 0 <= seed < 2**32:
        raise InputError(f"--seed must lie in [0, 2^32), got {seed}")
    for name, value in (sizes or {}).items():
        least = 2 if name == "real" else 1
        if value is not None and value < least:
            raise InputError(f"--{name} must be >= {least}, got {value}")
    if ensemble is not None and ensemble < 1:
        raise InputError(f"--ensemble needs at least one member, got {ensemble}")
    if agent is not None and variant is not None and agent not in AGENTS[variant]:
        raise unknown(f"agent for {variant}", agent, AGENTS[variant])
    if precision is not None and precision not in PRECISIONS:
        raise InputError(
            f"--planner-precision must be one of {', '.join(PRECISIONS)}, got {precision!r}"
        )
    if data is not None and data not in DATA:
        raise unknown("training data", data, DATA)
    if backend is not None and backend not in BACKENDS:
        raise unknown("backend", backend, BACKENDS)
    if threads is not None and threads < 1:
        raise InputError(f"--threads must be >= 1, got {threads}")
    if backend == "local" and ray_address is not None:
        raise InputError("--ray-address needs --backend ray")
    if any(path is not None for path in checkpoints or []):
        from competency._io import existing_file  # what `load_model` reads them with

        for path in checkpoints or []:
            if path is not None:
                existing_file(path, "checkpoint")
