"""One experiment behind every command: `prepare` the world models and the agent, then
`run_variant` draws the ground truth and scores every model on it
(``run_variant(prepare(task, preset, stages), stages)``).

Per task: collect random-action data; train the world models and, for a planning agent, its
planning RNN on the same data with its own seed (paper section III-B); draw the instances and
their ground truth with the agent in the loop; forecast every instance with every model;
and, for a task with several outcomes, every outcome of one instance from real runs and
from each model (paper Figure 5). Each is a stage of one `Stages` store: ``reproduce``
keeps it under ``--out``, ``evaluate``, ``demo``, ``histogram`` and ``assess`` in a
temporary folder (or ``--stages``). Given checkpoints stand in for their training stages.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch

from competency import native
from competency import seeds as streams
from competency._io import atomic_write, write_npz
from competency.calibration import Calibration, calibrated_text
from competency.data import collect, load_trajectories, save_trajectories
from competency.data.store import param_arrays, read_params
from competency.errors import FileFormatError
from competency.evaluate import Evaluation, ground_truth, outcome_samples, score_probabilities
from competency.forecast import forecast
from competency.metrics import oracle_brier
from competency.models import COMPARED, TrainConfig, WorldModel, load_model, make_model, train
from competency.outcomes import (
    Standard,
    Statement,
    assessment_text,
    probability,
    statement,
    statements,
    uncertainty,
    values,
)
from competency.policies import Policy
from competency.presets import Preset
from competency.stages import Job, Stages, describe, digest, file_digest
from competency.tasks import PLANNING_AGENTS, Task, get_task
from competency.trust import warning_for
from competency.types import Params


@dataclass(frozen=True)
class Given:
    """What a user brings to an experiment instead of the defaults."""

    agent: str | None = None
    """The task's agent to assess (default: `Task.agent_name`)."""
    checkpoints: Sequence[Path] | None = None
    """Trained world models to score instead of training the kinds asked for."""
    planner: Path | None = None
    """A trained planning model for a planning agent, instead of training one."""


@dataclass
class Setup:
    """What `prepare` made: the world models and the agent every later stage runs."""

    task: Task
    agent: str
    """The agent's name (`Task.agent_name`)."""
    policy: Policy
    models: dict[str, WorldModel]
    """Name -> world model to score (a kind, or ``kind:file`` for a second of one kind)."""
    model_keys: dict[str, str]
    """Name -> the key of the stage (or the hash of the checkpoint) that made it."""
    key: str
    """The key of the agent's runs: the env, the horizon, the agent, its resolved config,
    the planner's reward and the planning model's key."""
    preset: Preset
    """The sizes of every stage."""
    seed: int
    device: torch.device
    planner: WorldModel | None = None
    checkpoints: dict[str, Path] = field(default_factory=dict)
    """Name -> the file of each checkpoint the user gave (none where the run trained them)."""


class OutcomeSamples(NamedTuple):
    """Every outcome of one instance (paper Figure 5): from R real runs and N forecasts."""

    instance: int
    """The instance's reset seed."""
    real: dict[str, np.ndarray]
    """Outcome name -> ``[R]`` values."""
    forecasts: dict[str, dict[str, np.ndarray]]
    """Model name -> {outcome name -> ``[N]`` values}."""


@dataclass
class VariantResult:
    """What `run_variant` leaves: the scored evaluation, its setup and Figure 5's samples."""

    evaluation: Evaluation
    setup: Setup
    outcomes: OutcomeSamples | None = None


def _env(task: Task) -> dict[str, Any]:
    return {"env_id": task.env_id, "env_kwargs": describe(task.env_kwargs)}


def prepare(
    task: Task | str,
    preset: Preset,
    stages: Stages,
    seed: int = 0,
    device: str | torch.device = "cpu",
    kinds: Sequence[str] = COMPARED,
    given: Given = Given(),
) -> Setup:
    """The world models (trained, or the checkpoints ``given``) and the agent of ``task``
    (`Task.build_agent`; a planning agent's RNN trained unless ``given``)."""
    task = get_task(task) if isinstance(task, str) else task
    device = torch.device(device)
    agent = task.agent_name(preset, given.agent)
    checkpoints, planner = given.checkpoints, given.planner
    plans = agent in PLANNING_AGENTS
    made: list[tuple[Path, str]] = []

    def data() -> tuple[Path, str]:  # collected once, on first need
        if not made:
            config = {
                "stage": "collect",
                **_env(task),
                "episodes": preset.n_episodes,
                "horizon": preset.collect_horizon,
                "seed": seed,
            }
            env, n, T = task.make_env(), preset.n_episodes, preset.collect_horizon
            write = partial(_collect, env, n, T, seed, task.name)
            made.extend(stages.run_all([(f"{task.name}/data.npz", config, write)]))
        return made[0]

    def training(name: str, kind: str, model_seed: int, config: Any, settings: TrainConfig) -> Job:
        data_path, data_key = data()
        key = {
            "stage": "train",
            "data": data_key,
            "kind": kind,
            "model": describe(config),
            "train": describe(settings),
            "seed": model_seed,
            "device": device.type,  # another device trains other weights
        }
        make = partial(
            _train,
            task.env_id,
            data_path,
            kind,
            config,
            settings,
            model_seed,
            device,
            digest(key),
        )
        return f"{task.name}/{name}.pt", key, make

    jobs: dict[str, Job] = {}  # by artefact: <kind>.pt, planner.pt
    if checkpoints is None:
        for kind in kinds:
            jobs[kind] = training(kind, kind, seed, preset.model_config(kind), preset.train)
    if plans and planner is None:
        jobs["planner"] = training(
            "planner", "rnn", streams.planner_seed(seed), preset.planner, preset.planner_settings
        )
    trained = dict(zip(jobs, stages.run_all(list(jobs.values())), strict=True))
    models, model_keys, files = {}, {}, {}
    if checkpoints is None:
        for kind in kinds:
            path, model_keys[kind] = trained[kind]
            models[kind] = load_model(path, device=device, env_id=task.env_id)
    else:
        for path in checkpoints:
            m = load_model(path, device=device, env_id=task.env_id)
            kind = m.name  # an ensemble's: "rvae-x5"
            name = kind if kind not in models else f"{kind}:{Path(path).name}"
            models[name], model_keys[name], files[name] = m, file_digest(path), Path(path)
    plan, plan_key = None, None
    if plans and planner is not None:
        plan, plan_key = (
            load_model(planner, device=device, env_id=task.env_id),
            file_digest(planner),
        )
    elif plans:
        path, plan_key = trained["planner"]
        plan = load_model(path, device=device, env_id=task.env_id)
    policy = task.build_agent(preset, plan, agent)
    key = digest(
        {
            **_env(task),
            "horizon": task.horizon,
            "agent": agent,
            "factory": describe(task.agents[agent]),
            "config": describe(task.agent_config(agent, preset.mpc) if plans else None),
            "reward": describe(task.reward) if plans else None,
            "planner": plan_key,
            # the native planner kernel and torch's ops differ in float rounding
            "planner_kernel": native.kernel_name() if plans and device.type == "cpu" else None,
        }
    )
    return Setup(
        task=task, agent=agent, policy=policy, models=models, model_keys=model_keys, key=key,
        preset=preset, seed=seed, device=device, planner=plan, checkpoints=files,
    )  # fmt: skip


def _collect(env: Any, n: int, horizon: int, seed: int, name: str, path: Path) -> None:
    save_trajectories(collect(env, n, horizon, seed, name), path)


def _train(
    env_id: str,
    data_path: Path,
    kind: str,
    config: Any,
    settings: TrainConfig,
    seed: int,
    device: torch.device,
    key: str,
    path: Path,
) -> None:
    """Train one model of a training stage (``key``: its key's digest) and save it."""
    trajectories = load_trajectories(data_path, env_id=env_id)
    model = make_model(kind, trajectories, config, seed=seed)
    # a killed training resumes only if it trained exactly this stage
    state = path.with_name(f"{path.name}.{key}.train-state")
    for stale in path.parent.glob(f"{path.name}.*.train-state"):
        if stale != state:
            stale.unlink(missing_ok=True)  # a run beside this one may have removed it
    run = partial(train, model, trajectories, settings, seed=seed, device=device, progress=True)
    try:
        run(state_path=state, resume=state.exists())
    except FileFormatError:  # a damaged state, or one a run beside this one finished and removed
        run(state_path=state, resume=False)
    model.save(path)
    state.unlink(missing_ok=True)


def _chunks(n: int, size: int) -> list[tuple[int, int]]:
    """``[start, stop)`` of each chunk of ``size`` of ``n`` instances (the last shorter)."""
    return [(i, min(n, i + size)) for i in range(0, n, max(1, size))]


def _truth_chunk(
    task: Task,
    policy: Policy,
    start: int,
    stop: int,
    n_real: int,
    seed: int,
    device: torch.device,
    progress: bool,
    path: Path,
) -> None:
    ev = ground_truth(task, policy, stop - start, n_real, seed, device, progress, start)
    save_truth(ev, path)


def _merge_truth(parts: list[Path], path: Path) -> None:
    """One ground truth of the chunks' (in order), its oracle over all of them."""
    evs = [load_truth(p) for p in parts]
    first = evs[0]
    k = np.concatenate([e.true_successes for e in evs])
    params = {name: np.concatenate([e.params[name] for e in evs]) for name in first.params}
    ev = replace(
        first,
        instance_seeds=np.concatenate([e.instance_seeds for e in evs]),
        s0=np.concatenate([e.s0 for e in evs]),
        outcomes=np.concatenate([e.outcomes for e in evs]),
        true_successes=k,
        oracle=oracle_brier(k, first.n_real),
        params=params,
    )
    save_truth(ev, path)


def _forecast_chunk(
    model: WorldModel,
    policy: Policy,
    task: Task,
    s0: np.ndarray,
    params: Params,
    n_samples: int,
    seed: int,
    device: torch.device,
    progress: bool,
    path: Path,
) -> None:
    """Each instance's forecast probability (an ensemble's ``[B, 1 + E]``: pooled, then
    each member's)."""
    fc = forecast(
        model,
        policy,
        s0,
        task.horizon,
        n_samples,
        seed,
        device=device,
        params=params,
        progress=progress,
    )
    f = probability(fc, task.success)
    if fc.members is not None:
        f = np.concatenate([f[:, None], uncertainty(fc, task.success).members], 1)
    _save_array(f, path)


def _concatenate(parts: list[Path], path: Path) -> None:
    _save_array(np.concatenate([np.load(p, allow_pickle=False) for p in parts]), path)


def _save_array(f: np.ndarray, path: Path) -> None:
    atomic_write(path, lambda tmp: np.save(tmp, f, allow_pickle=False))


class Chunked(NamedTuple):
    """An artefact made of chunks of instances (`chunked_stages`)."""

    name: str
    config: dict[str, Any]
    make_chunk: Callable[[int, int, Path], None]
    """Writes the chunk ``[start, stop)`` to a path."""
    merge: Callable[[list[Path], Path], None]
    """Writes the artefact from its chunks' paths, in order."""


def chunked_stages(
    stages: Stages, artefacts: list[Chunked], n: int, size: int
) -> list[tuple[Path, str]]:
    """Each artefact made of chunks of ``size`` of ``n`` instances: every chunk a stage of
    its own under ``<variant>/chunks/`` (all of them run by the backend side by side),
    then merged into the artefact, whose seconds are its chunks' and its own."""
    jobs: dict[str, list[Job]] = {}
    for art in artefacts:
        folder, file = art.name.rsplit("/", 1)
        stem, suffix = file.rsplit(".", 1)
        jobs[art.name] = [
            (
                f"{folder}/chunks/{stem}-{a:06d}-{b:06d}.{suffix}",
                {**art.config, "instances": [a, b]},
                partial(art.make_chunk, a, b),
            )
            for a, b in _chunks(n, size)
        ]
    done = iter(stages.run_all([job for art in artefacts for job in jobs[art.name]]))
    out = []
    for art in artefacts:
        parts = [next(done) for _ in jobs[art.name]]
        config = {"stage": "merge", "of": art.config.get("stage"), "chunks": [k for _, k in parts]}
        out.append(stages.run(art.name, config, partial(art.merge, [p for p, _ in parts])))
        stages.seconds[art.name] += sum(stages.seconds[name] for name, _, _ in jobs[art.name])
    return out


def save_truth(ev: Evaluation, path: Path) -> None:
    """Write the ground truth of ``ev`` (`truth_name`) atomically; `load_truth` reads it."""
    meta = {"task": ev.task, "agent": ev.agent, "n_real": ev.n_real, "oracle": ev.oracle}
    arrays = {
        "instance_seeds": ev.instance_seeds,
        "s0": ev.s0,
        "outcomes": ev.outcomes,
        "true_successes": ev.true_successes,
        "meta": np.array(json.dumps(meta)),
        **param_arrays(ev.params),
    }
    atomic_write(path, lambda tmp: _savez(tmp, arrays))


def load_truth(path: Path) -> Evaluation:
    """The ground truth a truth stage wrote (`truth_name`), without scores."""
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


def _file_name(name: str) -> str:
    return name.replace(":", "_").replace("/", "_")


def truth_name(n_real: int) -> str:
    """The file of a variant's ground truth from ``n_real`` re-runs (``truth-r20.npz``):
    the sizes are in the names, so that runs at other sizes keep their artefacts beside
    these in one store instead of replacing them."""
    return f"truth-r{n_real}.npz"


def forecast_name(model: str, n_samples: int) -> str:
    """The file of model ``model``'s probabilities from ``n_samples`` forecasts per instance
    (``forecast-rvae-n20.npy``; `truth_name` says why the size is in it)."""
    return f"forecast-{_file_name(model)}-n{n_samples}.npy"


class StoredRun(NamedTuple):
    """Where one variant's run in a store (``reproduce --out``) keeps its ground truth and
    its models' probabilities, at the sizes of the run that last wrote its report."""

    truth: Path
    forecasts: dict[str, Path]
    """By model, those of the run's models whose forecasts are in place."""
    n_samples: int
    """Forecasts per instance (N) behind ``forecasts``."""


def stored_run(folder: Path) -> StoredRun:
    """The artefacts of the run whose ``results.json`` is in ``folder`` (a variant's folder
    of a ``reproduce`` store): its sizes pick the files (`truth_name`, `forecast_name`)."""
    try:
        meta = json.loads((folder / "results.json").read_text())
        n_real, n_samples, models = int(meta["n_real"]), int(meta["n_samples"]), meta["models"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise FileFormatError(f"{folder} holds no results.json of reproduce ({e})") from None
    fcs = {m: folder / forecast_name(m, n_samples) for m in models}
    there = {m: p for m, p in fcs.items() if p.exists()}
    return StoredRun(folder / truth_name(n_real), there, n_samples)


def outcome_stage(
    setup: Setup, stages: Stages, instance: int, n_real: int, n_samples: int
) -> OutcomeSamples:
    """Every outcome of instance ``instance`` from ``n_real`` real runs and ``n_samples``
    forecasts of each model (`competency.evaluate.outcome_samples`), as a stage."""
    task, seed, device = setup.task, setup.seed, setup.device
    config = {
        "stage": "outcomes",
        "run": setup.key,
        "outcomes": describe(task.outcomes),
        "models": setup.model_keys,
        "instance": instance,
        "real": n_real,
        "samples": n_samples,
        "seed": seed,
        "device": device.type,
    }
    names = {name: f"m{i}" for i, name in enumerate(setup.models)}

    def make(path: Path) -> None:
        real, fcs = outcome_samples(
            task, setup.policy, setup.models, instance, n_real, n_samples, seed, device
        )
        arrays = {f"real/{k}": v for k, v in real.items()}
        for name, drawn in fcs.items():
            arrays.update({f"{names[name]}/{k}": v for k, v in drawn.items()})
        atomic_write(path, lambda tmp: _savez(tmp, arrays))

    name = f"{task.name}/outcomes-{instance}-r{n_real}-n{n_samples}.npz"
    [(path, _)] = stages.run_all([(name, config, make)])
    with np.load(path, allow_pickle=False) as z:
        real = {o.name: z[f"real/{o.name}"] for o in task.outcomes}
        fcs = {n: {o.name: z[f"{m}/{o.name}"] for o in task.outcomes} for n, m in names.items()}
    return OutcomeSamples(instance, real, fcs)


def _savez(tmp: Path, arrays: dict[str, np.ndarray]) -> None:
    write_npz(tmp, arrays)  # the same arrays, the same bytes (the stage's hash)


def run_variant(setup: Setup, stages: Stages, outcomes: bool | None = None) -> VariantResult:
    """The ground truth of a prepared experiment (`prepare`), every model's forecasts and
    scores, and Figure 5's samples for the instance whose true probability is nearest a half
    (``outcomes``; default: where the task has several outcomes), each a stage in
    ``stages`` (the store `prepare` used)."""
    preset, seed, device = setup.preset, setup.seed, setup.device
    task = setup.task
    progress = stages.backend is None  # a worker's bars would go nowhere
    policy = setup.policy  # what a chunk's task takes along: not every model of the setup
    truth = Chunked(
        f"{task.name}/{truth_name(preset.n_real)}",
        {
            "stage": "truth",
            "run": setup.key,
            "success": describe(task.success),
            "real": preset.n_real,
            "seed": seed,
            "device": device.type,
        },
        lambda a, b, path: _truth_chunk(
            task, policy, a, b, preset.n_real, seed, device, progress, path
        ),
        _merge_truth,
    )
    [(truth_path, truth_key)] = chunked_stages(stages, [truth], preset.n_instances, preset.chunk)
    ev = load_truth(truth_path)
    s0, params, first = ev.s0, ev.params, ev.instance_seeds

    def chunk_of(model: WorldModel, a: int, b: int, path: Path) -> None:
        rows = {k: v[a:b] for k, v in params.items()}
        chunk = streams.chunk_seed(seed, int(first[a]))
        _forecast_chunk(
            model, policy, task, s0[a:b], rows, preset.n_samples, chunk, device, progress, path
        )

    names = {name: f"{task.name}/{forecast_name(name, preset.n_samples)}" for name in setup.models}
    config = {"stage": "forecast", "truth": truth_key, "samples": preset.n_samples, "seed": seed}
    forecasts = [
        Chunked(
            names[name],
            {**config, "model": setup.model_keys[name], "device": device.type},
            partial(chunk_of, model),
            _concatenate,
        )
        for name, model in setup.models.items()
    ]
    done = chunked_stages(stages, forecasts, len(s0), preset.chunk)
    for (name, stage), (score_path, _) in zip(names.items(), done, strict=True):
        f = np.load(score_path, allow_pickle=False)
        f, members = (f, None) if f.ndim == 1 else (f[:, 0], f[:, 1:])
        seconds = stages.seconds[stage]
        ev = ev.with_score(
            score_probabilities(ev, f, name, preset.n_samples, seconds, seed, members)
        )
    prefix = task.name + "/"
    seconds = {
        k.removeprefix(prefix): v
        for k, v in stages.seconds.items()
        if k.startswith(prefix) and "/chunks/" not in k
    }
    ev = replace(ev, seconds=seconds)
    result = VariantResult(ev, setup)
    if outcomes if outcomes is not None else len(task.outcomes) > 1:
        which = int(np.argmin(np.abs(ev.true_p - 0.5)))
        instance = int(ev.instance_seeds[which])
        result.outcomes = outcome_stage(setup, stages, instance, preset.n_real, preset.n_samples)
    return result


class InstanceStatements(NamedTuple):
    """Each model's statement about one instance, beside what really happened."""

    index: int
    s0: np.ndarray
    params: Params
    models: dict[str, Statement]
    real: Statement
    succeeded: bool
    """Whether the instance's scored run succeeded."""


def instance_statements(
    result: VariantResult,
    n: int,
    n_samples: int,
    seed: int = 0,
    standards: Sequence[Standard] = (),
    calibrations: dict[str, Calibration] | None = None,
) -> list[InstanceStatements]:
    """Statements of every model about the ``n`` instances whose true probability is
    nearest a half (the interesting ones), each from its own ``n_samples`` forecasts, next
    to the R real re-runs; a statement whose forecasts leave the model's training data, or
    whose ensemble's members disagree, says so (`competency.trust`), a model with a
    calibration (name -> `Calibration`, `competency calibrate`) states its calibrated
    probability too, and each gives its self-confidence against each of ``standards``."""
    calibrations = calibrations or {}
    ev, setup = result.evaluation, result.setup
    task = setup.task
    which = [int(i) for i in np.argsort(np.abs(ev.true_p - 0.5), kind="stable")[:n]]
    out = []
    for i in which:
        s0, params = ev.s0[i], {k: v[i : i + 1] for k, v in ev.params.items()}
        by_model = {}
        for name, model in setup.models.items():
            fc = forecast(
                model,
                setup.policy,
                s0[None],
                task.horizon,
                n_samples,
                seed,
                device=model.device,
                params=params,
            )
            said = statements(fc, task.success)[0]
            warning = warning_for(model, fc, task.dt, criterion=task.success)
            extra = [warning] if warning else []
            if name in calibrations:
                extra.append(calibrated_text(calibrations[name], said.probability, bool(warning)))
            extra += [assessment_text(values(std.outcome, fc)[0], std) for std in standards]
            by_model[name] = replace(said, text="; ".join([said.text, *extra]))
        k = int(ev.true_successes[i])
        real = statement(k, ev.n_real, task.success.description, runs="real runs")
        out.append(InstanceStatements(i, s0, params, by_model, real, bool(ev.outcomes[i])))
    return out
