"""Write the "Commands and options" section of docs/reference/cli.md from the command line's
own help (every command of `competency.cli.COMMANDS`, its docstring and its options), so
that the page cannot drift from the code: ``python scripts/cli_reference.py`` rewrites it,
``--check`` fails where the page differs (the test suite runs that)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import typer.main
from typer.core import TyperArgument, TyperOption

from competency.cli import COMMANDS, app

PAGE = Path(__file__).resolve().parents[1] / "docs" / "reference" / "cli.md"
START = "## Commands and options\n"
NOTE = (
    "Made from the commands' own help by `python scripts/cli_reference.py` (the tests check\n"
    "that this page is what it writes).\n"
)


def _names(param: TyperArgument | TyperOption) -> str:
    if isinstance(param, TyperArgument):
        return f"`{param.name.upper()}` (argument)"
    return " / ".join(f"`{n}`" for n in [*param.opts, *param.secondary_opts])


def _help(param: TyperArgument | TyperOption) -> str:
    text = " ".join((param.help or "").split())
    default = param.default
    if isinstance(param, TyperOption) and param.show_default is not False:
        if param.is_flag:
            text += " (default: on)" if default is True else ""
        elif default is not None and default != [] and not callable(default):
            text += f" (default: `{default}`)"
    return text.replace("|", "\\|")


def section() -> str:
    """The section's Markdown, one sub-section per command in the command list's order."""
    group = typer.main.get_command(app)
    out = [START, "\n", NOTE]
    for name, _, _ in COMMANDS:
        command = group.commands[name]
        doc = " ".join((command.help or "").split())
        out += [f"\n### `competency {name}`\n\n{doc}\n\n| option | what it sets |\n|---|---|\n"]
        for param in command.params:
            if param.name != "help":
                out.append(f"| {_names(param)} | {_help(param)} |\n")
    return "".join(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="fail where the page differs")
    args = parser.parse_args()
    text = PAGE.read_text()
    if START not in text:
        sys.exit(f"{PAGE} has no '{START.strip()}' section")
    page = text[: text.index(START)] + section()
    if args.check:
        if page != text:
            sys.exit(f"{PAGE} is not what the command line says: run {Path(__file__).name}")
        return
    PAGE.write_text(page)


if __name__ == "__main__":
    main()
