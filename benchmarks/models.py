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
The rows live in ``suite_rows.py``, the pipeline in ``suite_run.py`` and the tables and
verdicts in ``suite_report.py``, beside this script; this one reads ``--quick``, merges runs
and holds the command line.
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

sys.path.insert(0, str(Path(__file__).resolve().parent))  # suite_*.py, beside this script
from suite_report import (  # noqa: E402  (the names tests read as models.X too)
    QUICK_SECTION,  # noqa: F401
    markdown,
    oracle_verdict,  # noqa: F401
    replace_quick_section,
    verdict,  # noqa: F401
)
from suite_rows import (  # noqa: E402  (HEALTHY, SPEED, HiddenActionNoise: read as models.X)
    HEALTHY,  # noqa: F401
    ROWS,
    SPEED,  # noqa: F401
    HiddenActionNoise,  # noqa: F401
)
from suite_run import (  # noqa: E402
    INSTANCE_OFFSET,  # noqa: F401
    MAX_ENVS,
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
        default="auto",
        help="training data: random, auto (the library's rule), or agent:NOISE[:MIX] (the "
        "row's agent with exploration noise NOISE x half the action range, a share MIX of "
        "the episodes random actions)",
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
