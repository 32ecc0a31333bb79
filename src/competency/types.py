"""Named results shared by every stage: real or collected `Trajectories` and a `Forecast`.

Shapes: ``E`` episodes, ``B`` instances, ``N`` forecast samples, ``T`` horizon, ``S`` state dim,
``A`` action dim. Arrays are numpy, float32 for states and actions.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from competency.errors import InputError


@dataclass(frozen=True)
class Trajectories:
    """A batch of episodes, padded to a common horizon.

    Attributes:
        obs: ``[E, T+1, S]`` observations; an episode that ended early is padded with its
            last observation.
        actions: ``[E, T, A]`` actions taken; padding repeats zeros.
        lengths: ``[E]`` steps each episode really ran (``<= T``).
        meta: what produced them (env id, variant, parameters, seed, versions).
    """

    obs: np.ndarray
    actions: np.ndarray
    lengths: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.obs.ndim != 3 or self.actions.ndim != 3:
            raise InputError(
                f"Trajectories need obs [E, T+1, S] and actions [E, T, A], "
                f"got {self.obs.shape} and {self.actions.shape}"
            )
        E, T1, _ = self.obs.shape
        if self.actions.shape[:2] != (E, T1 - 1) or self.lengths.shape != (E,):
            raise InputError(
                f"inconsistent Trajectories: obs {self.obs.shape}, actions "
                f"{self.actions.shape}, lengths {self.lengths.shape}"
            )

    @property
    def n_episodes(self) -> int:
        return self.obs.shape[0]

    @property
    def horizon(self) -> int:
        return self.actions.shape[1]

    @property
    def state_dim(self) -> int:
        return self.obs.shape[2]

    @property
    def action_dim(self) -> int:
        return self.actions.shape[2]

    def __len__(self) -> int:
        return self.n_episodes

    def subset(self, index: np.ndarray | slice) -> Trajectories:
        """The episodes at ``index`` (an index array or slice), same meta."""
        return Trajectories(self.obs[index], self.actions[index], self.lengths[index], self.meta)


@dataclass(frozen=True)
class Forecast:
    """N forecast trajectories for each of B instances (Algorithm 1's output).

    Attributes:
        obs: ``[B, N, T+1, S]`` forecast states; ``obs[:, :, 0]`` is the real starting state.
        actions: ``[B, N, T, A]`` the policy's actions on the forecast states.
        model: the world model's kind (``"rvae"``, ``"rnn"``, ``"mlp"``).
    """

    obs: np.ndarray
    actions: np.ndarray
    model: str = ""

    @property
    def n_instances(self) -> int:
        return self.obs.shape[0]

    @property
    def n_samples(self) -> int:
        return self.obs.shape[1]

    @property
    def horizon(self) -> int:
        return self.actions.shape[2]
