"""The report's sections of where, when and which (`competency.overview`): the map, a
monitored run and the agents compared, as Markdown with their figures beside it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from competency.overview import Overview
from competency.report.maps import map_figure, samples_text
from competency.report.monitor import monitor_figure
from competency.tasks import Task


def overview_sections(ov: Overview, task: Task, out: Path) -> list[str]:
    """Markdown sections for ``ov``, writing ``map.png`` and ``monitor.png`` into ``out``."""
    sections = []
    if ov.map is not None:
        m = ov.map
        map_figure(m, out / "map.png")
        rules = [f"- {r.text()}" for r in m.rules]
        checks = [
            f"- real check at ({c.x:.3g}, {c.y:.3g}): {c.successes}/{c.runs} "
            f"({100 * c.low:.0f}-{100 * c.high:.0f}%), forecast {c.forecast:.0%}"
            for c in m.checks
        ]
        parts = [
            "## Where the agent is competent",
            f"The {m.model}'s P(success) over {m.x_name} and {m.y_name} ({len(m.x)} x "
            f"{len(m.y)} cells, {samples_text(m)}, the other dims drawn from the "
            f"start distribution); {m.flagged.mean():.0%} of the cells low trust (hatched). "
            "Rules from a depth-2 tree on the forecasts, and real checks:",
            "\n".join(rules + checks),
            f"{ov.why['checks']}." if "checks" in ov.why else "",
            "![map](map.png)",
        ]
        sections.append("\n\n".join(part for part in parts if part))
    elif "map" in ov.why:
        sections.append(f"## Where the agent is competent\n\n{ov.why['map']}.")
    if ov.threshold is not None:
        t = ov.threshold
        title = f"{task.name}: {ov.model}"
        monitor_figure(ov.watched, t, title, out / "monitor.png")
        lines = [line for i, w in enumerate(ov.watched) for line in
                 [f"run {i + 1}:", *(f"  {x}" for x in w.lines(task.state_names))]]  # fmt: skip
        sections.append(
            "\n\n".join([
                "## Is it still on track? Monitored runs",
                f"The threshold {t.value:.2f} sd is set on {t.runs} successful real runs for "
                f"false alarms on at most {t.alpha:.0%} of successful runs (conformal); at each "
                "alarm P(success) is forecast again from the real state, behind the real path.",
                "```\n" + "\n".join(lines) + "\n```",
                "![monitored runs](monitor.png)",
            ])
        )  # fmt: skip
    elif "monitor" in ov.why:
        sections.append(f"## Is it still on track?\n\nNo monitor here: {ov.why['monitor']}.")
    if ov.comparison is not None:
        c = ov.comparison
        p, B = c.probability, c.successes.shape[1]
        rows = ["| agent | mean P(success) | sent from |", "|---|---|---|"]
        rows += [f"| {name} | {p[g].mean():.1%} | {np.mean(c.choice == g):.0%} of {B} starts |"
                 for g, name in enumerate(c.agents)]  # fmt: skip
        sections.append(
            "\n\n".join([
                "## Which agent to send",
                f"Each agent's P(success) by the {ov.model} from the same {B} starts with the "
                "same forecast seeds; the agent sent from a start has the highest lower "
                "confidence bound. From the first start:",
                "```\n" + "\n".join(c.lines(0)) + "\n```",
                "\n".join(rows),
            ])
        )  # fmt: skip
    elif "compare" in ov.why:
        sections.append(f"## Which agent to send\n\n{ov.why['compare']}.")
    return sections
