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

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch

from competency import native
from competency import seeds as streams
from competency.calibration import Calibration, calibrated_text
from competency.data import AGENT_NOISE, collect, load_trajectories, save_trajectories
from competency.dispersion import fit_dispersion
from competency.errors import FileFormatError, unknown
from competency.evaluate import Evaluation, ground_truth, outcome_samples, score_probabilities
from competency.forecast import forecast
from competency.metrics import nearest_half, oracle_brier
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
from competency.store import (
    RunManifest,
    StoredRun,
    load_outcomes,
    load_truth,
    outcomes_name,
    save_array,
    save_outcomes,
    save_truth,
    stored_run,
    write_manifest,
)
from competency.store import forecast_name as forecast_name
from competency.store import truth_name as truth_name
from competency.tasks import PLANNING_AGENTS, Task, get_task
from competency.trust import warning_for
from competency.types import Params

__all__ = [  # the store's names as they were importable from here (`competency.store`)
    "Chunked",
    "Given",
    "InstanceStatements",
    "OutcomeSamples",
    "Setup",
    "StoredRun",
    "VariantResult",
    "chunked_stages",
    "forecast_chunk",
    "forecast_name",
    "instance_chunks",
    "instance_statements",
    "load_truth",
    "outcome_stage",
    "prepare",
    "run_variant",
    "save_truth",
    "stored_run",
    "stored_statements",
    "truth_name",
]


@dataclass(frozen=True)
class Given:
    """What a user brings to an experiment instead of the defaults."""

    agent: str | None = None
    """The task's agent to assess (default: `Task.agent_name`)."""
    checkpoints: Sequence[Path] | None = None
    """Trained world models to score instead of training the kinds asked for."""
    planner: Path | None = None
    """A trained planning model for a planning agent, instead of training one."""
    data: str = "auto"
    """What the world models train on: ``"random"`` actions (the paper's data),
    ``"agent"`` episodes (the agent in the loop with `AGENT_NOISE`), or ``"auto"``: the
    agent's where random-action episodes end early (`ends_early`), else random."""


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
    planner_file: Path | None = None
    """The planning model's file: the store's, or the one the user gave."""
    data: str = ""
    """What the trained world models were trained on, in words ("" where none was trained)."""
    data_file: str | None = None
    """Its file in the task's folder, ``data.npz`` or ``agent-data.npz`` (None: none)."""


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


DATA = ("auto", "random", "agent")
"""`Given.data`'s choices."""
EARLY = 0.9
"""Random-action episodes end early where they last on average less than this share of
the agent's (with its exploration noise): the world models then train on the agent's
episodes, which cover the long stretches a random robot never reaches. On the suite's
rows the share is 0.10-0.80 where the robot falls (InvertedPendulum, InvertedDoublePendulum,
Hopper, Walker2d, at 20 and 80 steps) and exactly 1 elsewhere (Pendulum, MountainCar, and
Reacher, whose episodes a time limit cuts alike); there the agent's data took the RVAE's
Brier against the re-runs from 0.58, 0.17, 0.22 and 0.34 to 0.12, 0.13, 0.15 and 0.24-0.27
(docs/results/models.md, robots that fall). The paper's variants never end early: no agent
episodes are collected and their data, keys and results are as before."""


def may_end_early(random: np.ndarray, horizon: int) -> bool:
    """Whether any random-action episode of lengths ``random [E]`` ended before ``horizon``:
    only then are the agent's episodes collected to compare (`ends_early`)."""
    return bool(np.any(random < horizon))


def ends_early(random: np.ndarray, agent: np.ndarray, horizon: int) -> bool:
    """Whether random-action episodes of lengths ``random [E]`` (of ``horizon`` steps) end
    early beside the agent's ``agent [E']`` (`EARLY`), each agent episode counted up to
    ``horizon`` steps (the agent's run to the task's: `_collection`)."""
    return float(np.mean(random)) < EARLY * float(np.mean(np.minimum(agent, horizon)))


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
    if given.data not in DATA:
        raise unknown("training data", given.data, DATA)
    made: list[tuple[Path, str]] = []

    def data() -> tuple[Path, str]:  # random actions, collected once, on first need
        if not made:
            made.extend(stages.run_all([_collection(task, preset, seed)]))
        return made[0]

    def training(
        name: str,
        kind: str,
        model_seed: int,
        config: Any,
        settings: TrainConfig,
        on: tuple[Path, str],
        collector: Policy | None = None,
        fit_noise: bool = True,
        window: int | None = None,
    ) -> Job:
        data_path, data_key = on
        key = {
            "stage": "train",
            "data": data_key,
            "kind": kind,
            "model": describe(config),
            "train": describe(settings),
            "seed": model_seed,
            "device": device.type,  # another device trains other weights
        }
        if window is not None:  # the key of random-action data's models is as before
            key["window"] = window
        make = partial(
            _train,
            env_id=task.env_id,
            data_path=data_path,
            kind=kind,
            config=config,
            settings=settings,
            seed=model_seed,
            device=device,
            key=digest(key),
            collector=collector,
            fit_noise=fit_noise,
            window=window,
        )
        return f"{task.name}/{name}.pt", key, make

    def kind_jobs(
        on: tuple[Path, str],
        collector: Policy | None = None,
        fit_noise: bool = True,
        window: int | None = None,
    ) -> dict[str, Job]:
        return {
            kind: training(
                name=kind,
                kind=kind,
                model_seed=seed,
                config=preset.model_config(kind),
                settings=preset.train,
                on=on,
                collector=collector,
                fit_noise=fit_noise,
                window=window,
            )
            for kind in kinds
        }

    # the planner trains on random actions; the world models too, unless the env ends
    # random episodes early and they train on the agent's, which need the agent (and so
    # its planner) first
    random_lengths = None
    if checkpoints is None and given.data == "auto":
        random_lengths = load_trajectories(data()[0], env_id=task.env_id).lengths
    agent_data = given.data == "agent" or (
        random_lengths is not None and may_end_early(random_lengths, preset.collect_horizon)
    )
    jobs: dict[str, Job] = {}  # by artefact: <kind>.pt, planner.pt
    if checkpoints is None and not agent_data:
        jobs |= kind_jobs(data())
    if plans and planner is None:
        jobs["planner"] = training(
            name="planner",
            kind="rnn",
            model_seed=streams.planner_seed(seed),
            config=preset.planner,
            settings=preset.planner_settings,
            on=data(),
        )
    trained = dict(zip(jobs, stages.run_all(list(jobs.values())), strict=True))
    plan, plan_key, plan_file = None, None, None
    if plans:
        plan_file, plan_key = (
            (Path(planner), file_digest(planner)) if planner is not None else trained["planner"]
        )
        plan = load_model(plan_file, device=device, env_id=task.env_id)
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
    said, data_file = "", None
    if checkpoints is None:
        said, data_file = "random actions", "data.npz"
        if agent_data:
            # a planning agent's episodes stay at the collection horizon: its models are not
            # fitted (below), and planning every step of the task's would cost more for nothing
            collection = _collection(task, preset, seed, policy=policy, key=key, whole=not plans)
            (found,) = stages.run_all([collection])
            episodes = load_trajectories(found[0], env_id=task.env_id)
            lengths = episodes.lengths
            if random_lengths is None or ends_early(
                random_lengths, lengths, preset.collect_horizon
            ):
                on, data_file = found, "agent-data.npz"
                said = f"the agent {agent}'s episodes with exploration noise {AGENT_NOISE:g}"
                if random_lengths is not None:
                    said += (
                        f" (random-action episodes lasted {np.mean(random_lengths):.1f} of "
                        f"{preset.collect_horizon} steps on average, the agent's "
                        f"{np.mean(lengths):.1f} of {episodes.horizon})"
                    )
            else:  # the agent's episodes last no longer than random ones
                on = data()
            # a planning agent's forecasts of the data's episodes would cost the fit 36 times
            # what collecting them did: its models keep their noise as trained
            by_agent = data_file == "agent-data.npz"
            more = kind_jobs(
                on,
                policy if by_agent else None,
                fit_noise=not (by_agent and plans),
                # a planning agent's episodes are that long already (`_collection`)
                window=preset.collect_horizon if by_agent else None,
            )
            trained |= dict(zip(more, stages.run_all(list(more.values())), strict=True))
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
    return Setup(
        task=task, agent=agent, policy=policy, models=models, model_keys=model_keys, key=key,
        preset=preset, seed=seed, device=device, planner=plan, checkpoints=files,
        planner_file=plan_file, data=said, data_file=data_file,
    )  # fmt: skip


def _collection(
    task: Task,
    preset: Preset,
    seed: int,
    policy: Policy | None = None,
    key: str | None = None,
    whole: bool = False,
) -> Job:
    """The stage of the task's random-action data (``data.npz``), or with ``policy`` of the
    agent's episodes with `AGENT_NOISE` (``agent-data.npz``; ``key``: the agent's,
    `Setup.key`), at the preset's sizes; ``whole``: the agent's to the task's horizon.

    The agent's episodes run to the task's horizon, not the collection horizon of the
    random-action data, so that the noise fit (`competency.dispersion`) compares the data's
    survival with the forecasts' over every step a forecast makes; the models train on each
    episode's first collection-horizon steps (`_train`'s ``window``), so their training data
    are what a collection of the preset's horizon would have given. Measured on the suite's
    falling rows (docs/results/models.md, the agent's episodes to the task's horizon):
    fitted over 60 steps instead of 40, Hopper with a hidden noise kept 0.7 instead of 0.8-0.9;
    trained on the whole 80-step episodes, every model of Walker2d forecast falls too often
    (the MLP's Brier against the re-runs 0.1867 -> 0.2988, its mean forecast 0.44 against the
    re-runs' 0.70). A planning agent's stay at the collection horizon (``whole`` False): its
    models are not fitted, and planning every step of the task would cost more for nothing."""
    horizon = task.horizon if policy is not None and whole else preset.collect_horizon
    config = {
        "stage": "collect",
        **_env(task),
        "episodes": preset.n_episodes,
        "horizon": horizon,
        "seed": seed,
    }
    if policy is not None:
        config |= {"agent": key, "noise": AGENT_NOISE}
    write = partial(
        _collect,
        # the factory, not an env: a pickled Gymnasium env (a Ray task's) loses its spec and
        # with it its id, and MuJoCo envs their reset_noise_scale
        env=task.make_env,
        n=preset.n_episodes,
        horizon=horizon,
        seed=seed,
        name=task.name,
        policy=policy,
        noise=0.0 if policy is None else AGENT_NOISE,
    )
    return f"{task.name}/{'data' if policy is None else 'agent-data'}.npz", config, write


def _collect(
    path: Path,
    *,
    env: Any,
    n: int,
    horizon: int,
    seed: int,
    name: str,
    policy: Policy | None = None,
    noise: float = 0.0,
) -> None:
    data = collect(
        env, n_episodes=n, horizon=horizon, seed=seed, variant=name, policy=policy, noise=noise
    )
    save_trajectories(data, path)


def _train(
    path: Path,
    *,
    env_id: str,
    data_path: Path,
    kind: str,
    config: Any,
    settings: TrainConfig,
    seed: int,
    device: torch.device,
    key: str,
    collector: Policy | None = None,
    fit_noise: bool = True,
    window: int | None = None,
) -> None:
    """Train one model of a training stage (``key``: its key's digest) on the data's
    episodes, or on their first ``window`` steps (the agent's: `_collection`), fit its noise
    where the whole episodes end (`fit_dispersion`, under the agent that collected them,
    ``collector``, or random actions; not without ``fit_noise``), and save it."""
    episodes = load_trajectories(data_path, env_id=env_id)
    trajectories = episodes if window is None else episodes.head(window)
    model = make_model(kind, trajectories, config, seed=seed)
    # a killed training resumes only if it trained exactly this stage
    state = path.with_name(f"{path.name}.{key}.train-state")
    for stale in path.parent.glob(f"{path.name}.*.train-state"):
        if stale != state:
            stale.unlink(missing_ok=True)  # a run beside this one may have removed it
    run = partial(
        train, model, trajectories, config=settings, seed=seed, device=device, progress=True
    )
    try:
        run(state_path=state, resume=state.exists())
    except FileFormatError:  # a damaged state, or one a run beside this one finished and removed
        run(state_path=state, resume=False)
    if fit_noise:
        fit_dispersion(model, episodes, collector, seed=seed, progress=True)
    model.save(path)
    state.unlink(missing_ok=True)


def instance_chunks(n: int, size: int) -> list[tuple[int, int]]:
    """``[start, stop)`` of each chunk of ``size`` of ``n`` instances (the last shorter)."""
    return [(i, min(n, i + size)) for i in range(0, n, max(1, size))]


def _truth_chunk(
    start: int,
    stop: int,
    path: Path,
    *,
    task: Task,
    policy: Policy,
    n_real: int,
    seed: int,
    device: torch.device,
    progress: bool,
) -> None:
    """The ground truth of instances ``[start, stop)`` (`ground_truth`), saved."""
    ev = ground_truth(
        task,
        policy,
        n_instances=stop - start,
        n_real=n_real,
        seed=seed,
        device=device,
        progress=progress,
        start=start,
    )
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


def forecast_chunk(
    path: Path,
    *,
    model: WorldModel,
    policy: Policy,
    task: Task,
    s0: np.ndarray,
    params: Params,
    n_samples: int,
    seed: int,
    device: torch.device,
    progress: bool = False,
) -> None:
    """Write to ``path`` each instance's forecast probability from ``n_samples``
    forecasts of ``s0 [B, S]`` with task parameters ``params`` (a forecast stage's chunk;
    an ensemble's ``[B, 1 + E]``: pooled, then each member's)."""
    fc = forecast(
        model,
        policy,
        s0,
        horizon=task.horizon,
        n_samples=n_samples,
        seed=seed,
        device=device,
        params=params,
        progress=progress,
    )
    f = probability(fc, task.success)
    if fc.members is not None:
        f = np.concatenate([f[:, None], uncertainty(fc, task.success).members], 1)
    save_array(f, path)


def _concatenate(parts: list[Path], path: Path) -> None:
    save_array(np.concatenate([np.load(p, allow_pickle=False) for p in parts]), path)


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
            for a, b in instance_chunks(n, size)
        ]
    done = iter(stages.run_all([job for art in artefacts for job in jobs[art.name]]))
    out = []
    for art in artefacts:
        parts = [next(done) for _ in jobs[art.name]]
        config = {"stage": "merge", "of": art.config.get("stage"), "chunks": [k for _, k in parts]}
        out.append(stages.run(art.name, config, partial(art.merge, [p for p, _ in parts])))
        stages.seconds[art.name] += sum(stages.seconds[name] for name, _, _ in jobs[art.name])
    return out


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

    def make(path: Path) -> None:
        real, fcs = outcome_samples(
            task,
            setup.policy,
            setup.models,
            instance_seed=instance,
            n_real=n_real,
            n_samples=n_samples,
            seed=seed,
            device=device,
        )
        save_outcomes(real, fcs, path)

    name = f"{task.name}/{outcomes_name(instance, n_real, n_samples)}"
    [(path, _)] = stages.run_all([(name, config, make)])
    real, fcs = load_outcomes(path, [o.name for o in task.outcomes], list(setup.models))
    return OutcomeSamples(instance, real, fcs)


def run_variant(setup: Setup, stages: Stages, outcomes: bool | None = None) -> VariantResult:
    """The ground truth of a prepared experiment (`prepare`), every model's forecasts and
    scores, and Figure 5's samples for the instance whose true probability is nearest a half
    (``outcomes``; default: where the task has several outcomes), each a stage in
    ``stages`` (the store `prepare` used); then the run's manifest (`RunManifest`) in the
    variant's folder."""
    preset, seed, device = setup.preset, setup.seed, setup.device
    task = setup.task
    progress = stages.backend is None  # a worker's bars would go nowhere
    policy = setup.policy  # what a chunk's task takes along: not every model of the setup
    truth = Chunked(
        name=f"{task.name}/{truth_name(preset.n_real)}",
        config={
            "stage": "truth",
            "run": setup.key,
            "success": describe(task.success),
            "real": preset.n_real,
            "seed": seed,
            "device": device.type,
        },
        make_chunk=partial(
            _truth_chunk,
            task=task,
            policy=policy,
            n_real=preset.n_real,
            seed=seed,
            device=device,
            progress=progress,
        ),
        merge=_merge_truth,
    )
    [(truth_path, truth_key)] = chunked_stages(
        stages, [truth], n=preset.n_instances, size=preset.chunk
    )
    ev = load_truth(truth_path)
    s0, params, first = ev.s0, ev.params, ev.instance_seeds

    def chunk_of(model: WorldModel, a: int, b: int, path: Path) -> None:
        forecast_chunk(
            path,
            model=model,
            policy=policy,
            task=task,
            s0=s0[a:b],
            params={k: v[a:b] for k, v in params.items()},
            n_samples=preset.n_samples,
            seed=streams.chunk_seed(seed, int(first[a])),
            device=device,
            progress=progress,
        )

    files = {name: forecast_name(name, preset.n_samples) for name in setup.models}
    names = {name: f"{task.name}/{file}" for name, file in files.items()}
    config = {"stage": "forecast", "truth": truth_key, "samples": preset.n_samples, "seed": seed}
    forecasts = [
        Chunked(
            name=names[name],
            config={**config, "model": setup.model_keys[name], "device": device.type},
            make_chunk=partial(chunk_of, model),
            merge=_concatenate,
        )
        for name, model in setup.models.items()
    ]
    done = chunked_stages(stages, forecasts, n=len(s0), size=preset.chunk)
    for (name, stage), (score_path, _) in zip(names.items(), done, strict=True):
        f = np.load(score_path, allow_pickle=False)
        f, members = (f, None) if f.ndim == 1 else (f[:, 0], f[:, 1:])
        score = score_probabilities(
            ev,
            f,
            name=name,
            n_samples=preset.n_samples,
            seconds=stages.seconds[stage],
            seed=seed,
            members=members,
        )
        ev = ev.with_score(score)
    prefix = task.name + "/"
    seconds = {
        k.removeprefix(prefix): v
        for k, v in stages.seconds.items()
        if k.startswith(prefix) and "/chunks/" not in k
    }
    ev = replace(ev, seconds=seconds)
    result = VariantResult(ev, setup)
    if outcomes if outcomes is not None else len(task.outcomes) > 1:
        instance = int(ev.instance_seeds[nearest_half(ev.true_p, 1)[0]])
        result.outcomes = outcome_stage(
            setup, stages, instance, n_real=preset.n_real, n_samples=preset.n_samples
        )
    write_manifest(_manifest(result, files, stages.root), stages.root / task.name)
    return result


def _manifest(result: VariantResult, forecasts: dict[str, str], setup_root: Path) -> RunManifest:
    """The manifest of a finished `run_variant` in the store ``setup_root`` whose forecasts
    are the files ``forecasts``."""
    setup, ev = result.setup, result.evaluation
    preset, folder = setup.preset, setup.task.name

    def where(name: str) -> str:  # a trained model's file in the store, or the file given
        given = setup.checkpoints.get(name)
        return f"{name}.pt" if given is None else str(Path(given).resolve())

    def file(path: Path | None) -> str | None:  # the store's by its name, else the path
        if path is None:
            return None
        inside = Path(path).resolve().parent == (setup_root / folder).resolve()
        return Path(path).name if inside else str(Path(path).resolve())

    return RunManifest(
        variant=folder,
        agent=setup.agent,
        preset=preset.name,
        seed=setup.seed,
        device=setup.device.type,
        n_instances=len(ev.outcomes),
        n_samples=preset.n_samples,
        n_real=preset.n_real,
        truth=truth_name(preset.n_real),
        forecasts=forecasts,
        models={name: where(name) for name in setup.models},
        planner=file(setup.planner_file),
        outcomes=None
        if result.outcomes is None
        else outcomes_name(result.outcomes.instance, preset.n_real, preset.n_samples),
        data=setup.data_file,
    )


class InstanceStatements(NamedTuple):
    """Each model's statement about one instance, beside what really happened."""

    index: int
    s0: np.ndarray
    params: Params
    models: dict[str, Statement]
    real: Statement
    succeeded: bool
    """Whether the instance's scored run succeeded."""
    seed: int = -1
    """The instance's reset seed."""


def _real_statement(ev: Evaluation, i: int, description: str) -> Statement:
    """What the R real re-runs of instance ``i`` did, as an observed frequency."""
    k = int(ev.true_successes[i])
    return statement(k, ev.n_real, description, runs="real runs", observed=True)


def _instance(
    ev: Evaluation, i: int, models: dict[str, Statement], description: str
) -> InstanceStatements:
    params = {k: v[i : i + 1] for k, v in ev.params.items()}
    real = _real_statement(ev, i, description)
    seed = int(ev.instance_seeds[i])
    return InstanceStatements(
        index=i, s0=ev.s0[i], params=params, models=models, real=real,
        succeeded=bool(ev.outcomes[i]), seed=seed,
    )  # fmt: skip


def stored_statements(ev: Evaluation, n: int, description: str) -> list[InstanceStatements]:
    """Each scored model's statement about the ``n`` instances whose true probability is
    nearest a half (`nearest_half`), from the probabilities of its scores (``round(f N)``
    of its N forecasts), next to the R real re-runs: no forecast is drawn again."""
    out = []
    for i in (int(i) for i in nearest_half(ev.true_p, n)):
        models = {
            k: statement(int(round(s.probabilities[i] * ev.n_samples)), ev.n_samples, description)
            for k, s in ev.scores.items()
        }
        out.append(_instance(ev, i, models=models, description=description))
    return out


def instance_statements(
    result: VariantResult,
    n: int,
    n_samples: int,
    seed: int = 0,
    standards: Sequence[Standard] = (),
    calibrations: dict[str, Calibration] | None = None,
) -> list[InstanceStatements]:
    """Statements of every model about the ``n`` instances whose true probability is
    nearest a half (`nearest_half`), each from its own ``n_samples`` forecasts drawn again,
    next to the R real re-runs; a statement whose forecasts leave the model's training
    data, or whose ensemble's members disagree, says so (`competency.trust`), a model with
    a calibration (name -> `Calibration`, `competency calibrate`) states its calibrated
    probability too, and each gives its self-confidence against each of ``standards``."""
    calibrations = calibrations or {}
    ev, setup = result.evaluation, result.setup
    task = setup.task
    out = []
    for i in (int(i) for i in nearest_half(ev.true_p, n)):
        params = {k: v[i : i + 1] for k, v in ev.params.items()}
        by_model = {}
        for name, model in setup.models.items():
            fc = forecast(
                model,
                setup.policy,
                ev.s0[i][None],
                horizon=task.horizon,
                n_samples=n_samples,
                seed=seed,
                device=model.device,
                params=params,
            )
            said = statements(fc, task.success)[0]
            warning = warning_for(model, fc, task.dt, criterion=task.success)
            notes = [warning] if warning else []
            if name in calibrations:
                notes.append(calibrated_text(calibrations[name], said.probability, bool(warning)))
            notes += [assessment_text(values(std.outcome, fc)[0], std) for std in standards]
            by_model[name] = replace(said, notes=tuple(notes))
        out.append(_instance(ev, i, models=by_model, description=task.success.description))
    return out
