"""The heat map of a `CompetencyMap` (`competency map`)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from competency._io import atomic_write  # noqa: E402
from competency.maps import CompetencyMap  # noqa: E402


def samples_text(cmap: CompetencyMap) -> str:
    """``"N = 20"``, or with refinement ``"N = 20 (5 where settled, 40 where uncertain)"``."""
    low, high = int(cmap.samples.min()), int(cmap.samples.max())
    if low == high == cmap.n_samples:
        return f"N = {cmap.n_samples}"
    parts = [f"{low} where settled"] if low < cmap.n_samples else []
    parts += [f"{high} where uncertain"] if high > cmap.n_samples else []
    return f"N = {cmap.n_samples} ({', '.join(parts)})"


def map_figure(cmap: CompetencyMap, path: Path) -> Path:
    """The forecast P(success) per cell, the cells the trust check flags hatched, and each
    real check as a marker coloured by its real success rate, labelled with its count."""
    fig, ax = plt.subplots(figsize=(6.8, 5.6))
    dx, dy = np.diff(cmap.x[:2])[0] / 2, np.diff(cmap.y[:2])[0] / 2
    extent = (cmap.x[0] - dx, cmap.x[-1] + dx, cmap.y[0] - dy, cmap.y[-1] + dy)
    image = ax.imshow(cmap.probability, origin="lower", extent=extent, aspect="auto",
                      vmin=0, vmax=1, cmap="RdYlGn", interpolation="nearest")  # fmt: skip
    for i, j in zip(*np.nonzero(cmap.flagged), strict=True):  # [G_y, G_x]: row i is y
        ax.add_patch(Rectangle((cmap.x[j] - dx, cmap.y[i] - dy), 2 * dx, 2 * dy, fill=False,
                               hatch="///", lw=0, edgecolor="k", alpha=0.6))  # fmt: skip
    for c in cmap.checks:
        ax.scatter(c.x, c.y, s=90, c=[c.successes / c.runs], cmap="RdYlGn", vmin=0, vmax=1,
                   edgecolors="k", linewidths=1.2, zorder=3)  # fmt: skip
        ax.annotate(f"{c.successes}/{c.runs}", (c.x, c.y), xytext=(6, 6),
                    textcoords="offset points", fontsize=8)  # fmt: skip
    fig.colorbar(image, ax=ax, label="forecast probability of success")
    ax.set(
        xlabel=cmap.x_name,
        ylabel=cmap.y_name,
    )
    ax.set_title(
        f"{cmap.task}, agent {cmap.agent or '?'}: {cmap.model}; {samples_text(cmap)}\n"
        "hatched: low trust; circles: real runs (colour: their success rate)",
        fontsize=9,
    )
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=120, format="png"))
    plt.close(fig)
    return path
