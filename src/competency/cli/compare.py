"""``competency compare``: which agent to send. A thin wrapper over `competency.compare`."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from competency.cli import options as opt
from competency.errors import InputError

_say = opt.say
SHOWN = 5
"""Starts whose every agent is printed (the summary covers all of them)."""


def compare_cmd(
    model: Annotated[Path, typer.Argument(help="Checkpoint from `competency train`.")],
    agent: Annotated[
        list[str] | None, typer.Option("--agent", help="An agent of the task (repeatable).")
    ] = None,
    policy: Annotated[
        list[str] | None,
        typer.Option(
            "--policy",
            help="An agent of your own, module:attr: a Policy, an SB3 model, a function.",
        ),
    ] = None,
    state: Annotated[str | None, typer.Option(help="One starting state, comma separated.")] = None,
    param: Annotated[
        list[str] | None,
        typer.Option(help="With --state: a task parameter, e.g. --param target=0.1,-0.1."),
    ] = None,
    starts: Annotated[
        int, typer.Option(help="Else: this many starts of the task's instances.")
    ] = 20,
    variant: Annotated[str | None, typer.Option(help="Task (default: the model's).")] = None,
    task: opt.TaskRef = None,
    planner: opt.Planner = None,
    preset: opt.TaskPreset = None,
    samples: Annotated[int, typer.Option(help="Forecasts per start and agent (N).")] = 100,
    confidence: Annotated[float, typer.Option(help="Of every interval.")] = 0.95,
    seed: opt.Seed = 0,
    device: opt.Device = "cpu",
    stages: opt.StagesOpt = None,
) -> None:
    """Every agent's P(success) from the same starts with the same forecast seeds, the paired
    differences, and the agent to send: the highest lower confidence bound."""
    preset = opt.preset_for(preset, own_task=task is not None)
    opt.check(preset=preset, variant=variant if variant and not task else None, seed=seed)
    names, refs = list(agent or []), list(policy or [])
    if len(names) + len(refs) < 2:
        raise InputError("compare needs at least two agents: --agent NAME or --policy module:attr")
    if len(set(names)) < len(names) or len(set(refs)) < len(refs):
        raise InputError("an agent is given twice")
    if not 0 < confidence < 1:
        raise InputError(f"--confidence must lie in (0, 1), got {confidence}")
    if samples < 1 or starts < 1:
        raise InputError("--samples and --starts must be at least 1")
    from competency import inputs
    from competency.compare import compare
    from competency.experiment import Given, prepare
    from competency.models import load_model
    from competency.outcomes import state_text
    from competency.presets import get_preset
    from competency.seeds import instance_seeds
    from competency.stages import store

    inputs.seed_everything(seed)
    dev, p = inputs.device(device), get_preset(preset)
    m = load_model(model, device=dev)
    the_task = inputs.task_of(m, model, variant, task)
    for name in names:  # unknown names before any planner is trained
        the_task.agent_name(p, name)
    if state is not None:
        s0, params = inputs.start(the_task, m.state_dim, state, param, None)
        s0 = s0[None]
    elif param:
        raise InputError("--param goes with --state")
    else:
        s0, params = the_task.instances(instance_seeds(seed, starts))
    agents = {}
    with store(stages, _say) as cache:
        for name in names:
            setup = prepare(the_task, p, cache, seed=seed, device=dev,
                            given=Given(name, [], planner))  # fmt: skip
            agents[name] = setup.policy
    for ref in refs:
        name, found = inputs.policy(ref)
        if name in agents:
            raise InputError(f"--policy {ref}: an agent named {name!r} is already compared")
        agents[name] = found
    t0 = time.perf_counter()
    c = compare(m, the_task, agents, s0, samples, seed, params=params, confidence=confidence,
                device=str(dev))  # fmt: skip
    B = len(s0)
    _say(
        f"{m.name} forecasts of {the_task.name}, {samples} per start and agent, the same seeds "
        f"for every agent ({time.perf_counter() - t0:.1f} s):"
    )
    for b in range(min(B, SHOWN)):
        one = {k: v[b : b + 1] for k, v in params.items()}
        _say(f"from {state_text(s0[b], one)}:")
        for line in c.lines(b):
            _say(f"  {line}")
    if B > SHOWN:
        _say(f"... and {B - SHOWN} more starts")
    p_mean, sent = c.probability.mean(1), [(c.choice == g).mean() for g in range(len(agents))]
    for g, name in enumerate(c.agents):
        _say(f"{name}: mean P(success) {p_mean[g]:.0%} over {B} starts; sent from {sent[g]:.0%}")
