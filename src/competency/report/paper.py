"""The report of `competency.reproduce`: the paper's tables per environment (Brier with a
95% bootstrap interval and the oracle's floor, the same against the R re-runs, the paired
differences RVAE - other with their 95% paired intervals, ECE, Murphy's decomposition), its
figures (calibration per variant, outcome histograms, spread of true probabilities), competency
statements next to what happened, and how long each stage took. One Markdown summary with
PNGs beside it, and one self-contained HTML file with the same content (figures embedded).
"""

from __future__ import annotations

import platform
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from competency._io import atomic_write
from competency.evaluate import REFERENCE, statistics
from competency.experiment import VariantResult, stored_statements
from competency.metrics import mean_interval, paired_differences
from competency.presets import Preset
from competency.report import (
    COLUMNS,
    PAIRED_TEXT,
    RERUN_TEXT,
    calibration_plot,
    html_page,
    model_name,
    model_order,
    outcome_figure,
    paired_cell,
    paired_label,
    self_confidence_lines,
    spread_plot,
    statement_lines,
    uncertain_text,
    write_results,
)
from competency.stages import Stages
from competency.tasks import ENVIRONMENTS
from competency.version import __version__


class EnvTables(NamedTuple):
    """The tables of one environment, each a header row then one row per variant."""

    brier: list[list[str]]
    """Brier [95% bootstrap interval], lowest in bold; the oracle; an average row."""
    rerun: list[list[str]]
    """The same against the R re-runs (`rerun_brier`)."""
    paired_rerun: list[list[str]]
    """RVAE - other of the Brier against the re-runs [95% paired interval]."""
    paired_brier: list[list[str]]
    """RVAE - other of the Brier against the scored run [95% paired interval]."""
    ece: list[list[str]]
    decomposition: list[list[str]]
    """Reliability / resolution / uncertainty."""


def _env_tables(results: dict[str, VariantResult], env: str, variants: list[str]) -> EnvTables:
    """The tables of one environment; a column per kind of `COLUMNS`, then any other kind
    scored, with "-" where a variant lacks that model."""
    evs = [results[v].evaluation for v in variants]
    columns = model_order([*COLUMNS, *(k for ev in evs for k in ev.scores)])
    others = [k for k in columns if k != REFERENCE]
    head = ["variant", *(model_name(k) for k in columns), "Oracle (floor)"]
    paired_head = ["variant", *(paired_label(REFERENCE, k) for k in others)]
    brier, ece, dec, rerun = [head], [head[:-1]], [head[:-1]], [head]
    paired_rerun, paired_brier = [paired_head], [paired_head[:]]
    pooled: dict[str, list[np.ndarray]] = {k: [] for k in columns}
    oracle = []
    for v, ev in zip(variants, evs, strict=True):
        row, row_ece, row_dec, row_rerun = [v], [v], [v], [v]
        stats = statistics(ev)
        best = min((s.brier for s in ev.scores.values()), default=None)
        best_rerun = min((x.mean for x in stats.rerun_brier.values()), default=None)
        for k in columns:
            s = ev.scores.get(k)
            if s is None:
                row += ["-"]
                row_ece += ["-"]
                row_dec += ["-"]
                row_rerun += ["-"]
                continue
            rb = stats.rerun_brier[k]
            cell = f"{rb.mean:.3f} [{rb.low:.3f}-{rb.high:.3f}]"
            row_rerun.append(f"**{cell}**" if rb.mean == best_rerun else cell)
            cell = f"{s.brier:.3f} [{s.brier_interval[0]:.3f}-{s.brier_interval[1]:.3f}]"
            row.append(f"**{cell}**" if s.brier == best else cell)
            share = s.epistemic_share
            row_ece.append(
                f"{s.ece:.3f}" + (f" ({share:.0%} epistemic)" if share is not None else "")
            )
            rel, res, unc = s.decomposition
            row_dec.append(f"{rel:.3f} / {res:.3f} / {unc:.3f}")
            pooled[k].append(stats.scored[k])
        for table, per_instance in ((paired_rerun, stats.rerun), (paired_brier, stats.scored)):
            diffs = paired_differences(per_instance, others, REFERENCE)
            cells = (paired_cell(diffs[k], bold=True) if k in diffs else "-" for k in others)
            table.append([v, *cells])
        row.append(f"{ev.oracle:.3f}")
        row_rerun.append(f"{ev.oracle:.3f}")
        oracle.append(ev.oracle)
        brier.append(row)
        rerun.append(row_rerun)
        ece.append(row_ece)
        dec.append(row_dec)
    if len(variants) > 1:
        avg = [f"{env} average"]
        for k in columns:
            if len(pooled[k]) == len(variants):
                m = mean_interval(np.concatenate(pooled[k]))
                avg.append(f"{m.mean:.3f} [{m.low:.3f}-{m.high:.3f}]")
            else:
                avg.append("-")
        avg.append(f"{np.mean(oracle):.3f}")
        brier.append(avg)
    return EnvTables(brier, rerun, paired_rerun, paired_brier, ece, dec)


def _markdown_table(rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(rows[0]) + " |", "|---" * len(rows[0]) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows[1:]]
    return "\n".join(lines)


def write_paper_report(
    results: dict[str, VariantResult],
    out: Path,
    preset: Preset,
    seed: int,
    device: torch.device,
    command: str,
    wall: float,
    stages: Stages,
) -> Path:
    """Write ``report.md``, ``report.html`` and the figures under ``out``; returns the
    Markdown file."""
    machine = {
        "cpu": f"{platform.machine()}, {torch.get_num_threads()} torch threads",
        "cuda": torch.cuda.get_device_name(device) if device.type == "cuda" else "",
    }.get(device.type, device.type)
    done = len(stages.ran)
    total = sum(stages.seconds.values())
    md = [
        "# Competency assessment: the paper's experiments",
        f"Command: `{command or 'competency reproduce'}`; preset `{preset.name}`, seed {seed}, "
        f"competency {__version__}, device {device} ({machine}). The stages took {total:.0f} s "
        f"in all ({total / 60:.1f} min: what a run from scratch takes, setup aside); this "
        f"invocation ran {done} of them and reused {len(stages.skipped)} in {wall:.0f} s.",
        f"Sizes: {preset.n_episodes} random-action episodes x {preset.collect_horizon} steps "
        f"per variant; {preset.n_instances} instances, N = {preset.n_samples} forecasts and "
        f"R = {preset.n_real} real rollouts per instance; agent: "
        f"{preset.agent or 'the task default'}; planner M = {preset.mpc.candidates}, "
        f"H = {preset.mpc.horizon}.",
        "Each cell: Brier score [95% bootstrap interval over instances]; lowest in bold. The "
        "oracle is the floor: the mean over instances of an unbiased estimate of p(1 - p) "
        "from the R real rollouts.",
    ]
    paper = {v for vs in ENVIRONMENTS.values() for v in vs}
    groups = {**ENVIRONMENTS, **{v: (v,) for v in results if v not in paper}}
    for env, variants in groups.items():
        variants = [v for v in variants if v in results]
        if not variants:
            continue
        tables = _env_tables(results, env, variants)
        md += [
            f"## {env}",
            f"### Brier score ({env})",
            _markdown_table(tables.brier),
            "### Brier score against the R real re-runs",
            RERUN_TEXT,
            _markdown_table(tables.rerun),
            "### Paired differences of the Brier against the R re-runs",
            PAIRED_TEXT,
            _markdown_table(tables.paired_rerun),
            "### Paired differences of the Brier against the scored run",
            "The same differences on the Brier against each instance's one scored run (the "
            "first table): noisier, one outcome per instance instead of R.",
            _markdown_table(tables.paired_brier),
            "### Expected calibration error (10 bins)",
            "An ensemble's cell also gives its epistemic share: the members' disagreement "
            "about p beyond their sampling noise, as a share of the forecasts' variance "
            "p(1 - p), over the instances.",
            _markdown_table(tables.ece),
            "### Brier decomposition: reliability / resolution / uncertainty",
            _markdown_table(tables.decomposition),
        ]
        for v in variants:
            r = results[v]
            ev = r.evaluation
            calibration_plot(ev, out / v / "calibration.png")
            spread_plot(ev, out / v / "true_probabilities.png")
            write_results(ev, out / v / "results.json")
            md += [
                f"### {v}",
                f"Real success rate {ev.outcomes.mean():.1%}; {uncertain_text(ev)}. Stage "
                "times: " + ", ".join(f"{k} {t:.0f} s" for k, t in ev.seconds.items()) + ".",
                f"![calibration {v}]({v}/calibration.png)",
                f"![true probabilities {v}]({v}/true_probabilities.png)",
            ]
            if r.outcomes is not None:
                figure = outcome_figure(r.setup.task, r.outcomes, out / v / "outcomes.png")
                md.append(f"![outcomes {v}]({v}/{figure.name})")
                confidence = self_confidence_lines(r.setup.task, r.outcomes)
                md += ["```\n" + "\n".join(confidence) + "\n```"] if confidence else []
            said = stored_statements(ev, 2, r.setup.task.success.description)
            lines = statement_lines(said, by_seed=True)
            md.append("```\n" + "\n".join(lines) + "\n```")
    text = "\n\n".join(md) + "\n"
    path = atomic_write(out / "report.md", lambda tmp: tmp.write_text(text))
    page = html_page(text, out, "competency reproduce")
    atomic_write(out / "report.html", lambda tmp: tmp.write_text(page))
    return path
