"""The Ray backend of the stage store (`competency reproduce --backend ray`): every stage
that `Stages.run_all` is given (a model's training, a chunk of a ground truth or of a
forecast) becomes a Ray task that any worker runs.

A task runs the stage exactly as the local backend would (`Stages.run` on the worker), with
the same number of torch threads, on the same chunk of instances with the same random
streams, so the artefacts are the same bit for bit: floating-point sums depend on the
thread count and on the batch, never on which machine runs them. That is the store's
thread rule: every stage runs on ``--threads`` torch threads on either backend, by default
the driver's torch threads (what a local run of this machine uses), so that a local run
and a Ray run at default settings write the same store. (A training's sums split over
two threads round otherwise than over one: on the tiny preset a Ray run at one thread per
task wrote other RVAE, RNN and planner weights than a local run at this machine's two,
and, downstream, other Figure 5 samples; docs/design.md, "The stage store".)

Each task writes its own artefact and sidecar atomically into the store, which every
worker must reach at the same path (a local Ray, or a cluster's shared filesystem; a
relative store is made absolute here); a run killed midway restarts and redoes only the
stages whose artefacts are missing.

Ray is an optional dependency (``pip install 'competency[ray]'``), imported only here.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from competency.errors import CompetencyError, InputError
from competency.stages import Job, Stages


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise InputError(
            "--backend ray needs Ray, which is not installed: pip install 'competency[ray]'"
        ) from None
    return ray


def _run_stage(
    root: str, name: str, config: dict[str, Any], make: Callable[[Path], None], threads: int
) -> float:
    """One stage on a worker, as `Stages.run` runs it here; its seconds."""
    torch.set_num_threads(threads)
    stages = Stages(Path(root), log=lambda line: None)
    stages.run(name, config, make)
    return stages.seconds[name]


def _check_reachable(address: str) -> None:
    """Fail in seconds, with one line, where ``host:port`` answers no connection (Ray itself
    waits minutes for a cluster that is not there)."""
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        if address == "auto":
            return
        raise InputError(f"--ray-address {address!r} is not host:port (or ray://host:port)")
    try:
        socket.create_connection((host, int(port)), timeout=5).close()
    except OSError as e:
        raise InputError(
            f"cannot start or reach Ray at {address}: {e.strerror or e} (is the cluster up?)"
        ) from None


class RayBackend:
    """Runs stages as Ray tasks of ``threads`` CPUs (and torch threads) each (default: this
    process's torch threads, as a local run would run them), on the cluster at ``address``
    (default: ``RAY_ADDRESS``; neither: a local Ray of this machine's cores, or of
    ``num_cpus``)."""

    parallel = True

    def __init__(
        self, address: str | None = None, threads: int | None = None, num_cpus: int | None = None
    ):
        threads = torch.get_num_threads() if threads is None else threads
        if threads < 1:
            raise InputError(f"threads per Ray task must be >= 1, got {threads}")
        ray = self.ray = _import_ray()
        self.threads = threads
        if not ray.is_initialized():
            address = address or os.environ.get("RAY_ADDRESS") or None
            if address:
                _check_reachable(address)
            try:
                ray.init(
                    address=address,
                    num_cpus=None if address else num_cpus,
                    include_dashboard=False,
                    logging_level="ERROR",
                    log_to_driver=False,
                )
            except (ConnectionError, RuntimeError, ValueError) as e:
                first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
                raise InputError(
                    f"cannot start or reach Ray at {address or 'local'}: {first}"
                ) from None
        largest = max((n["Resources"].get("CPU", 0) for n in ray.nodes() if n["Alive"]), default=0)
        if threads > largest:  # Ray would wait for a node of that many CPUs forever
            raise InputError(
                f"--threads {threads}: no Ray node has {threads} CPUs (the largest has "
                f"{largest:g}); give --threads {max(1, int(largest))} or fewer"
            )
        self.task = ray.remote(_run_stage).options(num_cpus=threads)

    def run_all(self, stages: Stages, jobs: list[Job]) -> list[float]:
        """Submit every job at once, then log each as it finishes; their seconds."""
        ray = self.ray
        refs = [
            self.task.remote(str(stages.root.resolve()), name, config, make, self.threads)
            for name, config, make in jobs
        ]
        names = {ref: name for ref, (name, _, _) in zip(refs, jobs, strict=True)}
        for name, _, _ in jobs:
            stages.log(f"  {name} ... (ray)")
        seconds: dict[Any, float] = {}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            ref = done[0]
            try:
                seconds[ref] = ray.get(ref)
            except ray.exceptions.RayTaskError as e:
                cause = getattr(e, "cause", None)
                if isinstance(cause, CompetencyError):  # the library's own one-line error
                    raise cause from None
                raise
            stages.log(f"  {names[ref]}: {seconds[ref]:.0f} s (ray)")
        return [seconds[ref] for ref in refs]
