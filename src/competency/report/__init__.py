"""Reports of an evaluation: a Markdown table, a calibration plot, the spread of the true
probabilities, and the raw numbers as JSON."""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import NamedTuple

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from rich.markup import escape  # noqa: E402
from rich.table import Table  # noqa: E402

from competency._io import atomic_write  # noqa: E402
from competency.calibration import Calibration, calibrated_text  # noqa: E402
from competency.evaluate import (  # noqa: E402
    CALIBRATION_BINS,
    UNCERTAIN,
    Evaluation,
    bootstrap_interval,
    calibration_bins,
    paired_interval,
    rerun_brier,
    uncertain_fraction,
)
from competency.experiment import InstanceStatements, OutcomeSamples  # noqa: E402
from competency.models import ENSEMBLE_NAME, WorldModel  # noqa: E402
from competency.outcomes import (  # noqa: E402
    Outcome,
    Standard,
    assessment_text,
    outcome_assessment,
    parse_standard,
    spread,
    state_text,
    statements,
    values,
)
from competency.tasks import Task  # noqa: E402
from competency.trust import warning_for  # noqa: E402
from competency.types import Forecast  # noqa: E402

MODEL_NAMES = {
    "rvae": "Recurrent VAE",
    "mlp": "Probabilistic MLP",
    "rnn": "Deterministic RNN",
    "oracle": "Oracle (floor)",
}
"""Display names; a model kind not listed shows as its kind."""

SHORT_NAMES = {"rvae": "RVAE", "mlp": "MLP", "rnn": "RNN"}
"""Short names for the labels of paired differences ("RVAE - MLP")."""

COLUMNS = ("rvae", "mlp", "rnn")
"""Model kinds in the paper's table order; a kind not listed follows them (`model_order`)."""

REFERENCE = "rvae"
"""The model whose per-instance Brier every other model's is subtracted from (the paper's)."""


def model_name(kind: str) -> str:
    """The display name of a model kind (``"Recurrent VAE x5"`` of an ensemble
    ``"rvae-x5"``), or the kind itself."""
    match = ENSEMBLE_NAME.match(kind)
    if match and match["kind"] in MODEL_NAMES:
        return f"{MODEL_NAMES[match['kind']]} x{match['members']}"
    return MODEL_NAMES.get(kind, kind)


def short_name(kind: str) -> str:
    """``"RVAE"``, ``"RVAE x5"``: a model's name in the label of a paired difference."""
    match = ENSEMBLE_NAME.match(kind)
    if match and match["kind"] in SHORT_NAMES:
        return f"{SHORT_NAMES[match['kind']]} x{match['members']}"
    return SHORT_NAMES.get(kind, kind)


def model_order(kinds: Iterable[str]) -> list[str]:
    """``kinds`` without repeats: those in `COLUMNS` in its order, then the rest as given."""
    kinds = list(dict.fromkeys(kinds))
    return [k for k in COLUMNS if k in kinds] + [k for k in kinds if k not in COLUMNS]


def paired_label(a: str, b: str) -> str:
    """``"RVAE - MLP"``: the label of the paired difference of kinds ``a`` and ``b``."""
    return f"{short_name(a)} - {short_name(b)}"


class Paired(NamedTuple):
    """The mean of the per-instance differences ``a - b`` of two models' scores and its 95%
    paired bootstrap interval (`competency.evaluate.paired_interval`)."""

    a: str
    b: str
    mean: float
    low: float
    high: float

    @property
    def label(self) -> str:
        return paired_label(self.a, self.b)

    @property
    def verdict(self) -> str:
        """``lower`` where the whole interval lies below 0 (``a`` measurably lower), ``higher``
        where it lies above 0, else the empty string."""
        return "lower" if self.high < 0 else "higher" if self.low > 0 else ""

    def cell(self, digits: int = 3, bold: bool = False) -> str:
        """``+0.004 [-0.002, +0.010]``, followed by the verdict (and in Markdown bold) where
        the interval excludes 0."""
        text = f"{self.mean:+.{digits}f} [{self.low:+.{digits}f}, {self.high:+.{digits}f}]"
        if not self.verdict:
            return text
        return f"**{text}** {self.verdict}" if bold else f"{text} {self.verdict}"


def rerun_scores(ev: Evaluation) -> dict[str, np.ndarray]:
    """Model kind -> ``[B]`` per-instance Brier against the R re-runs (`rerun_brier`)."""
    return {
        k: rerun_brier(s.probabilities, ev.true_successes, ev.n_real) for k, s in ev.scores.items()
    }


def scored_errors(ev: Evaluation) -> dict[str, np.ndarray]:
    """Model kind -> ``[B]`` per-instance squared error against the one scored run."""
    o = ev.outcomes.astype(np.float64)
    return {k: (s.probabilities - o) ** 2 for k, s in ev.scores.items()}


def paired_differences(
    per_instance: dict[str, np.ndarray], order: Iterable[str], reference: str = REFERENCE
) -> dict[str, Paired]:
    """Other kind -> `Paired` of ``reference - other`` on per-instance scores, for every kind
    of ``order`` present beside ``reference``; empty where ``reference`` is missing."""
    if reference not in per_instance:
        return {}
    return {
        k: Paired(reference, k, *paired_interval(per_instance[reference], per_instance[k]))
        for k in order
        if k != reference and k in per_instance
    }


RERUN_TEXT = (
    "The Brier against the R re-runs scores the same forecasts against each instance's R "
    "re-runs instead of its one scored run: the same expectation, (f - p)^2 + p(1 - p), with "
    "far less noise, and the oracle's floor is its floor in expectation."
)
"""What the Brier against the re-runs is, in every report."""

PAIRED_TEXT = (
    "A paired difference RVAE - X is the mean over instances of the RVAE's Brier minus model "
    "X's on the same instance, with its 95% paired bootstrap interval: the instances are "
    "resampled together, so the spread of difficulty between instances, which both models "
    "share, cancels, and the interval is usually far narrower than the two models' own "
    "intervals. Below 0 the RVAE's Brier is lower (better). Where the whole interval lies "
    "below 0 the cell is bold and says lower: the RVAE is measurably lower on these "
    "instances; entirely above 0, bold and higher: measurably higher; an interval that holds "
    "0 says neither. The interval covers the draw of the instances, not that of the models' "
    "training seeds."
)
"""What a paired difference and its marker mean, in every report."""

TABLE_HEADER = ("model", "Brier", "95% interval", "ECE", "forecast s", "Brier vs R re-runs [95%]")
"""Columns of the Brier table, in the terminal and in the report alike."""


def table_cells(ev: Evaluation, bold: bool = False) -> list[list[str]]:
    """The Brier table of ``ev`` as formatted cells: one row per model, the oracle, then the
    paired differences ``RVAE - other`` of the Brier against the R re-runs (a measurable
    difference in Markdown bold if ``bold``)."""
    reruns = rerun_scores(ev)
    rows = []
    for r in ev.table():
        kind = str(r["model"])
        if r["low"] is None:
            rows.append([model_name(kind), f"{r['brier']:.4f}", "", "", "", f"{r['brier']:.4f}"])
        else:
            lo, hi = bootstrap_interval(reruns[kind])
            rows.append(
                [
                    model_name(kind),
                    f"{r['brier']:.4f}",
                    f"{r['low']:.4f}-{r['high']:.4f}",
                    f"{r['ece']:.3f}",
                    f"{r['seconds']:.1f}",
                    f"{reruns[kind].mean():.4f} [{lo:.4f}-{hi:.4f}]",
                ]
            )
    for d in paired_differences(reruns, ev.scores).values():
        rows.append([d.label, "", "", "", "", d.cell(4, bold)])
    return rows


def rich_table(ev: Evaluation) -> Table:
    """The Brier table of ``ev`` for the terminal."""
    table = Table(
        title=f"Brier score on {ev.task} ({len(ev.outcomes)} instances, "
        f"{ev.n_samples} forecasts, {ev.n_real} real rollouts each)"
    )
    for col in TABLE_HEADER:
        table.add_column(col, justify="left" if col == "model" else "right")
    for row in table_cells(ev):
        table.add_row(*(escape(c) for c in row))  # "[-0.002, +0.010]" is no markup
    return table


def table_markdown(ev: Evaluation) -> str:
    """The Brier table of ``ev`` as Markdown."""
    lines = ["| " + " | ".join(TABLE_HEADER) + " |", "|---" * len(TABLE_HEADER) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in table_cells(ev, bold=True)]
    return "\n".join(lines)


def calibration_plot(ev: Evaluation, path: Path) -> Path:
    """Reliability diagram of every model (paper Figure 4): per bin of forecasts, the
    observed frequency of success in the scored runs with its 95% Wilson interval and a
    marker whose area grows with the bin's instances, and (dashed) the frequency in the
    R re-runs, far less noisy; beneath, the instances per bin."""
    fig, (ax, counts) = plt.subplots(
        2, 1, figsize=(5, 6.2), sharex=True, gridspec_kw={"height_ratios": [3, 1]}
    )
    ax.plot([0, 1], [0, 1], "k-", lw=1, label="perfectly calibrated")
    edges = np.linspace(0, 1, CALIBRATION_BINS + 1)
    for i, s in enumerate(ev.scores.values()):
        bins = calibration_bins(s.probabilities, ev.outcomes, ev.true_successes, ev.n_real)
        color = f"C{i}"
        error = np.stack([bins.frequency - bins.low, bins.high - bins.frequency])
        ax.errorbar(bins.forecast, bins.frequency, error, color=color, lw=1, capsize=2, alpha=0.6)
        ax.scatter(
            bins.forecast,
            bins.frequency,
            s=12 + 120 * bins.count / bins.count.max(),
            color=color,
            zorder=3,
            label=f"{model_name(s.model)} ({s.brier:.3f})",
        )
        ax.plot(bins.forecast, bins.rerun_frequency, "--", color=color, lw=1.5)
        counts.hist(s.probabilities, bins=edges, histtype="step", color=color, lw=1.5)
    ax.plot([], [], "k--", lw=1.5, label=f"dashed: in the {ev.n_real} re-runs")
    ax.set(
        ylabel="observed frequency of success",
        xlim=(0, 1),
        ylim=(-0.02, 1.02),
        title=f"Calibration: {ev.task}\nbars: 95% Wilson intervals; area: instances per bin",
    )
    ax.legend(loc="upper left", fontsize=7)
    counts.set(xlabel="forecast probability of success", ylabel="instances")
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


def _never_bin(values: np.ndarray, top: float) -> np.ndarray:
    """``values`` with inf ("never happened") moved to ``top``, the "never" bar."""
    return np.where(np.isfinite(values), values, top)


def outcome_histograms(
    outcomes: tuple[Outcome, ...],
    real: np.ndarray | dict[str, np.ndarray],
    forecasts: dict[str, np.ndarray],
    path: Path,
    title: str = "",
    horizon_s: float | None = None,
    single: tuple[str, ...] = ("rnn",),
) -> Path:
    """One panel per outcome: the histogram of R real rollouts' values beside each model's
    forecast values (paper Figure 5). A model in ``single`` (the deterministic RNN) is one
    marker at its one forecast. Values of inf ("never", e.g. no contact) go to a "never"
    bar past ``horizon_s``.

    Args:
        outcomes: the outcomes, one panel each.
        real: outcome name -> ``[R]`` values of the real rollouts.
        forecasts: model kind -> {outcome name -> ``[N]`` values}.
    """
    n = len(outcomes)
    cols = 2 if n > 1 else 1
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(5.5 * cols, 3.6 * rows), squeeze=False)
    colors = {"rvae": "tab:blue", "mlp": "tab:orange", "rnn": "tab:green"}
    for ax, o in zip(axes.flat, outcomes, strict=False):
        r = np.asarray(real[o.name], np.float64)
        everything = [r] + [np.asarray(f[o.name], np.float64) for f in forecasts.values()]
        finite = np.concatenate([v[np.isfinite(v)] for v in everything] + [np.zeros(1)])
        never = any(np.isinf(v).any() for v in everything)
        high = horizon_s if (never and horizon_s is not None) else float(finite.max())
        high = max(high, float(finite.max()), 1.0 if o.unit == "s" else 1e-3)
        width = high / 20
        top = high + width if never else high
        bins = np.linspace(0.0, top + (width if never else 0.0), 22 if never else 21)
        ax.hist(_never_bin(r, top), bins=bins, color="gray", alpha=0.5, label="real")
        for kind, f in forecasts.items():
            v = _never_bin(np.asarray(f[o.name], np.float64), top)
            label = MODEL_NAMES.get(kind, kind)
            if kind in single:
                ax.plot([v[0]], [0], "D", ms=10, color=colors.get(kind), label=label, clip_on=False)
            else:
                ax.hist(v, bins=bins, histtype="step", lw=2, color=colors.get(kind), label=label)
        ax.set(xlabel=f"{o.description} ({o.unit})", ylabel="runs")
        if never:
            ticks = list(np.linspace(0, high, 4)[:-1].round(1)) + [top + width / 2]
            ax.set_xticks(ticks, [f"{t:g}" for t in ticks[:-1]] + ["never"])
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=120, format="png"))
    plt.close(fig)
    return path


def uncertain_text(ev: Evaluation) -> str:
    """``17% of instances have a true probability strictly between 5% and 95%``."""
    low, high = UNCERTAIN
    return (
        f"{uncertain_fraction(ev.true_p):.0%} of instances have a true probability strictly "
        f"between {low:.0%} and {high:.0%}"
    )


def assessment_lines(
    model: WorldModel,
    fc: Forecast,
    task: Task,
    standards: Sequence[Standard] = (),
    calibration: Calibration | None = None,
) -> list[str]:
    """What `competency assess` says of one instance's forecasts: the statement (with the
    ensemble's spread), the calibrated probability where the checkpoint has a calibration
    (`competency calibrate`), a low-trust warning where the forecasts leave the model's
    training data or the ensemble's members disagree, each outcome's spread and the
    self-confidence against each standard."""
    said = statements(fc, task.success)[0]
    lines = [str(said)]
    warning = warning_for(model, fc, task.dt, criterion=task.success)
    if calibration is not None:
        lines.append(calibrated_text(calibration, said.probability, flagged=bool(warning)))
    lines += [warning] if warning else []
    for outcome in task.outcomes:
        lines.append(f"{outcome.description}: {spread(values(outcome, fc)[0], outcome.unit)}")
    lines += [assessment_text(values(std.outcome, fc)[0], std) for std in standards]
    return lines


def statement_lines(items: list[InstanceStatements]) -> list[str]:
    """Each model's statement about each instance, then what the real runs did."""
    lines = []
    for item in items:
        lines.append(f"Starting state {item.index}: {state_text(item.s0, item.params)}:")
        lines += [f"  {model_name(k)}: {s}" for k, s in item.models.items()]
        lines.append(
            f"  Real environment: {item.real.text.replace('confidence', 'of runs')}; "
            f"the scored run {'succeeded' if item.succeeded else 'failed'}"
        )
    return lines


def outcome_figure(task: Task, samples: OutcomeSamples, path: Path) -> Path:
    """Figure 5 of one instance's outcome samples (`outcome_histograms`), as ``path``."""
    n_real = len(next(iter(samples.real.values())))
    n = len(next(iter(next(iter(samples.forecasts.values())).values())))
    title = f"{task.name}, instance {samples.instance}: {n_real} real runs, {n} forecasts per model"
    horizon_s = task.horizon * task.dt
    return outcome_histograms(
        task.outcomes, samples.real, samples.forecasts, path, title, horizon_s
    )


def epistemic_text(ev: Evaluation) -> str:
    """``Epistemic share of the forecast variance (...): Recurrent VAE x5 12%`` for the
    ensembles of ``ev``, or ``""``."""
    shares = [
        f"{model_name(k)} {s.epistemic_share:.0%}"
        for k, s in ev.scores.items()
        if s.epistemic_share is not None
    ]
    if not shares:
        return ""
    return (
        "Epistemic share of the forecast variance (the ensemble members' disagreement about "
        "p beyond what drawing each member's forecasts spreads it by, as a share of "
        "p(1 - p), over the instances): " + ", ".join(shares) + "."
    )


def summary_line(ev: Evaluation, suffix: str = "") -> str:
    """``real success rate 61.2%; true probabilities strictly between 5% and 95% for 17% of
    instances``, then ``suffix``."""
    low, high = UNCERTAIN
    text = (
        f"real success rate {ev.outcomes.mean():.1%}; true probabilities strictly between "
        f"{low:.0%} and {high:.0%} for {uncertain_fraction(ev.true_p):.0%} of instances"
    )
    return f"{text}; {suffix}" if suffix else text


def median_lines(task: Task, samples: OutcomeSamples) -> list[str]:
    """Per outcome, the median of the real runs and of each model's forecasts."""
    lines = []
    for o in task.outcomes:
        line = f"  {o.description}: real median {np.median(samples.real[o.name]):.2f}"
        for kind, f in samples.forecasts.items():
            line += f", {model_name(kind)} {np.median(f[o.name]):.2f}"
        lines.append(line + f" {o.unit}")
    return lines


def self_confidence_lines(task: Task, samples: OutcomeSamples) -> list[str]:
    """Per standard of ``task`` (`Task.standards`), the self-confidence of the real runs'
    outcomes and of each model's forecasts against it: how near the models' come to what
    the real runs earn."""
    lines = []
    for text in task.standards:
        std = parse_standard(text, task.outcomes)
        real = _oa(samples.real[std.outcome.name], std)
        line = f"  self-confidence (FaMSeC, -1 to 1) that {std}: real runs {real}"
        for kind, f in samples.forecasts.items():
            line += f", {model_name(kind)} {_oa(f[std.outcome.name], std)}"
        lines.append(line)
    return lines


def _oa(x: np.ndarray, std: Standard) -> str:
    return f"{float(outcome_assessment(x, std)):+.2f}"


def write_report(
    ev: Evaluation, out: str | Path, header: str = "", statements: Sequence[str] = ()
) -> Path:
    """Write ``report.md``, ``calibration.png``, ``true_probabilities.png`` and
    ``results.json`` into the folder ``out``; returns the Markdown file.

    Args:
        header: a paragraph after the title (the command, its seed and device).
        statements: lines of competency statements (`statement_lines`) for their section.
    """
    out = Path(out)
    extra = "## Competency statements\n\n```\n" + "\n".join(statements) + "\n```"
    calibration_plot(ev, out / "calibration.png")
    spread_plot(ev, out / "true_probabilities.png")
    md = "\n\n".join(
        x
        for x in [
            f"# Competency evaluation: {ev.task}",
            header,
            f"Agent `{ev.agent}`; {len(ev.outcomes)} instances, {ev.n_samples} forecasts each, "
            f"{ev.n_real} real rollouts each for the true probability. Real success rate "
            f"{ev.outcomes.mean():.1%}; {uncertain_text(ev)}.",
            f'{RERUN_TEXT} It is the last column, "{TABLE_HEADER[-1]}", with its 95% bootstrap '
            f"interval; the rows below the oracle are paired differences of it. {PAIRED_TEXT}",
            table_markdown(ev),
            epistemic_text(ev),
            "![calibration](calibration.png)\n\n![true probabilities](true_probabilities.png)",
            extra if statements else "",
            "Wall time: " + ", ".join(f"{k} {v:.1f} s" for k, v in ev.seconds.items()),
        ]
        if x
    )
    write_results(ev, out / "results.json")
    return atomic_write(out / "report.md", lambda tmp: tmp.write_text(md + "\n"))


def results(ev: Evaluation) -> dict[str, object]:
    """The raw numbers of ``ev`` for ``results.json``: sizes, the oracle, each model's Brier
    (against the scored run and the R re-runs, with intervals), ECE, and the paired
    differences ``RVAE - other``."""
    reruns = rerun_scores(ev)
    intervals = {k: bootstrap_interval(v) for k, v in reruns.items()}

    def paired(per_instance: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
        return {
            k: {"mean": d.mean, "low": d.low, "high": d.high}
            for k, d in paired_differences(per_instance, ev.scores).items()
        }

    return {
        "task": ev.task,
        "agent": ev.agent,
        "n_instances": len(ev.outcomes),
        "n_samples": ev.n_samples,
        "n_real": ev.n_real,
        "oracle": ev.oracle,
        "success_rate": float(ev.outcomes.mean()),
        "middle_fraction": uncertain_fraction(ev.true_p),
        "models": {
            k: {
                "brier": s.brier,
                "interval": list(s.brier_interval),
                "ece": s.ece,
                "seconds": s.seconds,
                "rerun_brier": float(reruns[k].mean()),
                "rerun_interval": list(intervals[k]),
                "epistemic_share": s.epistemic_share,
            }
            for k, s in ev.scores.items()
        },
        "paired": {
            "description": f"{REFERENCE} minus each other model, per instance: the mean and "
            "its 95% paired bootstrap interval (low, high)",
            "reference": REFERENCE,
            "rerun_brier": paired(reruns),
            "brier": paired(scored_errors(ev)),
        },
        "seconds": ev.seconds,
    }


def write_results(ev: Evaluation, path: Path) -> Path:
    """``results.json`` of ``ev`` (`results`), as `competency evaluate` and `competency
    reproduce` (per variant) write it."""
    text = json.dumps(results(ev), indent=2)
    return atomic_write(path, lambda tmp: tmp.write_text(text))
