"""The base of our batched envs (`competency.envs.BatchedEnv`): one ``reset`` that refuses a
task parameter the env does not take before the env starts its episodes, so that every env
refuses it alike, with a one-line error naming it."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from competency.errors import InputError
from competency.types import Params


class BatchBase:
    """K episodes stepped together. Subclasses set ``name`` and ``takes`` and implement
    ``_start``, ``task_params`` and ``step``."""

    name: str
    """The env, as errors name it."""
    takes: ClassVar[tuple[str, ...]] = ()
    """The task parameters the env takes (the Pusher's ``"target"``)."""

    def reset(
        self,
        seeds: np.ndarray,
        states: np.ndarray | None = None,
        params: dict[str, np.ndarray] | None = None,
    ) -> np.ndarray:
        """Start K episodes from ``seeds [K]``; exact starting ``states [K, S]`` and task
        parameters (name -> ``[K, P]``), where given, replace what the seeds draw. Returns
        the first observations ``[K, S]``."""
        bad = sorted(set(params or {}) - set(self.takes))
        if bad:
            besides = f" besides {', '.join(map(repr, self.takes))}" if self.takes else ""
            raise InputError(f"{self.name} takes no task parameters{besides}, got {bad[0]!r}")
        return self._start(seeds, states, dict(params or {}))

    def _start(self, seeds: np.ndarray, states: np.ndarray | None, params: Params) -> np.ndarray:
        """`reset` once the task parameters are known to be the env's own."""
        raise NotImplementedError
