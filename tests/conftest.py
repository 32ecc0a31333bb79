"""Shared fixtures: the tiny preset's data and trained models, made once per session."""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import io
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch

import competency as cp
from competency.models.base import ModelInfo, WorldModel
from competency.presets import get_preset

torch.set_num_threads(1)

KINDS = ["rvae", "rnn", "mlp", "rvae-paper"]


@pytest.fixture(scope="module")
def load_benchmark():
    """``load_benchmark("models")``: the script ``benchmarks/models.py`` as a module, in
    ``sys.modules`` as ``benchmark_models`` while the test module runs (its dataclasses
    look their module up there)."""
    loaded = []

    def load(name: str):
        path = Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py"
        spec = importlib.util.spec_from_file_location(f"benchmark_{name}", path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module
        loaded.append(spec.name)
        spec.loader.exec_module(module)
        return module

    yield load
    for name in loaded:
        del sys.modules[name]


@pytest.fixture(scope="session")
def tiny():
    return get_preset("tiny")


@pytest.fixture(scope="session")
def task():
    return cp.get_task("cartpole-stochastic")


@pytest.fixture(scope="session")
def data(task, tiny):
    return cp.collect(
        task.make_env(), tiny.n_episodes, tiny.collect_horizon, seed=0, variant=task.name
    )


@pytest.fixture(scope="session")
def trained(data, tiny):
    """One tiny trained model of each kind."""
    models = {}
    for kind in KINDS:
        m = cp.make_model(kind, data, tiny.model_config(kind), seed=0)
        cp.train(m, data, tiny.train, seed=0, progress=False)
        models[kind] = m
    return models


class TrueCartPole(WorldModel):
    """The real deterministic physics behind the WorldModel protocol: a perfect forecaster."""

    kind = "true"
    stochastic = False

    def __init__(self):
        super().__init__(ModelInfo("competency/CartPoleContinuous-v0", 4, 1, (-1.0,), (1.0,)), None)
        self.params = cp.envs.CartPoleParams()

    def init_state(self, s0):
        return s0

    def step(self, state, a, generator=None):
        nxt = cp.envs.cartpole.cartpole_step(
            state.double().numpy(), self.params.force_mag * a[:, 0].double().numpy(), self.params
        )
        s = torch.as_tensor(nxt.astype(np.float32))
        return s, s


@dataclass(frozen=True)
class Ran:
    """What a command did: its exit code, its stdout and its stderr."""

    returncode: int
    stdout: str
    stderr: str


def competency(*args, cwd: Path | None = None) -> Ran:
    """``competency ARGS`` run in this process from the folder ``cwd``, as the script runs it
    (`competency.cli.main`), without a fixture: ``sys.argv``, the working folder,
    ``sys.path`` (``--task module:attr`` adds the folder) and the modules imported from
    ``cwd`` are as before afterwards."""
    from competency import cli

    out, err = io.StringIO(), io.StringIO()
    argv, path, modules, here = sys.argv, list(sys.path), set(sys.modules), os.getcwd()
    sys.argv, code = ["competency", *map(str, args)], 0
    try:
        os.chdir(cwd or here)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                cli.main()
            except SystemExit as e:
                code = e.code if isinstance(e.code, int) else int(e.code is not None)
    finally:
        sys.argv, sys.path[:] = argv, path
        folder = os.getcwd()
        os.chdir(here)
        for name in set(sys.modules) - modules:  # a user's task module, say
            file = getattr(sys.modules[name], "__file__", None) or ""
            # not a library the command imported first (the venv may lie in the folder: a
            # torch module imported again registers its operators twice and fails)
            if file.startswith(folder + os.sep) and not file.startswith(sys.prefix + os.sep):
                del sys.modules[name]
    return Ran(code, out.getvalue(), err.getvalue())


def cli_run(capsys, monkeypatch, *args) -> tuple[int, str, str]:
    """``competency ARGS`` in this process: exit code, stdout, stderr."""
    from competency import cli

    monkeypatch.setattr(sys, "argv", ["competency", *map(str, args)])
    code = 0
    try:
        cli.main()
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else int(e.code is not None)
    out, err = capsys.readouterr()
    return code, out, err


def train_killed_after(monkeypatch, n_saves: int, run) -> None:
    """Call ``run()`` (a training with a state file) and kill it, as a KeyboardInterrupt,
    right after its ``n_saves``-th write of the training state; writes work again after."""
    train_module = importlib.import_module("competency.models.train")
    save, saves = train_module._save_state, []

    def save_then_die(path, payload):
        save(path, payload)
        saves.append(path)
        if len(saves) == n_saves:
            raise KeyboardInterrupt

    monkeypatch.setattr(train_module, "_save_state", save_then_die)
    with pytest.raises(KeyboardInterrupt):
        run()
    monkeypatch.setattr(train_module, "_save_state", save)


@pytest.fixture
def true_model():
    return TrueCartPole()
