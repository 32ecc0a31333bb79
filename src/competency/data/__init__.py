"""Training data: random-action episodes (task-independent, the paper's) or an agent's with
exploration noise, saved with their provenance."""

from competency.data.collect import AGENT_NOISE, collect
from competency.data.store import FORMAT_VERSION, load_trajectories, save_trajectories

__all__ = ["AGENT_NOISE", "FORMAT_VERSION", "collect", "load_trajectories", "save_trajectories"]
