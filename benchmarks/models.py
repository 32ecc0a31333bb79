"""Model-quality benchmark: one training recipe for every world model on Gymnasium's envs.

Each row is a Gymnasium env as it ships (made with at most documented ``gym.make``
arguments, `Row.env_kwargs`, and maybe a wrapper that adds a hidden per-episode factor, never
shown in the observation), an imperfect controller written here as a batched torch policy
with its own Gaussian action noise, a success criterion and a horizon. The criterion is
decided where the random-action data reaches (MountainCar's flag, which that data never
nears, is not asked for), and the starts differ in their true probability. Per row:

1. Random-action data from `competency.collect`, the same sizes for every row.
2. Every model kind of ``--models`` made by `competency.make_model` with its default
   config and trained by `competency.train` (``--epochs``), once per training seed.
3. Ground truth through the library: instance ``i`` is the reset seed ``10^6 + i``; one
   scored real rollout each (`competency.rollout`), and R re-runs from the same starting
   state with fresh hidden draws (`competency.evaluate.real_successes`, which restarts the
   env from the simulator snapshot that `competency.envs.GymBatch` records at reset).
4. N forecasts per instance with the controller in the loop (`competency.forecast`).

Scores per row and model: the Brier score against the R re-runs (`competency.rerun_brier`,
far less noisy than against the one scored run, and floored by the oracle), its 95%
bootstrap interval, the Brier score against the scored run, the expected calibration
error against the re-run frequencies k / R, the oracle's floor (`competency.oracle_brier`),
the Brier score of the constant base-rate forecast (the rate of the same instances' re-runs),
and paired bootstrap intervals of the per-instance differences RVAE - MLP and RVAE - RNN
(`competency.paired_interval`): an interval entirely below 0 means the RVAE is measurably
better on that row. Each row also reports its success rate and the share of uncertain
starts (a true probability strictly between 5% and 95%), and a hidden-factor row the success
rate of the re-runs whose factor lies below and above its median (the wrappers draw from
their reset seed, so the suite knows each run's factor without looking inside the env).

The data, the instances and their ground truth are fixed (seed 0); ``--seeds`` varies the
models' initial weights, training and forecast sampling, and the tables give each seed's
numbers and the spread across seeds.

The rows ``idpend``, ``hopper``, ``hopper-noise`` and ``walker`` are robots that fall
(issue 33): MuJoCo envs whose episodes end where they fall, a few steps into random actions
(InvertedDoublePendulum's average 6 steps, Hopper's and Walker2d's about 22), and whose
success is not falling by the env's own rule; `Row.ends` holds that rule, and the trust
check is also made on the forecasts held where the env would end them (`ended`).
``--data agent:NOISE[:MIX]`` trains every model on episodes of the row's own agent with
exploration noise (`competency.collect` with ``policy=``), a share MIX of them random
actions, instead of random actions alone. Every model's trust warning is checked against
the instances it misses (`trust_check`).

Run ``python benchmarks/models.py`` (all rows, rvae, mlp and rnn, seed 0): about half an
hour on a 2-core CPU for the first seven rows, most of it training (each further training
seed adds most of that again); ``--size tiny`` runs in seconds. Writes a Markdown table to
``--out`` and, with ``--json``, every number including the per-instance probabilities.
``--quick DIR`` adds the same scores for the variants of ``competency reproduce --preset
quick --out DIR`` (each variant's ground truth and forecasts, `competency.experiment.stored_run`).
The rows live in ``suite_rows.py`` and the pipeline in ``suite_run.py``, beside this script;
this one holds the tables, the verdicts, the merging and the command line.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import shlex
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

import competency as cp
from competency._io import atomic_write
from competency.models import ENSEMBLE_NAME
from competency.report import paired_label

QUICK_SECTION = ("<!-- quick variants: start -->", "<!-- quick variants: end -->")
"""Markers around the section filled from ``--quick``, so other tools can replace it."""


sys.path.insert(0, str(Path(__file__).resolve().parent))  # suite_rows.py, beside this script
from suite_rows import (  # noqa: E402  (HEALTHY, SPEED, HiddenActionNoise: read as models.X)
    HEALTHY,  # noqa: F401
    ROWS,
    SPEED,  # noqa: F401
    HiddenActionNoise,  # noqa: F401
)
from suite_run import (  # noqa: E402
    INSTANCE_OFFSET,
    MAX_ENVS,
    MISS,
    SIZES,
    UNCERTAIN,  # noqa: F401
    DataSpec,
    Sizes,
    ended,  # noqa: F401
    ground_truth,  # noqa: F401
    log,
    paired,
    pairs,
    rerun_successes,  # noqa: F401
    run_row,
    scores,
    spread,
    truth_summary,
)

# ---------------------------------------------------------------------------------------
# --quick: the paper variants of `competency reproduce`


def quick_variants(folder: Path) -> tuple[list[dict[str, Any]], str]:
    """The scores of every variant of a ``competency reproduce`` output ``folder`` that
    holds its ground truth and forecasts, and a note on what could not be read."""
    from competency.experiment import stored_run
    from competency.store import load_truth

    found, missing = [], []
    for meta in sorted(folder.glob("*/run.json")):
        run = stored_run(meta.parent)
        if not run.truth.exists() or not run.forecasts:
            missing.append(meta.parent.name)
            continue
        ev = load_truth(run.truth)
        o, k, R = ev.outcomes, ev.true_successes, ev.n_real
        kinds = sorted(run.forecasts)
        probabilities = {
            kind: np.load(path, allow_pickle=False) for kind, path in run.forecasts.items()
        }
        # an ensemble's holds [B, 1 + E]: the pooled probability, then each member's
        probabilities = {k: f if f.ndim == 1 else f[:, 0] for k, f in probabilities.items()}
        model_scores = {kind: scores(f, o, k, R) for kind, f in probabilities.items()}
        found.append(
            {
                "name": meta.parent.name,
                "folder": str(folder),
                "agent": ev.agent,
                "instances": len(o),
                "samples": run.n_samples,
                "reruns": R,
                **truth_summary(o, k, R),
                "outcomes": o,
                "successes": k,
                "scores": model_scores,
                "paired": {
                    f"{a}-{b}": paired(
                        model_scores[a]["per_instance"], model_scores[b]["per_instance"]
                    )
                    for a, b in pairs(kinds)
                },
                "probabilities": probabilities,
            }
        )
    if not found:
        note = (
            f"{folder} holds no variant with its results.json, ground truth and forecasts "
            "(reproduce writes them into --out)"
        )
    elif missing:
        note = f"no forecasts for {', '.join(missing)}"
    else:
        note = ""
    return found, note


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
            "that trust sees end, and that the env's own rule ends; spread: the AUROC of the "
            "forecast's own f (1 - f); disagreement: of an ensemble's members'. Held at the "
            "end: the trust of the same forecasts held from the state at which the env's rule "
            "would end the episode (`ended`), as a real run is padded (the outcomes are the "
            "same; rows whose env ends none show -).",
            "",
        ]
        header = ["row", "seed", "model", "misses", "trust AUROC", "warned", "warned misses"]
        header += ["ended: trust / rule", "spread AUROC", "disagreement AUROC"]
        header += ["held: AUROC", "held: warned", "held: warned misses"]

        def share(x: float | None) -> str:
            return "-" if x is None else f"{x:.0%}"

        def value(x: float | None) -> str:
            return "-" if x is None else f"{x:.3f}"

        def more(s: dict[str, Any]) -> list[str]:
            ended = f"{share(s.get('trust_ended'))} / {share(s.get('rule_ended'))}"
            return [ended, value(s.get("spread_auroc")), value(s.get("disagree_auroc"))]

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


def merge(paths: Sequence[Path]) -> dict[str, Any]:
    """One result from the JSON files of several runs at the same sizes (rows in order).

    Runs of other rows or seeds add them; a run of the same row and seed with other models
    (``--models rvae`` after a change to the RVAE alone) adds its models to that seed's,
    replacing those it ran again, and the paired differences are made anew."""
    runs = []
    for path in paths:
        try:
            runs.append(json.loads(Path(path).read_text()))
        except (OSError, ValueError) as e:
            raise SystemExit(f"cannot read {path}: {e}") from None
    first = runs[0]
    for other in runs[1:]:
        if other["sizes"] != first["sizes"]:
            raise SystemExit("--merge needs runs at the same sizes")
        if other.get("data", {}) != first.get("data", {}):
            raise SystemExit("--merge needs runs on the same --data")
    rows: dict[str, dict[str, Any]] = {}
    for row in (row for r in runs for row in r["rows"]):
        same = rows.get(row["name"])
        if same is None:
            rows[row["name"]] = {**row, "runs": [dict(run) for run in row["runs"]]}
            continue
        if same["successes"] != row["successes"]:  # the truth is fixed (seed 0)
            raise SystemExit(f"--merge: row {row['name']} has another ground truth in two runs")
        seeds = {run["seed"]: run for run in same["runs"]}
        for run in row["runs"]:
            if run["seed"] not in seeds:  # another training seed of the same row
                same["runs"].append(dict(run))
                continue
            mine = seeds[run["seed"]]  # the same seed: these models added or replaced
            mine["scores"] = {**mine["scores"], **run["scores"]}
            mine["probabilities"] = {**mine["probabilities"], **run["probabilities"]}
    for row in rows.values():
        for run in row["runs"]:
            per = {kind: np.asarray(s["per_instance"]) for kind, s in run["scores"].items()}
            run["paired"] = {f"{a}-{b}": paired(per[a], per[b]) for a, b in pairs(list(per))}
    versions = {r["machine"]["competency"] for r in runs}
    machine = dict(first["machine"])
    if len(versions) > 1:  # say which models and rows each version ran
        machine["competency"] = ", ".join(
            f"{r['machine']['competency']} ({'/'.join(r['models'])} on "
            f"{', '.join(row['name'] for row in r['rows'])})"
            for r in runs
        )
    return {
        **first,
        "date": max(r["date"] for r in runs),  # ISO times: the latest run's
        "machine": machine,
        "command": " ; ".join(r["command"] for r in runs),
        "models": list(dict.fromkeys(kind for r in runs for kind in r["models"])),
        "rows": list(rows.values()),
        "seeds": sorted({seed for r in runs for seed in r["seeds"]}),
        "seconds": sum(r["seconds"] for r in runs),
    }


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


# ---------------------------------------------------------------------------------------
# Command line


def parse(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", default=",".join(ROWS), help=f"any of {', '.join(ROWS)}")
    ap.add_argument(
        "--models",
        default="rvae,mlp,rnn",
        help=f"any of {', '.join(cp.MODELS)}, or <kind>-x<E>: an ensemble of E",
    )
    ap.add_argument("--seeds", default="0", help="training seeds, comma-separated")
    ap.add_argument("--size", default="default", choices=list(SIZES), help="named sizes")
    for field, what in [
        ("episodes", "random-action episodes per row"),
        ("collect-horizon", "steps per random-action episode"),
        ("epochs", "training epochs"),
        ("instances", "B, starting states per row"),
        ("reruns", "R, real re-runs per instance"),
        ("samples", "N, forecasts per instance"),
    ]:
        ap.add_argument(f"--{field}", type=int, help=f"{what} (default: from --size)")
    ap.add_argument(
        "--data",
        default="random",
        help="training data: random, or agent:NOISE[:MIX] (the row's agent with exploration "
        "noise NOISE x half the action range, a share MIX of the episodes random actions)",
    )
    ap.add_argument("--max-envs", type=int, default=MAX_ENVS, help="real env copies at once")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    ap.add_argument("--out", type=Path, default=Path("docs/results/models.md"))
    ap.add_argument("--json", type=Path, help="write every number here, too")
    ap.add_argument(
        "--quick",
        type=Path,
        action="append",
        help="a `competency reproduce --preset quick` --out (repeatable: another N of it)",
    )
    ap.add_argument(
        "--replace-quick",
        action="store_true",
        help="make only --out's paper variants section anew from --quick, run nothing",
    )
    ap.add_argument(
        "--merge", help="JSON files of earlier runs, comma-separated: tabulate them, run nothing"
    )
    return ap.parse_args(argv)


def _names(text: str, known: Sequence[str], what: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    named = ENSEMBLE_NAME.match if what == "model" else lambda n: None
    bad = [n for n in names if n not in known and not (named(n) and named(n)["kind"] in known)]
    if bad or not names:
        raise SystemExit(f"unknown {what} {bad[0] if bad else text!r}; known: {', '.join(known)}")
    return names


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Run the suite; returns every number (as the JSON holds them)."""
    args = parse(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    rows = _names(args.rows, list(ROWS), "row")
    kinds = _names(args.models, list(cp.MODELS), "model")
    try:
        seeds = [int(s) for s in args.seeds.split(",")]
    except ValueError:
        raise SystemExit(f"--seeds must be integers, got {args.seeds!r}") from None
    overrides = {
        f: getattr(args, f) for f in Sizes.__dataclass_fields__ if getattr(args, f) is not None
    }
    sizes = replace(SIZES[args.size], **overrides)
    spec = DataSpec.parse(args.data)
    if sizes.reruns < 2:
        raise SystemExit("--reruns must be at least 2 (the oracle needs two re-runs)")
    command = "python benchmarks/models.py" + "".join(
        f" {shlex.quote(a)}" for a in (sys.argv[1:] if argv is None else argv)
    )
    t0 = time.perf_counter()
    result: dict[str, Any] = {
        "command": command,
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "machine": {
            "cpu_count": os.cpu_count(),
            "torch_threads": torch.get_num_threads(),
            "platform": platform.platform(terse=True),
            "torch": torch.__version__,
            "competency": cp.__version__,
        },
        "sizes": asdict(sizes),
        "data": asdict(spec),
        "models": kinds,
        "seeds": seeds,
        "rows": [],
    }
    quick = None
    if args.quick:
        found = [quick_variants(folder) for folder in args.quick]
        variants = [v for vs, _ in found for v in vs]
        note = " ".join(n for _, n in found if n)
        quick = {"folders": [str(f) for f in args.quick], "note": note, "variants": variants}
        log(f"[quick] {len(variants)} variants from {len(args.quick)} folder(s). {note}".rstrip())
    if args.replace_quick:
        if quick is None:
            raise SystemExit("--replace-quick needs --quick DIR")
        try:
            text = args.out.read_text()
        except OSError as e:
            raise SystemExit(f"--replace-quick: cannot read --out {args.out} ({e})") from None
        text = replace_quick_section(text, {**quick, "command": command})
        atomic_write(args.out, lambda tmp: tmp.write_text(text))
        log(f"wrote the paper variants of {args.out}")
        return {"quick": quick}
    if args.merge:
        result = merge([Path(p) for p in args.merge.split(",")])
        result["command"] += f" ; {command}"
    else:
        for name in rows:
            row = run_row(ROWS[name], sizes, kinds, seeds, args.max_envs, spec)
            result["rows"].append(row)
    if quick is not None:
        result["quick"] = {**quick, "command": command}
    if not args.merge:
        result["seconds"] = time.perf_counter() - t0
    atomic_write(args.out, lambda tmp: tmp.write_text(markdown(result)))
    log(f"wrote {args.out} ({result['seconds']:.0f} s)")
    if args.json is not None:
        text = json.dumps(_jsonable(result), indent=1)
        atomic_write(args.json, lambda tmp: tmp.write_text(text))
        log(f"wrote {args.json}")
    return result


if __name__ == "__main__":
    main()
