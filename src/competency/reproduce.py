"""`competency reproduce`: the paper's experiments end to end (Tables I and II, Figures 4
and 5) on the five task variants, as cached, resumable stages.

Per variant: collect random-action data; train the three PWMs and the planning RNN; draw
the instances and their ground truth with the agent in the loop; forecast every instance
with every model; for a Pusher variant, the outcome histograms of one starting state. Each
stage writes its artefact atomically under ``out/<variant>/`` beside a ``.stage.json`` that
holds the hash of everything the artefact depends on (its config, the device and its
inputs' hashes).
A rerun skips every stage whose artefact and hash are in place, so killing the run loses at
most the stage in progress (and a killed training resumes from its last epoch). The report
(Markdown and a self-contained HTML file) is rebuilt from the artefacts every time.
"""

from __future__ import annotations

import hashlib
import json
import time
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from competency._io import atomic_write
from competency.data import collect, load_trajectories, save_trajectories
from competency.data.store import param_arrays, read_params
from competency.errors import FileFormatError, InputError, unknown
from competency.evaluate import (
    Evaluation,
    ground_truth,
    outcome_samples,
    score_probabilities,
)
from competency.forecast import forecast
from competency.models import COMPARED, load_model, make_model, train
from competency.outcomes import probability
from competency.presets import Preset
from competency.tasks import PLANNING_AGENTS, get_task
from competency.version import __version__

ENVIRONMENTS: dict[str, tuple[str, ...]] = {
    "CartPole": ("cartpole-deterministic", "cartpole-stochastic"),
    "Pusher": ("pusher-deterministic", "pusher-stochastic", "pusher-partially-observable"),
}
"""The paper's two environments and their variants, in table order."""

VARIANTS: tuple[str, ...] = tuple(v for vs in ENVIRONMENTS.values() for v in vs)


def _digest(config: dict[str, Any]) -> str:
    text = json.dumps(config, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass
class Stages:
    """Cached stages under ``root``: an artefact is remade only when its key changes."""

    root: Path
    log: Callable[[str], None] = print
    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)

    def run(
        self, name: str, config: dict[str, Any], make: Callable[[Path], None]
    ) -> tuple[Path, str]:
        """The artefact ``root/name`` and its key; ``make(path)`` writes it (atomically)
        unless a finished stage with the same key is already there."""
        path = self.root / name
        sidecar = path.with_name(path.name + ".stage.json")
        key = _digest({**config, "package_version": __version__})
        if path.exists() and sidecar.exists():
            try:
                record = json.loads(sidecar.read_text())
            except (OSError, ValueError):
                record = {}
            if record.get("key") == key:
                self.skipped.append(name)
                self.seconds[name] = float(record.get("seconds", 0.0))
                self.log(f"  {name}: done already ({self.seconds[name]:.0f} s), skipped")
                return path, key
        self.log(f"  {name} ...")
        t0 = time.perf_counter()
        make(path)
        took = time.perf_counter() - t0
        record = {"key": key, "config": config, "seconds": took}
        atomic_write(sidecar, lambda tmp: tmp.write_text(json.dumps(record, default=str)))
        self.ran.append(name)
        self.seconds[name] = took
        self.log(f"  {name}: {took:.0f} s")
        return path, key


def _save_truth(ev: Evaluation, path: Path) -> None:
    meta = {"task": ev.task, "agent": ev.agent, "n_real": ev.n_real, "oracle": ev.oracle}

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            np.savez(
                f,
                instance_seeds=ev.instance_seeds,
                s0=ev.s0,
                outcomes=ev.outcomes,
                true_successes=ev.true_successes,
                meta=np.array(json.dumps(meta)),
                **param_arrays(ev.params),
            )

    atomic_write(path, write)


def _load_truth(path: Path) -> Evaluation:
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            params = read_params(z)
            return Evaluation(
                meta["task"],
                meta["agent"],
                z["instance_seeds"],
                z["s0"],
                z["outcomes"],
                z["true_successes"],
                int(meta["n_real"]),
                0,
                float(meta["oracle"]),
                params,
            )
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as e:
        raise FileFormatError(f"{path} is not a ground-truth file of reproduce ({e})") from None


@dataclass
class VariantResult:
    """What `run_variant` leaves: the scored evaluation and its figures."""

    evaluation: Evaluation
    histogram: Path | None = None


def run_variant(
    variant: str,
    preset: Preset,
    stages: Stages,
    seed: int = 0,
    device: str | torch.device = "cpu",
    kinds: Sequence[str] = COMPARED,
) -> VariantResult:
    """Every stage of one variant (see the module docstring), cached in ``stages``."""
    task, device = get_task(variant), torch.device(device)
    agent = task.agent_name(preset)
    data_path, data_key = stages.run(
        f"{variant}/data.npz",
        {
            "stage": "collect",
            "variant": variant,
            "episodes": preset.n_episodes,
            "horizon": preset.collect_horizon,
            "seed": seed,
        },
        lambda path: save_trajectories(
            collect(task.make_env(), preset.n_episodes, preset.collect_horizon, seed, variant),
            path,
        ),
    )

    def training(name: str, kind: str, model_seed: int, config: Any) -> tuple[Path, str]:
        key = {
            "stage": "train",
            "data": data_key,
            "kind": kind,
            "model": asdict(config),
            "train": asdict(preset.train),
            "seed": model_seed,
            "device": device.type,  # another device trains other weights
        }

        def make(path: Path) -> None:
            data = load_trajectories(data_path, env_id=task.env_id)
            model = make_model(kind, data, config, seed=model_seed)
            # a killed training resumes only if it trained exactly this stage
            state = path.with_name(f"{path.name}.{_digest(key)}.train-state")
            for stale in path.parent.glob(f"{path.name}.*.train-state"):
                if stale != state:
                    stale.unlink()
            train(
                model,
                data,
                preset.train,
                seed=model_seed,
                device=device,
                state_path=state,
                resume=state.exists(),
            )
            model.save(path)
            state.unlink(missing_ok=True)

        return stages.run(f"{variant}/{name}.pt", key, make)

    model_paths = {kind: training(kind, kind, seed, preset.model_config(kind)) for kind in kinds}
    planner, planner_key = None, None
    if agent in PLANNING_AGENTS:
        # the agent's own planning RNN: the same data, another seed (paper section III-B)
        path, planner_key = training("planner", "rnn", seed + 1, preset.planner)
        planner = load_model(path, device=device, env_id=task.env_id)
    options = task.agent_config(agent, preset.mpc) if agent in PLANNING_AGENTS else None
    policy = task.build_agent(preset, planner, agent)
    truth_path, truth_key = stages.run(
        f"{variant}/truth.npz",
        {
            "stage": "truth",
            "variant": variant,
            "agent": agent,
            "planner": planner_key,
            "mpc": asdict(options) if options else None,
            "instances": preset.n_instances,
            "real": preset.n_real,
            "seed": seed,
            "device": device.type,
        },
        lambda path: _save_truth(
            ground_truth(
                task, policy, preset.n_instances, preset.n_real, seed, device, progress=True
            ),
            path,
        ),
    )
    ev = _load_truth(truth_path)
    models = {}
    for kind, (path, model_key) in model_paths.items():
        model = models[kind] = load_model(path, device=device, env_id=task.env_id)

        def make(out: Path, model=model) -> None:
            fc = forecast(
                model,
                policy,
                ev.s0,
                task.horizon,
                preset.n_samples,
                seed,
                device=device,
                params=ev.params,
                progress=True,
            )
            f = probability(fc, task.success)
            atomic_write(out, lambda tmp: np.save(tmp, f, allow_pickle=False))

        score_path, _ = stages.run(
            f"{variant}/forecast-{kind}.npy",
            {
                "stage": "forecast",
                "truth": truth_key,
                "model": model_key,
                "samples": preset.n_samples,
                "seed": seed,
                "device": device.type,
            },
            make,
        )
        f = np.load(score_path, allow_pickle=False)
        score_probabilities(
            ev, f, kind, preset.n_samples, stages.seconds[f"{variant}/forecast-{kind}.npy"], seed
        )
    ev.seconds = {
        k.split("/", 1)[1]: v for k, v in stages.seconds.items() if k.startswith(variant + "/")
    }
    result = VariantResult(ev)
    if len(task.outcomes) > 1:  # the Pusher's four outcomes: Figure 5 for one instance
        from competency.report import outcome_histograms

        which = int(np.argmin(np.abs(ev.true_p - 0.5)))
        instance = int(ev.instance_seeds[which])

        def histogram(path: Path) -> None:
            real, fcs = outcome_samples(
                task, policy, models, instance, preset.n_real, preset.n_samples, seed, device
            )
            title = (
                f"{variant}, instance {instance}: {preset.n_real} real runs, "
                f"{preset.n_samples} forecasts per model"
            )
            outcome_histograms(task.outcomes, real, fcs, path, title, task.horizon * task.dt)

        result.histogram, _ = stages.run(
            f"{variant}/outcomes.png",
            {
                "stage": "histogram",
                "truth": truth_key,
                "models": [k for _, k in model_paths.values()],
                "instance": instance,
                "samples": preset.n_samples,
                "real": preset.n_real,
                "seed": seed,
                "device": device.type,
            },
            histogram,
        )
    return result


def reproduce(
    preset: Preset,
    out: str | Path,
    seed: int = 0,
    device: str | torch.device = "cpu",
    variants: Sequence[str] = VARIANTS,
    command: str = "",
    log: Callable[[str], None] = print,
) -> Path:
    """Run (or resume) every stage of every variant under ``out`` and write the report;
    returns the Markdown summary's path."""
    from competency.report.paper import write_paper_report

    for v in variants:
        if v not in VARIANTS:
            raise unknown("variant", v, VARIANTS)
    if not variants:
        raise InputError("reproduce needs at least one variant")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} is a file, not a folder")
    device = torch.device(device)
    stages = Stages(out, log)
    t0 = time.perf_counter()
    results = {}
    for i, v in enumerate(variants):
        log(f"[{i + 1}/{len(variants)}] {v}")
        results[v] = run_variant(v, preset, stages, seed, device)
    wall = time.perf_counter() - t0
    return write_paper_report(results, out, preset, seed, device, command, wall, stages)
