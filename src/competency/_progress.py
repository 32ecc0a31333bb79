"""Progress of every long stage: a rich bar with elapsed time and ETA where the output is a
terminal; elsewhere (a log file, a pipe, a test) plain lines with the elapsed time, so that
a run whose output is not a terminal still says how far it is. Both go to stdout, with the
command's own lines (stderr holds errors only)."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from rich.console import Console
from rich.progress import (
    BarColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

EVERY = 10.0
"""Seconds between two plain lines of a bar of steps (each epoch has its own line)."""


@contextmanager
def progress_bar(
    description: str,
    total: int,
    enabled: bool = True,
    *,
    unit: str = "steps",
    start: int = 0,
    each: bool = False,
    keep: bool = False,
) -> Iterator[Callable[..., None]]:
    """A bar of ``total`` steps (``start`` of them done); yields ``advance(note="")``.

    Where stdout is not a terminal it prints plain lines instead: one per ``advance`` with
    ``each`` (an epoch, with its ``note``: the losses), else one every `EVERY` seconds and
    one at the end. ``keep`` leaves a terminal's bar on screen. Disabled, it prints nothing.
    """
    console = Console()
    if not enabled:
        yield lambda note="": None
    elif console.is_terminal or console.is_jupyter:
        columns = [
            TextColumn(f"[bold]{description}[/]"),
            BarColumn(),
            TextColumn(f"{{task.completed}}/{{task.total}} {unit}"),
            TextColumn("{task.fields[note]}"),
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
        ]
        with Progress(*columns, console=console, transient=not keep) as bar:
            task = bar.add_task(description, total=total, completed=start, note="")
            yield lambda note="": bar.update(task, advance=1, note=note)
    else:
        t0, done, last = time.perf_counter(), start, 0.0

        def line(note: str = "") -> None:
            took = time.perf_counter() - t0
            text = f"{description} {done}/{total} {unit}{f'  {note}' if note else ''}"
            left = took * (total - done) / (done - start) if start < done < total else 0.0
            eta = f", ETA {left:.0f} s" if left >= 1 else ""
            print(f"{text}  [{took:.1f} s{eta}]", flush=True)

        def advance(note: str = "") -> None:
            nonlocal done, last
            done += 1
            if each or (time.perf_counter() - t0 - last >= EVERY and done < total):
                last = time.perf_counter() - t0
                line(note)

        yield advance
        if not each:
            line()
