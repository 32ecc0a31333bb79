"""competency: how likely is an agent to succeed from this starting state, and what will
happen on the way? Forecasts with probabilistic world models and the agent in the loop."""

from competency import calibration, policies, trust
from competency.calibration import calibrate, load_calibration, real_runs, runs_needed
from competency.data import collect, load_trajectories, save_trajectories
from competency.envs import register_envs
from competency.errors import (
    CompetencyError,
    ContractError,
    FileFormatError,
    InputError,
    StorageError,
    UnknownNameError,
)
from competency.forecast import forecast
from competency.metrics import brier_score, oracle_brier, paired_interval, rerun_brier
from competency.models import MODELS, DivergenceError, load_model, make_model, train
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
from competency.version import __version__

register_envs()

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
    "calibration",
    "collect",
    "forecast",
    "get_task",
    "load_calibration",
    "load_model",
    "load_trajectories",
    "make_model",
    "met",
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
