"""The figure of `competency monitor`: each watched run's P(success) over time with its
alarms, above its surprise against the threshold."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from competency._io import atomic_write  # noqa: E402
from competency.monitor import MonitoredRun, Threshold  # noqa: E402

RUNS = 6
"""Runs drawn at most (the first ones)."""


def monitor_figure(runs: list[MonitoredRun], threshold: Threshold, title: str, path: Path) -> Path:
    """Top: P(success) at every step (the start's forecast, then each reassessment's), a
    marker at each alarm, green for a run that succeeded and red for one that failed.
    Bottom: each step's surprise and the conformal threshold."""
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 5.4), sharex=True)
    for i, run in enumerate(runs[:RUNS]):
        t = np.arange(run.horizon + 1) * run.dt
        colour = "tab:green" if run.success else "tab:red"
        label = f"run {i + 1} ({'success' if run.success else 'failure'})"
        top.step(t, run.probability(), where="post", color=colour, alpha=0.8, label=label)
        for r in run.reassessments:
            top.plot(r.time, r.probability, "v", color=colour, ms=6)
        bottom.plot(t[1:], run.surprise, color=colour, lw=0.8, alpha=0.8)
    bottom.axhline(threshold.value, color="k", ls="--", lw=1,
                   label=f"threshold (false alarms <= {threshold.alpha:g})")  # fmt: skip
    top.set(ylim=(-0.03, 1.03), ylabel="P(success)", title=title)
    top.legend(fontsize=7, loc="lower left", ncol=2)
    bottom.set(yscale="log", xlabel="time (s)", ylabel="surprise (sd)")
    bottom.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=120, format="png"))
    plt.close(fig)
    return path
