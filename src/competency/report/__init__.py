"""Reports of an evaluation: a Markdown table, a calibration plot, the spread of the true
probabilities, and the raw numbers as JSON (for people: nothing reads it back).

A pure renderer: every number it shows is computed once elsewhere (the scores by
`competency.evaluate`, the re-run Briers, bootstrap intervals and paired differences by
`competency.evaluate.statistics` from `competency.metrics`, the statements by
`competency.experiment`), and every sentence is rendered once from those numbers."""

from __future__ import annotations

import base64
import html
import json
import re
from collections.abc import Iterable, Sequence
from pathlib import Path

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
    REFERENCE,
    UNCERTAIN,
    Evaluation,
    Statistics,
    calibration_bins,
    rerun_scores,
    scored_errors,
    statistics,
    uncertain_fraction,
)
from competency.experiment import InstanceStatements, OutcomeSamples  # noqa: E402
from competency.metrics import Paired, paired_differences  # noqa: E402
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

__all__ = [  # the statistics as they were importable from here (`competency.evaluate`)
    "COLUMNS",
    "MODEL_NAMES",
    "REFERENCE",
    "Paired",
    "Statistics",
    "paired_differences",
    "rerun_scores",
    "scored_errors",
    "statistics",
]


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


def paired_cell(d: Paired, digits: int = 3, bold: bool = False) -> str:
    """``+0.004 [-0.002, +0.010]``, followed by the verdict (and in Markdown bold) where
    the interval excludes 0."""
    text = f"{d.mean:+.{digits}f} [{d.low:+.{digits}f}, {d.high:+.{digits}f}]"
    if not d.verdict:
        return text
    return f"**{text}** {d.verdict}" if bold else f"{text} {d.verdict}"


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
    stats = statistics(ev)
    rows = []
    for r in ev.table():
        kind = str(r["model"])
        if r["low"] is None:
            rows.append([model_name(kind), f"{r['brier']:.4f}", "", "", "", f"{r['brier']:.4f}"])
        else:
            rb = stats.rerun_brier[kind]
            rows.append(
                [
                    model_name(kind),
                    f"{r['brier']:.4f}",
                    f"{r['low']:.4f}-{r['high']:.4f}",
                    f"{r['ece']:.3f}",
                    f"{r['seconds']:.1f}",
                    f"{rb.mean:.4f} [{rb.low:.4f}-{rb.high:.4f}]",
                ]
            )
    for d in stats.paired_rerun.values():
        rows.append([paired_label(d.a, d.b), "", "", "", "", paired_cell(d, 4, bold)])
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
    """Reliability diagram of every model (paper Figure 4), one small panel per model side
    by side on shared axes, read at a glance: per bin of forecasts, the observed frequency
    of success in the scored runs with its 95% Wilson interval and a marker whose area grows
    with the bin's instances, and (dashed) the frequency in the R re-runs, far less noisy;
    beneath each, the instances per bin, each bar labelled with its count."""
    scores = list(ev.scores.values())
    n = max(1, len(scores))
    fig, axes = plt.subplots(
        2,
        n,
        figsize=(0.6 + 2.7 * n, 4.6),
        sharex=True,
        sharey="row",
        squeeze=False,
        gridspec_kw={"height_ratios": [3, 1]},
    )
    edges = np.linspace(0, 1, CALIBRATION_BINS + 1)
    centres = (edges[:-1] + edges[1:]) / 2
    top = max((np.histogram(s.probabilities, edges)[0].max() for s in scores), default=1)
    for i, s in enumerate(scores):
        ax, counts = axes[0, i], axes[1, i]
        ax.plot([0, 1], [0, 1], "k-", lw=0.8)
        bins = calibration_bins(s.probabilities, ev.outcomes, ev.true_successes, ev.n_real)
        error = np.stack([bins.frequency - bins.low, bins.high - bins.frequency])
        ax.errorbar(bins.forecast, bins.frequency, error, color="C0", lw=1, capsize=2, ls="none")
        ax.scatter(
            bins.forecast,
            bins.frequency,
            s=10 + 90 * bins.count / bins.count.max(),
            color="C0",
            zorder=3,
        )
        ax.plot(bins.forecast, bins.rerun_frequency, "--", color="C1", lw=1.5)
        ax.set_title(f"{model_name(s.model)}\nBrier {s.brier:.3f}, ECE {s.ece:.3f}", fontsize=9)
        ax.set(xlim=(0, 1), ylim=(-0.02, 1.02))
        hist = np.histogram(s.probabilities, edges)[0]
        counts.bar(centres, hist, width=1 / CALIBRATION_BINS, color="C0", alpha=0.5)
        for c, k in zip(centres, hist, strict=True):
            if k:
                counts.annotate(str(k), (c, k), ha="center", va="bottom", fontsize=6)
        counts.set_ylim(0, 1.3 * top)
        counts.set_xlabel("forecast P(success)", fontsize=8)
    axes[0, 0].set_ylabel("observed frequency", fontsize=8)
    axes[1, 0].set_ylabel("instances", fontsize=8)
    axes[0, 0].plot([], [], "o", color="C0", label="scored runs, 95% Wilson")
    axes[0, 0].plot([], [], "--", color="C1", label=f"the {ev.n_real} re-runs")
    axes[0, 0].legend(loc="lower right", fontsize=6)
    fig.suptitle(f"Calibration: {ev.task}", fontsize=10)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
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


def statement_lines(items: list[InstanceStatements], by_seed: bool = False) -> list[str]:
    """Each model's statement about each instance (headed by its starting state, or
    ``by_seed`` by its reset seed), then what the real runs did."""
    lines = []
    for item in items:
        if by_seed:
            lines.append(f"Instance {item.seed}:")
        else:
            lines.append(f"Starting state {item.index}: {state_text(item.s0, item.params)}:")
        lines += [f"  {model_name(k)}: {s}" for k, s in item.models.items()]
        lines.append(
            f"  Real environment: {item.real}; "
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
    ev: Evaluation,
    out: str | Path,
    header: str = "",
    statements: Sequence[str] = (),
    sections: Sequence[str] = (),
) -> Path:
    """Write ``report.md``, the same as one self-contained ``report.html``,
    ``calibration.png``, ``true_probabilities.png`` and ``results.json`` into the folder
    ``out``; returns the Markdown file.

    Args:
        header: a paragraph after the title (the command, its seed and device).
        statements: lines of competency statements (`statement_lines`) for their section.
        sections: Markdown sections of their own after the statements (the map, monitored
            runs and the agents compared: `competency.report.where`).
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
            *sections,
            "Wall time: " + ", ".join(f"{k} {v:.1f} s" for k, v in ev.seconds.items()),
        ]
        if x
    )
    write_results(ev, out / "results.json")
    page = html_page(md + "\n", out, f"competency evaluate: {ev.task}")
    atomic_write(out / "report.html", lambda tmp: tmp.write_text(page))
    return atomic_write(out / "report.md", lambda tmp: tmp.write_text(md + "\n"))


def html_page(markdown: str, out: Path, title: str) -> str:
    """A self-contained HTML page titled ``title`` of our own Markdown (tables, images,
    headings, code blocks, paragraphs), the images (PNGs under ``out``) embedded."""
    parts, in_code, table = [], False, []

    def flush_table() -> None:
        if not table:
            return
        cells = [[c.strip() for c in r.strip("|").split("|")] for r in table]
        body = "".join(
            "<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in cells[2:]
        )
        head = "".join(f"<th>{_inline(c)}</th>" for c in cells[0])
        parts.append(f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
        table.clear()

    def _inline(text: str) -> str:
        text = html.escape(text)
        text = re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", text)
        return re.sub(r"`(.+?)`", r"<code>\1</code>", text)

    for line in markdown.splitlines():
        if line.startswith("```"):
            flush_table()
            parts.append("</pre>" if in_code else "<pre>")
            in_code = not in_code
            continue
        if in_code:
            parts.append(html.escape(line))
            continue
        if line.startswith("|"):
            table.append(line)
            continue
        flush_table()
        image = re.fullmatch(r"!\[(.*?)\]\((.+?)\)", line.strip())
        if image:
            data = base64.b64encode((out / image.group(2)).read_bytes()).decode()
            parts.append(
                f'<figure><img alt="{html.escape(image.group(1))}" '
                f'src="data:image/png;base64,{data}"><figcaption>'
                f"{html.escape(image.group(1))}</figcaption></figure>"
            )
        elif line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            parts.append(f"<h{level}>{_inline(line.lstrip('#').strip())}</h{level}>")
        elif line.strip():
            parts.append(f"<p>{_inline(line)}</p>")
    flush_table()
    style = (
        "body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;"
        "padding:4px 8px;text-align:right}td:first-child,th:first-child{text-align:left}"
        "img{max-width:100%;height:auto}figure{display:inline-block;max-width:100%;margin:0.5em;"
        "vertical-align:top}"
        "figcaption{font-size:small;color:#555}pre{background:#f6f6f6;padding:1em;"
        "overflow-x:auto;white-space:pre-wrap}"
    )
    body = "\n".join(parts).replace("<pre>\n", "<pre>").replace("\n</pre>", "</pre>")
    return (
        f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}"
        f"</title><style>{style}</style></head><body>\n{body}\n</body></html>\n"
    )


def results(ev: Evaluation) -> dict[str, object]:
    """The raw numbers of ``ev`` for ``results.json``: sizes, the oracle, each model's Brier
    (against the scored run and the R re-runs, with intervals), ECE, and the paired
    differences ``RVAE - other``."""
    stats = statistics(ev)

    def paired(diffs: dict[str, Paired]) -> dict[str, dict[str, float]]:
        return {k: {"mean": d.mean, "low": d.low, "high": d.high} for k, d in diffs.items()}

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
                "rerun_brier": stats.rerun_brier[k].mean,
                "rerun_interval": [stats.rerun_brier[k].low, stats.rerun_brier[k].high],
                "epistemic_share": s.epistemic_share,
            }
            for k, s in ev.scores.items()
        },
        "paired": {
            "description": f"{REFERENCE} minus each other model, per instance: the mean and "
            "its 95% paired bootstrap interval (low, high)",
            "reference": stats.reference,
            "rerun_brier": paired(stats.paired_rerun),
            "brier": paired(stats.paired_scored),
        },
        "seconds": ev.seconds,
    }


def write_results(ev: Evaluation, path: Path) -> Path:
    """``results.json`` of ``ev`` (`results`), as `competency evaluate` and `competency
    reproduce` (per variant) write it."""
    text = json.dumps(results(ev), indent=2)
    return atomic_write(path, lambda tmp: tmp.write_text(text))
