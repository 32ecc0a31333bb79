"""`competency reproduce`: the paper's experiments end to end (Tables I and II, Figures 4
and 5) on the five task variants, as cached, resumable stages.

Each variant is one `competency.experiment.run_variant` under ``out/<variant>/``: data, the
three PWMs and the planning RNN, the ground truth, every model's forecasts and, for a Pusher
variant, the outcomes of one starting state. A rerun skips every stage whose artefact and
key are in place, so killing the run loses at most the stages in progress (and a killed
training resumes from its last epoch). The report (Markdown and a self-contained HTML file)
is rebuilt from the artefacts every time.

With a parallel backend (``--backend ray``: `competency.distributed`) the variants run side
by side, each stage a task on the cluster, and the artefacts are those of the local run.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import torch

from competency.errors import InputError, unknown
from competency.experiment import prepare, run_variant
from competency.models import COMPARED
from competency.presets import Preset
from competency.report.paper import write_paper_report
from competency.stages import Backend, Stages
from competency.store import load_truth, save_truth
from competency.tasks import ENVIRONMENTS, VARIANTS, Task

__all__ = ["ENVIRONMENTS", "VARIANTS", "load_truth", "reproduce", "save_truth"]


def reproduce(
    preset: Preset,
    out: str | Path,
    seed: int = 0,
    device: str | torch.device = "cpu",
    variants: Sequence[str | Task] = VARIANTS,
    command: str = "",
    log: Callable[[str], None] = print,
    kinds: Sequence[str] = COMPARED,
    backend: Backend | None = None,
) -> Path:
    """Run (or resume) every stage of every variant (a paper variant's name, or a `Task` of
    your own, reported after the paper's) under ``out`` and write the report, for the
    world models ``kinds`` (an ensemble named ``"rvae-x5"``), on ``backend`` (None: in
    this process); returns the Markdown summary's path."""
    for v in variants:
        if isinstance(v, str) and v not in VARIANTS:
            raise unknown("variant", v, VARIANTS)
    if not variants:
        raise InputError("reproduce needs at least one variant")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} is a file, not a folder")
    device = torch.device(device)
    stages = Stages(out, log, backend=backend)
    t0 = time.perf_counter()

    def one(i: int, v: str | Task) -> tuple[str, Any]:
        name = v if isinstance(v, str) else v.name
        log(f"[{i + 1}/{len(variants)}] {name}")
        setup = prepare(v, preset, stages, seed, device, kinds)
        if setup.data != "random actions":  # the paper's data: said by the report
            log(f"  {name}: world models trained on {setup.data}")
        return name, run_variant(setup, stages)

    if backend is not None and backend.parallel:  # each variant's stages wait on the cluster
        with ThreadPoolExecutor(len(variants)) as pool:
            results = dict(pool.map(one, range(len(variants)), variants))
    else:
        results = dict(one(i, v) for i, v in enumerate(variants))
    wall = time.perf_counter() - t0
    return write_paper_report(results, out, preset, seed, device, command, wall, stages)
