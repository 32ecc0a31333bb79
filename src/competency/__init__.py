"""competency: how likely is an agent to succeed from this starting state, and what will
happen on the way? Forecasts with probabilistic world models and the agent in the loop.

The names below are imported when first used (PEP 562), so that ``import competency`` and
the command line's ``--help`` load no torch, MuJoCo or scikit-learn. Our Gymnasium envs are
registered as soon as Gymnasium is imported (`register_envs`), so that
``gym.make("competency/Pusher-v0")`` works after ``import competency``."""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
from types import ModuleType
from typing import TYPE_CHECKING, Any

from competency.errors import (
    CompetencyError,
    ContractError,
    FileFormatError,
    InputError,
    StorageError,
    UnknownNameError,
)
from competency.version import __version__

if TYPE_CHECKING:  # what the table below imports on first use, spelled for type checkers
    from competency import calibration, policies, trust
    from competency.calibration import calibrate, load_calibration, real_runs, runs_needed
    from competency.compare import compare
    from competency.data import collect, load_trajectories, save_trajectories
    from competency.dispersion import fit_dispersion
    from competency.envs import register_envs as register_envs
    from competency.forecast import forecast
    from competency.maps import competency_map
    from competency.metrics import brier_score, oracle_brier, paired_interval, rerun_brier
    from competency.models import MODELS, DivergenceError, load_model, make_model, train
    from competency.monitor import calibrate_threshold, monitor
    from competency.outcomes import (
        Criterion,
        Outcome,
        met,
        outcome_assessment,
        parse_standard,
        probability,
        statement,
        statements,
        uncertainty,
        values,
    )
    from competency.rollout import rollout
    from competency.tasks import TASKS, Task, get_task
    from competency.types import Forecast, Trajectories

_LAZY = {
    "calibration": "competency.calibration",
    "policies": "competency.policies",
    "trust": "competency.trust",
    **dict.fromkeys(
        ["calibrate", "load_calibration", "real_runs", "runs_needed"], "competency.calibration"
    ),
    **dict.fromkeys(["collect", "load_trajectories", "save_trajectories"], "competency.data"),
    "fit_dispersion": "competency.dispersion",
    "register_envs": "competency.envs",
    "forecast": "competency.forecast",
    **dict.fromkeys(
        ["brier_score", "oracle_brier", "paired_interval", "rerun_brier"], "competency.metrics"
    ),
    **dict.fromkeys(
        ["MODELS", "DivergenceError", "load_model", "make_model", "train"], "competency.models"
    ),
    **dict.fromkeys(
        ["Criterion", "Outcome", "met", "outcome_assessment", "parse_standard", "probability"]
        + ["statement", "statements", "uncertainty", "values"],
        "competency.outcomes",
    ),
    "rollout": "competency.rollout",
    "competency_map": "competency.maps",
    **dict.fromkeys(["monitor", "calibrate_threshold"], "competency.monitor"),
    "compare": "competency.compare",
    **dict.fromkeys(["TASKS", "Task", "get_task"], "competency.tasks"),
    **dict.fromkeys(["Forecast", "Trajectories"], "competency.types"),
}
"""Public name -> the module it comes from (a name that is a submodule: that module)."""


_FUNCTIONS = {"forecast", "rollout", "monitor", "compare"}
"""Public functions named as the submodule they live in."""


class _Package(ModuleType):
    """The package's module: once a submodule is imported, the import system binds it to the
    package's attribute of its name, which would hide a function of the same name
    (``cp.forecast`` the module, not the function); the function is kept there instead, as
    an eager ``from competency.forecast import forecast`` would leave it."""

    def __setattr__(self, name: str, value: Any) -> None:
        if name in _FUNCTIONS and isinstance(value, ModuleType):
            value = getattr(value, name)
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package


def __getattr__(name: str) -> Any:
    """A public name (`_LAZY`), or a submodule (``competency.envs``), imported on first use."""
    if name in _LAZY:
        module = importlib.import_module(_LAZY[name])
        same = module.__name__ == f"competency.{name}" and name not in _FUNCTIONS
        value = module if same else getattr(module, name)
    elif importlib.util.find_spec(f"competency.{name}") is not None:
        value = importlib.import_module(f"competency.{name}")
    else:
        raise AttributeError(f"module 'competency' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})


class _RegisterEnvs(importlib.abc.MetaPathFinder):
    """Registers our envs once Gymnasium is imported: after ``competency.envs`` finishes
    importing (it imports Gymnasium), or right after Gymnasium where something else imports
    it first. It finds nothing itself; it wraps the loader that does."""

    def find_spec(self, name: str, path: Any, target: Any = None) -> Any:
        if name not in ("gymnasium", "competency.envs"):
            return None
        for finder in sys.meta_path:
            found = None if finder is self else finder.find_spec(name, path, target)
            if found is not None and found.loader is not None:
                found.loader.exec_module = _then_register(found.loader.exec_module)
                return found
        return None


def _then_register(exec_module: Any) -> Any:
    def exec_then_register(module: Any) -> None:
        exec_module(module)
        _register(module.__name__)

    return exec_then_register


def _register(loaded: str) -> None:
    if loaded == "competency.envs":
        sys.meta_path[:] = [f for f in sys.meta_path if not isinstance(f, _RegisterEnvs)]
        sys.modules["competency.envs"].register_envs()
    elif "competency.envs" not in sys.modules:  # else it is importing Gymnasium: it registers
        importlib.import_module("competency.envs")


if "competency.envs" in sys.modules or "gymnasium" in sys.modules:
    importlib.import_module("competency.envs").register_envs()
else:
    sys.meta_path.insert(0, _RegisterEnvs())

__all__ = [
    "MODELS",
    "TASKS",
    "CompetencyError",
    "ContractError",
    "Criterion",
    "DivergenceError",
    "FileFormatError",
    "Forecast",
    "InputError",
    "Outcome",
    "StorageError",
    "Task",
    "Trajectories",
    "UnknownNameError",
    "__version__",
    "brier_score",
    "calibrate",
    "calibrate_threshold",
    "calibration",
    "collect",
    "compare",
    "competency_map",
    "fit_dispersion",
    "forecast",
    "get_task",
    "load_calibration",
    "load_model",
    "load_trajectories",
    "make_model",
    "met",
    "monitor",
    "oracle_brier",
    "outcome_assessment",
    "paired_interval",
    "parse_standard",
    "policies",
    "probability",
    "real_runs",
    "rerun_brier",
    "rollout",
    "runs_needed",
    "save_trajectories",
    "statement",
    "statements",
    "train",
    "trust",
    "uncertainty",
    "values",
]
