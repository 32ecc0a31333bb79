"""What a user types on the command line, parsed and checked: a seed, a device, a
starting state, task parameters, a task, an agent of one's own. Each refusal is one line
(`InputError`)."""

from __future__ import annotations

import importlib
import inspect
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from competency.agent import Policy
from competency.errors import InputError, unknown
from competency.models import COMPARED
from competency.models.base import WorldModel
from competency.policies.base import SB3Model, from_callable, from_sb3, from_torch
from competency.presets import Preset
from competency.stages import Backend
from competency.tasks import Task, get_task
from competency.types import Params


def seed_everything(seed: int) -> None:
    """Seed numpy's and torch's global streams (only the CLI does), or refuse the seed."""
    if not 0 <= seed < 2**32:
        raise InputError(f"--seed must lie in [0, 2^32), got {seed}")
    np.random.seed(seed)
    torch.manual_seed(seed)


def device(name: str) -> torch.device:
    """The torch device ``name``, or a one-line error where there is none."""
    try:
        device = torch.device(name)
    except RuntimeError:
        raise InputError(f"unknown device {name!r}; use cpu or cuda") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise InputError("device cuda requested but no CUDA GPU is available")
    return device


def parse_state(text: str, dim: int) -> np.ndarray:
    """``--state 0.1,0,0.05,0`` as a starting state ``[dim]``."""
    try:
        values = [float(v) for v in text.replace(",", " ").split()]
    except ValueError:
        raise InputError(
            f"--state must be {dim} numbers separated by commas, got {text!r}"
        ) from None
    s = np.array(values, np.float32)
    if s.shape != (dim,):
        raise InputError(f"--state needs {dim} numbers for this model, got {len(values)}")
    if not np.all(np.isfinite(s)):
        raise InputError("--state contains NaN or inf")
    return s


def parse_params(texts: list[str] | None, task: Task) -> Params:
    """``--param name=v1,v2`` options as task parameters ``[1, P]``; the task's own names only."""
    _, expected = task.instances([0])
    out: Params = {}
    for text in texts or []:
        name, _, values = text.partition("=")
        if name not in expected:
            raise unknown(f"task parameter of {task.name}", name, expected)
        dim = expected[name].shape[1]
        try:
            p = np.array([float(v) for v in values.replace(",", " ").split()], np.float32)
        except ValueError:
            p = np.zeros(0, np.float32)
        if p.shape != (dim,) or not np.all(np.isfinite(p)):
            raise InputError(
                f"--param {name} needs {dim} finite numbers, e.g. --param {name}=0.1,-0.1"
            )
        out[name] = p[None]
    missing = sorted(set(expected) - set(out))
    if missing:
        raise InputError(
            f"{task.name} needs its task parameters with --state: --param {missing[0]}=..."
        )
    return task.check_params(out) if task.check_params else out


def start(
    task: Task, dim: int, state: str | None, param: list[str] | None, instance: int | None
) -> tuple[np.ndarray, Params]:
    """The starting state ``[S]`` and task parameters (name -> ``[1, P]``) of ``--state``
    with its ``--param`` options, else of the reset seed ``--instance`` (default 0)."""
    if param and state is None:
        raise InputError("--param goes with --state; an --instance draws its own parameters")
    if state is not None:
        return parse_state(state, dim), parse_params(param, task)
    if not 0 <= (instance or 0) < 2**32:
        raise InputError(f"--instance is a reset seed in [0, 2^32), got {instance}")
    starts, params = task.instances([instance or 0])
    return starts[0], params


def sized(preset: Preset, **sizes: int | None) -> Preset:
    """``preset`` with the sizes a user gave (``n_instances=None``: the preset's), which
    `competency.cli.options.check` has checked."""
    return replace(preset, **{k: v for k, v in sizes.items() if v is not None})


def planning(preset: Preset, precision: str | None) -> Preset:
    """``preset`` with its planner's candidates rolled out in ``precision`` (None: the
    preset's; checked by `competency.cli.options.check`)."""
    if precision is None:
        return preset
    return replace(preset, mpc=replace(preset.mpc, precision=precision))


def task(variant: str, ref: str | None = None) -> Task:
    """The task of ``--task module:attr`` (a `Task`, or a function of no arguments that
    returns one, Gymnasium's ``module:Entry`` convention; the module is looked up from the
    current folder too), else the variant ``--variant``."""
    if ref is None:
        return get_task(variant)
    found = _attribute(ref, "--task", "my_tasks:pendulum")
    if callable(found) and not isinstance(found, Task):
        found = found()
    if not isinstance(found, Task):
        raise InputError(f"--task {ref} is a {type(found).__name__}, not a competency Task")
    return found


def _attribute(ref: str, option: str, example: str) -> object:
    """The object ``module:attr`` names (the module looked up from the current folder too)."""
    module, colon, attr = ref.partition(":")
    if not colon or not module or not attr:
        raise InputError(f"{option} must read module:attr (e.g. {example}), got {ref!r}")
    if "" not in sys.path and str(Path.cwd()) not in sys.path:
        sys.path.insert(0, str(Path.cwd()))
    try:
        found: object = importlib.import_module(module)
    except Exception as e:  # a user's module may fail in any way; say how, in one line
        raise InputError(
            f"{option} {ref}: cannot import {module} ({type(e).__name__}: {e})"
        ) from None
    for name in attr.split("."):
        if not hasattr(found, name):
            raise InputError(f"{option} {ref}: {module} has no attribute {attr!r}")
        found = getattr(found, name)
    return found


def policy(ref: str) -> tuple[str, Policy]:
    """The agent of ``--policy module:attr`` and its name: a `Policy`, a Stable-Baselines3
    model, a torch module, a function of observations ``[K, S]`` to actions ``[K, A]``, or a
    function of no arguments that returns one of those."""
    found = _attribute(ref, "--policy", "my_agents:ppo")
    if callable(found) and not isinstance(found, Policy | SB3Model | torch.nn.Module):
        takes = [
            p
            for p in inspect.signature(found).parameters.values()
            if p.default is p.empty and p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)
        ]
        if not takes:
            found = found()
    name = ref.partition(":")[2]
    if isinstance(found, Policy):
        return name, found
    if isinstance(found, SB3Model):
        return name, from_sb3(found)
    if isinstance(found, torch.nn.Module):
        return name, from_torch(found)
    if callable(found):
        return name, from_callable(found, name)
    raise InputError(
        f"--policy {ref} is a {type(found).__name__}: give a Policy, a Stable-Baselines3 "
        "model, a torch module or a function of observations"
    )


def task_of(model: WorldModel, path: Path, variant: str | None, ref: str | None) -> Task:
    """The task a checkpoint is assessed on: ``--task``, else ``--variant``, else the
    model's own variant; refused where the task runs another env than the model's."""
    found = task(variant or model.info.variant or "cartpole-stochastic", ref)
    if model.info.env_id != found.env_id:
        raise InputError(
            f"{path} is a model of {model.info.env_id}, task {found.name} runs {found.env_id}"
        )
    return found


def kinds(ensemble: int | None) -> tuple[str, ...]:
    """The compared kinds, and with ``--ensemble E`` an ensemble of E of each."""
    if ensemble is None:
        return COMPARED
    return (*COMPARED, *(f"{k}-x{ensemble}" for k in COMPARED))


def backend(name: str, address: str | None, threads: int | None) -> Backend | None:
    """The stage backend of ``--backend`` (None: local), after setting torch's threads
    (``--threads``) for the stages run here; the names and numbers are checked by
    `competency.cli.options.check`."""
    if name == "local":
        if threads is not None:
            torch.set_num_threads(threads)
        return None
    from competency.distributed import RayBackend  # Ray is an optional extra

    return RayBackend(address, threads)  # default: torch's threads, as a local run's
