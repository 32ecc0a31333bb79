"""The reliability diagram of a calibration certificate (`competency calibrate --plot`)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from competency._io import atomic_write  # noqa: E402
from competency.calibration import Certificate  # noqa: E402


def reliability_figure(cert: Certificate, path: Path) -> Path:
    """Per bin of calibrated probabilities: the held-out runs' success rate against the bin's
    mean probability, with the certificate's simultaneous Clopper-Pearson interval; beneath,
    the held-out runs per bin and (line) the unlabelled starts' share."""
    counts = np.asarray(cert.counts)
    rate = np.asarray(cert.successes) / np.maximum(counts, 1)
    x, low, high = np.asarray(cert.mean_p), np.asarray(cert.low), np.asarray(cert.high)
    seen = counts > 0
    edges = np.linspace(0, 1, cert.bins + 1)
    fig, (ax, under) = plt.subplots(
        2, 1, figsize=(5, 6.2), sharex=True, gridspec_kw={"height_ratios": [3, 1]}
    )
    ax.plot([0, 1], [0, 1], "k-", lw=1, label="perfectly calibrated")
    error = np.stack([rate - low, high - rate])[:, seen]
    ax.errorbar(x[seen], rate[seen], error, fmt="o", color="C0", capsize=3,
                label="held-out runs, simultaneous interval")  # fmt: skip
    level = f"{100 * cert.confidence:.0f}%"
    ax.set(
        ylabel="success rate of held-out runs",
        xlim=(0, 1),
        ylim=(-0.02, 1.02),
        title=f"ECE {cert.ece:.3f}, {level} upper bound {cert.bound:.3f} "
        f"({cert.n_runs} runs, {cert.bins} bins)",
    )
    ax.legend(loc="upper left", fontsize=8)
    centres = (edges[:-1] + edges[1:]) / 2
    under.bar(centres, counts, width=1 / cert.bins, color="C0", alpha=0.5, edgecolor="k")
    for c, n in zip(centres, counts, strict=True):
        under.annotate(str(n), (c, n), ha="center", va="bottom", fontsize=7)
    share = under.twinx()
    share.plot(centres, cert.weights, "k.-", lw=1)
    share.set_ylabel("share of starts")
    under.set(xlabel="calibrated probability of success", ylabel="held-out runs")
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=120, format="png"))
    plt.close(fig)
    return path
