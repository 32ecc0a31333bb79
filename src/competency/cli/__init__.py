"""The ``competency`` command line (typer). The only place that touches global seeds, the
layout of files on disk, and logging. Every command is a thin wrapper over
`competency.experiment`; every error of the library reaches the user as one line on stderr
and a non-zero exit, never a traceback.

Adding a command (a module per group of commands):

1. Write ``cli/NAME.py``: plain functions whose parameters are typer options (the shared
   ones from `competency.cli.options`). Its top imports only the standard library, typer,
   `competency.errors` and `competency.cli.options`; each function checks what the
   arguments alone can refuse (`options.check`), then imports the library it needs inside
   its body, so that ``competency --help`` and a wrong argument answer in well under a
   second (``tests/test_cli_speed.py`` checks that no torch is loaded).
2. Import the module below and add a row to `COMMANDS`: its name, a short help of one
   line (the command list), and the function. No command module over 300 lines.
"""

from __future__ import annotations

import sys

import typer
from rich.console import Console
from rich.markup import escape

from competency.cli import calibrate, compare, data, evaluate, maps, models, monitor, validate
from competency.errors import CompetencyError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Competency assessment of autonomous agents with probabilistic world models.",
)
err = Console(stderr=True)

COMMANDS = [
    ("collect", "Collect episodes: random actions, or an agent with noise.", data.collect),
    ("train", "Train a world model (or an ensemble) on a data file.", models.train_cmd),
    ("assess", "Competency statements for one starting state.", models.assess),
    (
        "calibrate",
        "Calibrate a model on real runs: certificate, success rate.",
        calibrate.calibrate_cmd,
    ),
    ("map", "Where the agent succeeds: a map over two state dimensions.", maps.map_cmd),
    ("monitor", "Watch real runs: alarms, and P(success) forecast again.", monitor.monitor_cmd),
    ("compare", "Which agent to send: every agent's P(success), paired.", compare.compare_cmd),
    ("evaluate", "The Brier table of the three world models on one task.", evaluate.evaluate),
    ("histogram", "Every outcome of one start: real runs beside forecasts.", evaluate.histogram),
    (
        "reproduce",
        "The paper's five variants: tables, figures, an HTML report.",
        evaluate.reproduce_cmd,
    ),
    ("validate", "Open-loop errors, coverage and MMD on held-out data.", validate.validate_cmd),
    ("demo", "What `make demo` runs: the three models on cartpole-stochastic.", evaluate.demo),
]
"""Every command: its name, its one line in the command list, its function."""

for name, short_help, command in COMMANDS:
    app.command(name, short_help=short_help)(command)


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
