"""Task-independent training data: random-action episodes, saved with their provenance."""

from competency.data.collect import collect
from competency.data.store import FORMAT_VERSION, load_trajectories, save_trajectories

__all__ = ["FORMAT_VERSION", "collect", "load_trajectories", "save_trajectories"]
