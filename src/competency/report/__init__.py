"""Reports of an evaluation: a Markdown table, a calibration plot, the spread of the true
probabilities, and the raw numbers as JSON."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from competency._io import atomic_write  # noqa: E402
from competency.evaluate import Evaluation  # noqa: E402

MODEL_NAMES = {
    "rvae": "Recurrent VAE",
    "mlp": "Probabilistic MLP",
    "rnn": "Deterministic RNN",
    "oracle": "Oracle (floor)",
}


TABLE_HEADER = ("model", "Brier", "95% interval", "ECE", "forecast s")
"""Columns of the Brier table, in the terminal and in the report alike."""


def table_cells(ev: Evaluation) -> list[list[str]]:
    """The Brier table of ``ev`` as formatted cells, one row per model, then the oracle."""
    rows = []
    for r in ev.table():
        name = MODEL_NAMES.get(str(r["model"]), str(r["model"]))
        if r["low"] is None:
            rows.append([name, f"{r['brier']:.4f}", "", "", ""])
        else:
            rows.append(
                [
                    name,
                    f"{r['brier']:.4f}",
                    f"{r['low']:.4f}-{r['high']:.4f}",
                    f"{r['ece']:.3f}",
                    f"{r['seconds']:.1f}",
                ]
            )
    return rows


def table_markdown(ev: Evaluation) -> str:
    """The Brier table of ``ev`` as Markdown."""
    lines = ["| " + " | ".join(TABLE_HEADER) + " |", "|---" * len(TABLE_HEADER) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in table_cells(ev)]
    return "\n".join(lines)


def calibration_plot(ev: Evaluation, path: Path) -> Path:
    """Reliability diagram of every model, with the diagonal (paper Figure 4)."""
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.plot([0, 1], [0, 1], "k-", lw=1, label="perfectly calibrated")
    for s in ev.scores.values():
        pred, frac = s.calibration
        ax.plot(pred, frac, "o-", label=f"{MODEL_NAMES.get(s.model, s.model)} ({s.brier:.3f})")
    ax.set(
        xlabel="forecast probability of success",
        ylabel="observed frequency of success",
        xlim=(0, 1),
        ylim=(0, 1),
        title=f"Calibration: {ev.task}",
    )
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=120, format="png"))
    plt.close(fig)
    return path


def spread_plot(ev: Evaluation, path: Path) -> Path:
    """Histogram of the true success probabilities over the instances."""
    fig, ax = plt.subplots(figsize=(5, 3))
    ax.hist(ev.true_p, bins=20, range=(0, 1), color="gray")
    ax.set(
        xlabel=f"true probability of success ({ev.n_real} real rollouts)",
        ylabel="instances",
        title=f"Spread of true probabilities: {ev.task}",
    )
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=120, format="png"))
    plt.close(fig)
    return path


def write_report(ev: Evaluation, out: str | Path, header: str = "", extra: str = "") -> Path:
    """Write ``report.md``, ``calibration.png``, ``true_probabilities.png`` and
    ``results.json`` into the folder ``out``; returns the Markdown file."""
    out = Path(out)
    calibration_plot(ev, out / "calibration.png")
    spread_plot(ev, out / "true_probabilities.png")
    p = ev.true_p
    middle = float(np.mean((p > 0.05) & (p < 0.95)))
    md = "\n\n".join(
        x
        for x in [
            f"# Competency evaluation: {ev.task}",
            header,
            f"Agent `{ev.agent}`; {len(ev.outcomes)} instances, {ev.n_samples} forecasts each, "
            f"{ev.n_real} real rollouts each for the true probability. Real success rate "
            f"{ev.outcomes.mean():.1%}; {middle:.0%} of instances have a true probability "
            f"strictly between 5% and 95%.",
            table_markdown(ev),
            "![calibration](calibration.png)\n\n![true probabilities](true_probabilities.png)",
            extra,
            "Wall time: " + ", ".join(f"{k} {v:.1f} s" for k, v in ev.seconds.items()),
        ]
        if x
    )
    results = {
        "task": ev.task,
        "agent": ev.agent,
        "n_instances": len(ev.outcomes),
        "n_samples": ev.n_samples,
        "n_real": ev.n_real,
        "oracle": ev.oracle,
        "success_rate": float(ev.outcomes.mean()),
        "middle_fraction": middle,
        "models": {
            k: {
                "brier": s.brier,
                "interval": list(s.brier_interval),
                "ece": s.ece,
                "seconds": s.seconds,
            }
            for k, s in ev.scores.items()
        },
        "seconds": ev.seconds,
    }
    atomic_write(out / "results.json", lambda tmp: tmp.write_text(json.dumps(results, indent=2)))
    return atomic_write(out / "report.md", lambda tmp: tmp.write_text(md + "\n"))
