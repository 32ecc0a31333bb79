"""The suite's tables (`benchmarks/models.py`): `markdown` of a run, the paper variants'
section from ``--quick`` (`quick_section`, `replace_quick_section`) and the verdicts on
issue 11's and issue 33's targets (`verdict`, `oracle_verdict`, `targets`, `base_share`).
The runs are ``suite_run.py``'s, the command line ``models.py``'s."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from competency.models import ENSEMBLE_NAME
from competency.report import paired_label
from suite_run import INSTANCE_OFFSET, MISS, DataSpec, pairs, spread

QUICK_SECTION = ("<!-- quick variants: start -->", "<!-- quick variants: end -->")
"""Markers around the section filled from ``--quick``, so other tools can replace it."""

# ---------------------------------------------------------------------------------------
# Output


def _b(x: float) -> str:
    return f"{x:.4f}"


def _interval(d: dict[str, float]) -> str:
    return f"{d['mean']:+.4f} [{d['low']:+.4f}, {d['high']:+.4f}]"


def _score_cells(s: dict[str, Any], oracle: float) -> list[str]:
    return [
        f"{_b(s['brier_reruns'])} [{_b(s['brier_reruns_low'])}-{_b(s['brier_reruns_high'])}]",
        f"{s['brier_reruns'] - oracle:+.4f}",
        _b(s["brier_scored"]),
        f"{s['ece_reruns']:.3f}",
    ]


def env_text(env_id: str, kwargs: dict[str, Any]) -> str:
    """The env's id with the Gymnasium arguments it is made with."""
    args = ", ".join(f"{k}={v!r}" for k, v in kwargs.items())
    return f"`{env_id}`" + (f" ({args})" if args else "")


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return lines + ["| " + " | ".join(r) + " |" for r in rows]


def markdown(result: dict[str, Any]) -> str:
    """The report: settings, the rows' ground truth, every score, the paired differences."""
    sz, m = result["sizes"], result["machine"]
    kinds = result["models"]
    lines = [
        "# World-model quality on Gymnasium envs",
        "",
        f"`{result['command']}`",
        "",
        f"- date: {result['date']}",
        f"- machine: {m['cpu_count']} CPUs, {m['torch_threads']} torch threads, "
        f"{m['platform']}, torch {m['torch']}, competency {m['competency']}",
        f"- data: {sz['episodes']} episodes x {sz['collect_horizon']} steps per row of "
        f"{DataSpec(**result.get('data', {})).text()} "
        f"(seed 0); models {', '.join(kinds)} with default configs, {sz['epochs']} epochs; "
        f"training seeds {', '.join(map(str, result['seeds']))}",
        f"- evaluation: {sz['instances']} instances (reset seeds {INSTANCE_OFFSET}+i), "
        f"1 scored real run and R = {sz['reruns']} re-runs each, N = {sz['samples']} forecasts",
        f"- total time: {result['seconds']:.0f} s",
        "",
        "Brier (re-runs): mean over instances of the Brier score against the R re-runs "
        "(`rerun_brier`), with its 95% bootstrap interval; - oracle: its excess over the "
        "oracle's floor; Brier (scored): against the one scored run; ECE: expected calibration "
        "error against the re-run frequencies k / R. Uncertain: share of starts with a true "
        "probability strictly between 5% and 95%. Base rate: the constant forecast of the "
        "re-runs' success rate, scored against the re-runs.",
        "",
        "## Rows",
        "",
    ]
    header = ["row", "env", "hidden factor", "controller", "success criterion", "T"]
    header += ["success", "uncertain", "oracle", "base rate", "factor low / high", "time (s)"]
    body = []
    for r in result["rows"]:
        fc = r["factor_check"]
        check = f"{fc['success_low_factor']:.0%} / {fc['success_high_factor']:.0%}" if fc else "-"
        body.append(
            [
                r["name"],
                env_text(r["env_id"], r.get("env_kwargs", {})),
                r["hidden"],
                r["controller"],
                r["criterion"],
                str(r["horizon"]),
                f"{r['success_reruns']:.0%}",
                f"{r['uncertain']:.0%}",
                _b(r["oracle"]),
                _b(r["base_rate_brier"]),
                check,
                f"{r['seconds']['row']:.0f}",
            ]
        )
    lines += _table(header, body)
    lines += [
        "",
        "Factor low / high: success rate of re-runs whose hidden factor lies below / above "
        "its median (up to 50 instances x 4 re-runs).",
        "",
        "## Scores",
        "",
    ]
    header = ["row", "seed", "model", "Brier (re-runs) [95%]", "- oracle", "Brier (scored)"]
    header += ["ECE", "train (s)", "forecast (s)"]
    body = []
    for r in result["rows"]:
        for run in r["runs"]:
            for kind in kinds:
                s = run["scores"][kind]
                body.append(
                    [r["name"], str(run["seed"]), kind, *_score_cells(s, r["oracle"])]
                    + [f"{s['train_seconds']:.0f}", f"{s['forecast_seconds']:.1f}"]
                )
    lines += _table(header, body)
    trusted = [
        (r, run, kind, run["scores"][kind])
        for r in result["rows"]
        for run in r["runs"]
        for kind in kinds
        if "misses" in run["scores"].get(kind, {})
    ]
    if trusted:
        lines += [
            "",
            "## Trust",
            "",
            f"Misses: instances whose forecast probability is more than {MISS} from the "
            "re-runs' frequency; AUROC: of the trust score (`competency.trust.trust`, which "
            "reads each forecast up to where the data say an episode ends) for picking them "
            "out (- where none miss); warned: the share of instances the low-trust warning "
            "flags, and how many of those miss; ended: the share of the checked forecasts "
            "that trust sees end, and that the env's own rule ends; risk: the AUROC of "
            "`Trust.risk`, the forecast's own f (1 - f) (earlier runs: spread, the same); "
            "disagreement: of an ensemble's members'. Held at the "
            "end: the trust of the same forecasts held from the state at which the env's rule "
            "would end the episode (`ended`), as a real run is padded (the outcomes are the "
            "same; rows whose env ends none show -).",
            "",
        ]
        header = ["row", "seed", "model", "misses", "trust AUROC", "warned", "warned misses"]
        header += ["ended: trust / rule", "risk AUROC", "disagreement AUROC"]
        header += ["held: AUROC", "held: warned", "held: warned misses"]

        def share(x: float | None) -> str:
            return "-" if x is None else f"{x:.0%}"

        def value(x: float | None) -> str:
            return "-" if x is None else f"{x:.3f}"

        def more(s: dict[str, Any]) -> list[str]:
            ended = f"{share(s.get('trust_ended'))} / {share(s.get('rule_ended'))}"
            risk = s.get("risk_auroc", s.get("spread_auroc"))  # an earlier run's name of it
            return [ended, value(risk), value(s.get("disagree_auroc"))]

        def cells(s: dict[str, Any], suffix: str) -> list[str]:
            if f"warned{suffix}" not in s:
                return ["-", "-", "-"]
            auroc = s[f"trust_auroc{suffix}"]
            return ["-" if auroc is None else f"{auroc:.3f}", f"{s[f'warned{suffix}']:.0%}"] + [
                str(s[f"warned_misses{suffix}"])
            ]

        body = [
            [r["name"], str(run["seed"]), kind, str(s["misses"])]
            + cells(s, "")
            + more(s)
            + cells(s, "_ended")
            for r, run, kind, s in trusted
        ]
        lines += _table(header, body)
    diffs = pairs(kinds)
    if diffs:
        lines += [
            "",
            "## Paired differences",
            "",
            "Mean per-instance difference of the Brier score against the re-runs, with its "
            "paired bootstrap 95% interval (`paired_interval`); below 0: the RVAE is better.",
            "",
        ]
        header = ["row", "seed", *[paired_label(a, b) for a, b in diffs]]
        body = [
            [r["name"], str(run["seed"])] + [_interval(run["paired"][f"{a}-{b}"]) for a, b in diffs]
            for r in result["rows"]
            for run in r["runs"]
        ]
        lines += _table(header, body)
    if len(result["seeds"]) > 1:
        lines += ["", "## Spread over training seeds", "", "Brier (re-runs): mean [min-max].", ""]
        header = ["row", *kinds]
        body = []
        for r in result["rows"]:
            cells = [r["name"]]
            for kind in kinds:
                mean, low, high = spread(r, kind)
                cells.append(f"{_b(mean)} [{_b(low)}-{_b(high)}]")
            body.append(cells)
        lines += _table(header, body)
    lines += targets(result["rows"], [])
    lines += ["", "## Paper variants from `competency reproduce --preset quick`", ""]
    lines += quick_section(result.get("quick"))
    return "\n".join(lines) + "\n"


def quick_section(quick: dict[str, Any] | None) -> list[str]:
    """The paper variants' section of the table, between its markers (`QUICK_SECTION`):
    their scores, paired differences and targets, a variant once per folder it came from
    (the quick run at its N, and the same checkpoints forecast again at a larger N)."""
    lines = [QUICK_SECTION[0]]
    if quick is None:
        lines.append("Not filled: run with `--quick DIR`, DIR the `--out` of that command.")
        return [*lines, QUICK_SECTION[1]]
    folders = ", ".join(f"`{f}`" for f in quick.get("folders") or [quick["folder"]])
    made = f" (`{quick['command']}`)" if quick.get("command") else ""
    lines += [f"From {folders}{made}. {quick['note']}".rstrip(), ""]
    variants = quick["variants"]
    if variants:
        header = ["variant", "agent", "B x R, N", "success", "uncertain", "oracle", "base rate"]
        header += ["model", "Brier (re-runs) [95%]", "- oracle", "Brier (scored)", "ECE"]
        body = []
        for v in variants:
            for kind, s in v["scores"].items():
                body.append(
                    [
                        v["name"],
                        v["agent"],
                        f"{v['instances']} x {v['reruns']}, {v['samples']}",
                        f"{v['success_reruns']:.0%}",
                        f"{v['uncertain']:.0%}",
                        _b(v["oracle"]),
                        _b(v["base_rate_brier"]),
                        kind,
                        *_score_cells(s, v["oracle"]),
                    ]
                )
        lines += _table(header, body)
        names = sorted({name for v in variants for name in v["paired"]})
        if names:
            lines += [""]
            header = ["variant", "N", *[n.upper().replace("-", " - ", 1) for n in names]]
            body = [
                [v["name"], str(v["samples"])]
                + [_interval(v["paired"][n]) if n in v["paired"] else "-" for n in names]
                for v in variants
            ]
            lines += _table(header, body)
        lines += targets([], variants)
    return [*lines, QUICK_SECTION[1]]


def replace_quick_section(text: str, quick: dict[str, Any]) -> str:
    """``text`` (a table this script wrote) with its paper variants' section made anew
    from ``quick``, the rest as it was."""
    start, end = (text.find(marker) for marker in QUICK_SECTION)
    if start < 0 or end < start:
        raise SystemExit("--replace-quick: --out holds no section between the quick markers")
    section = "\n".join(quick_section(quick))
    return text[:start] + section + text[end + len(QUICK_SECTION[1]) :]


HIDDEN_VARIANTS = ("cartpole-stochastic", "pusher-stochastic", "pusher-partially-observable")
"""The paper variants with a hidden per-episode factor."""

TOLERANCE = 0.005
"""Where there is no hidden factor, the RVAE may trail the best baseline by this much."""

ORACLE_GAP = {"pusher-partially-observable": 0.027}
"""Paper variants whose target also bounds the RVAE's excess over the oracle's floor (issue
11: half the 0.054 it had on the partially observable Pusher)."""


def verdict(scores: dict[str, Any], paired: dict[str, Any], hidden: bool) -> tuple[str, str]:
    """The RVAE's gap to the best baseline (Brier against the re-runs; an ensemble of RVAEs
    is no baseline) and whether the row meets its target: without a hidden factor, at most
    `TOLERANCE` above the best baseline; with one, below every baseline, with the paired
    interval of RVAE - MLP below 0."""
    others = {
        k: v["brier_reruns"] for k, v in scores.items() if k != "rvae" and k != "rvae-paper"
        and not (ENSEMBLE_NAME.match(k) and ENSEMBLE_NAME.match(k)["kind"] == "rvae")
    }  # fmt: skip
    if "rvae" not in scores or not others:
        return "-", "-"
    gap = scores["rvae"]["brier_reruns"] - min(others.values())
    if not hidden:
        return f"{gap:+.4f}", "yes" if gap <= TOLERANCE else "no"
    mlp = paired.get("rvae-mlp")
    below = mlp is not None and mlp["high"] < 0
    return f"{gap:+.4f}", "yes" if gap < 0 and below else "no"


def oracle_verdict(variant: dict[str, Any], ok: str) -> str:
    """``ok`` with `ORACLE_GAP`'s clause for ``variant`` applied, the excess said."""
    limit = ORACLE_GAP.get(variant["name"])
    if limit is None or "rvae" not in variant["scores"] or ok == "-":
        return ok
    excess = variant["scores"]["rvae"]["brier_reruns"] - variant["oracle"]
    met = "yes" if ok == "yes" and excess <= limit else "no"
    return f"{met} (RVAE - oracle {excess:.4f}, target <= {limit})"


def targets(rows: Sequence[dict[str, Any]], variants: Sequence[dict[str, Any]]) -> list[str]:
    """The table of every row's (or paper variant's) verdict."""
    lines = [
        "",
        "## Targets"
        if rows
        else "Targets (as above; "
        + "; ".join(f"{k} also RVAE - oracle <= {v}" for k, v in ORACLE_GAP.items())
        + "):",
        "",
    ]
    if rows:
        lines += [
            f"Gap: the RVAE's Brier against the re-runs minus the best baseline's (the MLP, "
            f"the RNN; not an ensemble of RVAEs). Target without a hidden factor: gap <= "
            f"{TOLERANCE}; with one: gap < 0 and the paired interval of RVAE - MLP entirely "
            "below 0. Of base - oracle: (base rate - RVAE) / (base rate - oracle), the share "
            f"of the constant forecast's excess over the oracle the RVAE removes (issue 33 "
            f"asks >= {BASE_SHARE} on the falling rows).",
            "",
        ]
    body = []
    for r in rows:
        hidden = r["hidden"] != "none"
        for run in r["runs"]:
            gap, ok = verdict(run["scores"], run["paired"], hidden)
            mlp = run["paired"].get("rvae-mlp")
            body.append(
                [r["name"], str(run["seed"]), "yes" if hidden else "no", gap]
                + [_interval(mlp) if mlp else "-", ok, base_share(r, run["scores"])]
            )
    for v in variants:
        hidden = v["name"] in HIDDEN_VARIANTS
        gap, ok = verdict(v["scores"], v["paired"], hidden)
        ok = oracle_verdict(v, ok)
        mlp = v["paired"].get("rvae-mlp")
        name = f"{v['name']} (N = {v['samples']})"
        body.append(
            [name, "0", "yes" if hidden else "no", gap, _interval(mlp) if mlp else "-", ok]
            + [base_share(v, v["scores"])]
        )
    header = ["row", "seed", "hidden factor", "gap", "RVAE - MLP [95%]", "target met"]
    return lines + _table([*header, "of base - oracle"], body)


BASE_SHARE = 0.5
"""Issue 33's bar on the falling rows: the RVAE closes at least half the gap between the
constant base-rate forecast and the oracle, (base - RVAE) / (base - oracle) >= 0.5."""


def base_share(row: dict[str, Any], scores: dict[str, Any]) -> str:
    """How much of the gap from the base rate's Brier to the oracle's the RVAE closes
    (`BASE_SHARE`): 1 at the oracle, 0 no better than a constant, below 0 worse."""
    if "rvae" not in scores or row["base_rate_brier"] - row["oracle"] <= 1e-9:
        return "-"
    share = (row["base_rate_brier"] - scores["rvae"]["brier_reruns"]) / (
        row["base_rate_brier"] - row["oracle"]
    )
    return f"{share:.2f}"
