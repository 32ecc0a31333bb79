"""Calibration benchmark: do `competency.calibration`'s guarantees hold, and does its map help?

Each row is a set of starts whose real outcomes are known many times over: the instances of
a `competency reproduce` store (``--quick DIR``: each variant's forecast probabilities and
its ``truth-r<R>.npz``, one scored run and R re-runs per instance) or of a
`benchmarks/models.py --json` run (``--suite FILE``, its rows' per-instance probabilities,
scored runs and re-runs). The start distribution of a row is the uniform distribution over
its B instances, and a real run is one of an instance's 1 + R recorded runs: so the row's
true success rate is the mean of the instances' run frequencies ``p_i``, a map's true Brier
is ``mean_i (g_i - p_i)^2 + p_i (1 - p_i)`` and its true ECE the binned gap between ``g``
and ``p``, all exact. Each repeat draws K runs (an instance uniformly, then one of its runs),
runs `competency.calibration.fit_all` on them with the model's probabilities at every
instance as the unlabelled starts (``starts_exact``: they are the whole distribution), and
checks:

- the prediction-powered interval and the real runs' Clopper-Pearson interval cover the
  true success rate (coverage, width, effective real runs);
- the certificate's bound covers the true ECE of the fitted map at its bins;
- the map's true Brier and ECE against the model's own (per-instance differences averaged
  in every repeat, with a bootstrap interval resampling the repeats and the instances);
- ``--compare``: the same for isotonic regression and histogram binning (10 equal-mass bins)
  fitted on the same runs (scikit-learn), the maps we did not choose; and the population's
  own isotonic map (fitted to ``p`` itself, unlimited runs), the best a monotone map of the
  model's probability can reach.

Run ``python benchmarks/calibration.py --quick docs/results/quick-n100 --suite S.json``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import platform
import shlex
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from sklearn.isotonic import IsotonicRegression

import competency as cp
from competency import calibration as cal
from competency._io import atomic_write
from competency.experiment import load_truth, stored_run
from competency.metrics import expected_calibration_error


def population(f: np.ndarray, o: np.ndarray, k: np.ndarray, R: int) -> np.ndarray:
    """``[B]`` each instance's success frequency over its 1 + R recorded runs."""
    return (np.asarray(o, float) + np.asarray(k, float)) / (R + 1)


def quick_rows(folder: Path, model: str) -> list[dict[str, Any]]:
    """The variants of a reproduce store, each a row of ``model``'s forecasts."""
    rows = []
    for variant in sorted(p.parent for p in folder.glob("*/run.json")):
        run = stored_run(variant)
        truth = load_truth(run.truth)
        f = np.load(run.forecasts[model])
        f = f[:, 0] if f.ndim == 2 else f  # an ensemble's [B, 1 + E]: the pooled column
        rows.append(
            {
                "name": variant.name,
                "model": model,
                "n_samples": run.n_samples,
                "f": f,
                "p": population(f, truth.outcomes, truth.true_successes, truth.n_real),
                "source": str(variant),
            }
        )
    return rows


def suite_rows(path: Path, label: str = "") -> list[dict[str, Any]]:
    """The rows of a `benchmarks/models.py --json` file, one per row and model (seed 0)."""
    data = json.loads(path.read_text())
    out = []
    for row in data["rows"]:
        R = int(data["sizes"]["reruns"])
        run = row["runs"][0]
        for kind, f in run["probabilities"].items():
            f = np.asarray(f, float)
            out.append(
                {
                    "name": f"{row['name']}{label}",
                    "model": kind,
                    "n_samples": int(data["sizes"]["samples"]),
                    "f": f,
                    "p": population(f, row["outcomes"], row["successes"], R),
                    "source": f"{path} ({data['command']})",
                }
            )
    return out


def two_way_interval(d: np.ndarray, n_boot: int = 2000, seed: int = 0) -> list[float]:
    """Mean of ``d [repeats, B]`` (a map's true per-instance Brier less the model's, in each
    repeat) and its 95% bootstrap interval resampling the repeats and the instances
    together: the repeats are the calibration's own replications (which runs it drew), the
    instances the starts that stand for the start distribution, and both vary."""
    rng = np.random.default_rng(seed)
    n_r, n_b = d.shape
    means = np.empty(n_boot)
    for j in range(n_boot):
        r, b = rng.integers(0, n_r, n_r), rng.integers(0, n_b, n_b)
        means[j] = d[r].mean(0)[b].mean()
    return [float(d.mean()), float(np.quantile(means, 0.025)), float(np.quantile(means, 0.975))]


def histogram_map(f_fit: np.ndarray, o_fit: np.ndarray, f: np.ndarray, bins: int = 10):
    """Histogram binning: equal-mass bins of the fit's probabilities, each bin's success
    rate (Gupta and Ramdas 2021); an empty bin keeps the model's probability."""
    edges = np.quantile(f_fit, np.linspace(0, 1, bins + 1))
    idx = np.clip(np.searchsorted(edges, f_fit, "right") - 1, 0, bins - 1)
    at = np.clip(np.searchsorted(edges, f, "right") - 1, 0, bins - 1)
    n = np.bincount(idx, minlength=bins)
    rate = np.bincount(idx, o_fit, bins) / np.maximum(n, 1)
    return np.where(n[at] > 0, rate[at], f)


def isotonic_map(f_fit: np.ndarray, o_fit: np.ndarray, f: np.ndarray) -> np.ndarray:
    iso = IsotonicRegression(out_of_bounds="clip", y_min=0, y_max=1)
    return iso.fit(f_fit, o_fit).predict(f)


ALTERNATIVES: dict[str, Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]] = {
    "isotonic": isotonic_map,
    "histogram": histogram_map,
}


def run_row(
    row: dict[str, Any], ks: Sequence[int], repeats: int, confidence: float, bins: int,
    compare: bool, seed: int,
) -> dict[str, Any]:  # fmt: skip
    """Every repeat at every K of one row."""
    f, p, N = row["f"], row["p"], row["n_samples"]
    B, theta = len(f), float(p.mean())
    oracle = p * (1 - p)
    raw = (f - p) ** 2 + oracle  # [B] the model's true per-instance Brier
    rng = np.random.default_rng(seed)
    result: dict[str, Any] = {
        "name": row["name"],
        "model": row["model"],
        "instances": B,
        "success_rate": theta,
        "oracle": float(oracle.mean()),
        "brier": float(raw.mean()),
        "ece": expected_calibration_error(f, p, bins),
        "source": row["source"],
        "by_k": {},
    }
    if compare:
        best = IsotonicRegression(out_of_bounds="clip").fit(f, p).predict(f)
        result["best_monotone"] = float(((best - p) ** 2 + oracle).mean())
    for K in ks:
        t0 = time.perf_counter()
        cover = {"ppi": 0, "cp": 0, "certificate": 0}
        width = {"ppi": 0.0, "cp": 0.0, "bound": 0.0, "effective": 0.0}
        diffs = np.zeros((repeats, B))  # the map's true per-instance Brier less the model's
        ece_after, applied = 0.0, 0
        alt = {name: np.zeros((repeats, B)) for name in ALTERNATIVES} if compare else {}
        for rep in range(repeats):
            i = rng.integers(0, B, K)
            y = (rng.random(K) < p[i]).astype(float)
            recal, cert, rate, _ = cal.fit_all(
                f[i], y, f, N, holdout=0.5, bins=bins, confidence=confidence,
                seed=int(rng.integers(2**31)), starts_exact=True,
            )  # fmt: skip
            g = recal(f)
            cover["ppi"] += rate.low <= theta <= rate.high
            cover["cp"] += rate.real_low <= theta <= rate.real_high
            cover["certificate"] += expected_calibration_error(g, p, bins) <= cert.bound
            width["ppi"] += rate.high - rate.low
            width["cp"] += rate.real_high - rate.real_low
            width["bound"] += cert.bound
            width["effective"] += rate.effective_runs
            diffs[rep] = (g - p) ** 2 + oracle - raw
            ece_after += expected_calibration_error(g, p, bins)
            applied += recal.applied
            for name, fit in ALTERNATIVES.items() if compare else ():
                alt[name][rep] = (np.clip(fit(f[i], y, f), 0, 1) - p) ** 2 + oracle - raw
        entry = {
            **{f"{k}_coverage": v / repeats for k, v in cover.items()},
            **{f"{k}_mean": v / repeats for k, v in width.items()},
            "brier_after": float((raw + diffs.mean(0)).mean()),
            "brier_diff": two_way_interval(diffs),
            "ece_after": ece_after / repeats,
            "applied": applied / repeats,
            "seconds": time.perf_counter() - t0,
        }
        for name, d in alt.items():
            entry[f"{name}_diff"] = two_way_interval(d)
        result["by_k"][str(K)] = entry
        print(
            f"[{row['name']} {row['model']}] K={K}: PPI {entry['ppi_coverage']:.3f} "
            f"cert {entry['certificate_coverage']:.3f} Brier {entry['brier_after']:.4f} "
            f"vs {result['brier']:.4f} ({entry['seconds']:.0f} s)",
            file=sys.stderr,
            flush=True,
        )
    return result


def _se(q: float, n: int) -> float:
    return math.sqrt(max(q * (1 - q), 1e-12) / n)


def markdown(result: dict[str, Any]) -> str:
    """The tables of `docs/results/calibration.md`."""
    n, level = result["repeats"], result["confidence"]
    floor = level - 2 * _se(level, n)
    below = [
        f"{r['name']} {r['model']} K = {K} {k} {e[f'{k}_coverage']:.3f}"
        for r in result["rows"]
        for K, e in r["by_k"].items()
        for k in ("ppi", "cp", "certificate")
        if e[f"{k}_coverage"] < floor
    ]
    worse = [
        f"{r['name']} {r['model']} K = {K}"
        for r in result["rows"]
        for K, e in r["by_k"].items()
        if e["brier_diff"][1] > 0
    ]
    lines = [
        "# Calibration on real runs: coverage, widths, Brier before and after",
        "",
        f"`{result['command']}`",
        "",
        f"- coverage below nominal minus two Monte Carlo standard errors: "
        f"{'; '.join(below) or 'none'}",
        f"- calibrated Brier measurably worse than the model's: {'; '.join(worse) or 'none'}",
        f"- date: {result['date']}; {result['seconds']:.0f} s on {result['machine']}",
        f"- {n} repeats per row and K; nominal {level:.0%}; a coverage passes at or above "
        f"nominal minus two Monte Carlo standard errors ({floor:.3f})",
        "- sources: " + "; ".join(sorted({r["source"] for r in result["rows"]})),
        *[
            f"- {r['name']} at K = {K}: calibrated Brier - oracle "
            f"{e['brier_after'] - r['oracle']:+.4f}"
            + (
                f", the best monotone map's {r['best_monotone'] - r['oracle']:+.4f}"
                if "best_monotone" in r
                else ""
            )  # fmt: skip
            for r in result["rows"]
            for K, e in r["by_k"].items()
            if r["name"] == "pusher-partially-observable" and K == max(r["by_k"], key=int)
        ],
        "",
        "Coverage: the share of repeats whose interval holds the row's true success rate "
        "(PPI: prediction-powered, from K runs and the model's forecasts at every start; CP: "
        "Clopper-Pearson of the K runs alone) or whose certificate bound holds the fitted "
        "map's true ECE. Widths are means over the repeats; eff. runs: the real runs the "
        "forecasts are worth. Brier: the true Brier of the model and of its calibrated "
        "probabilities (fitted on half of the K runs, the other half certifies), with the "
        "95% interval of the per-instance difference after - before, resampling the repeats and "
        "the instances together (`two_way_interval`); applied: the "
        "share of repeats where the runs contradicted the model and the map was used.",
        "",
        "| row | model | K | PPI cover | CP cover | cert. cover | PPI width | CP width | "
        "eff. runs | ECE bound | Brier before / after | after - before [95%] | oracle | "
        "ECE before / after | applied |",
        "|" + "---|" * 15,
    ]
    for r in result["rows"]:
        for K, e in r["by_k"].items():
            d = e["brier_diff"]
            flags = [
                "" if e[f"{k}_coverage"] >= floor else " **below**"
                for k in ("ppi", "cp", "certificate")
            ]
            lines.append(
                f"| {r['name']} | {r['model']} | {K} | {e['ppi_coverage']:.3f}{flags[0]} | "
                f"{e['cp_coverage']:.3f}{flags[1]} | {e['certificate_coverage']:.3f}{flags[2]} | "
                f"{e['ppi_mean']:.3f} | {e['cp_mean']:.3f} | {e['effective_mean']:.0f} | "
                f"{e['bound_mean']:.3f} | {r['brier']:.4f} / {e['brier_after']:.4f} | "
                f"{d[0]:+.4f} [{d[1]:+.4f}, {d[2]:+.4f}] | {r['oracle']:.4f} | "
                f"{r['ece']:.3f} / {e['ece_after']:.3f} | {e['applied']:.0%} |"
            )
    if any("best_monotone" in r for r in result["rows"]):
        lines += [
            "",
            "## What was tried: the maps we did not choose",
            "",
            "The same repeats, each alternative fitted on all K runs (no hold-out, so it "
            "has twice the runs ours fits on): after - before in true Brier, with the same "
            "two-way interval. Best monotone: the isotonic map fitted to the true "
            "frequencies themselves, the floor of any monotone map of the model's probability.",
            "",
            "| row | model | K | isotonic | histogram (10 bins) | best monotone | model |",
            "|---|---|---|---|---|---|---|",
        ]
        for r in result["rows"]:
            for K, e in r["by_k"].items():
                cells = [
                    f"{e[f'{n}_diff'][0]:+.4f} [{e[f'{n}_diff'][1]:+.4f}, {e[f'{n}_diff'][2]:+.4f}]"
                    for n in ALTERNATIVES
                ]
                lines.append(
                    f"| {r['name']} | {r['model']} | {K} | {' | '.join(cells)} | "
                    f"{r['best_monotone']:.4f} | {r['brier']:.4f} |"
                )
    return "\n".join(lines) + "\n"


def parse(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", type=Path, help="a `competency reproduce` --out folder")
    ap.add_argument("--model", default="rvae", help="the quick store's model to calibrate")
    ap.add_argument("--suite", type=Path, action="append", default=[], help="models.py --json")
    ap.add_argument("--label", action="append", default=[], help="a suffix per --suite file")
    ap.add_argument("--k", default="50,100,300", help="real runs per repeat, comma-separated")
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--confidence", type=float, default=0.95)
    ap.add_argument("--bins", type=int, default=cal.BINS)
    ap.add_argument("--compare", action="store_true", help="score isotonic and histogram too")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("docs/results/calibration.md"))
    ap.add_argument("--json", type=Path, help="write every number here, too")
    return ap.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = parse(argv)
    if args.quick is None and not args.suite:
        raise SystemExit("give --quick DIR and/or --suite FILE: nothing to calibrate")
    try:
        ks = [int(k) for k in args.k.split(",")]
    except ValueError:
        raise SystemExit(f"--k must be integers, got {args.k!r}") from None
    rows = quick_rows(args.quick, args.model) if args.quick else []
    labels = args.label + [""] * (len(args.suite) - len(args.label))
    for path, label in zip(args.suite, labels, strict=True):
        rows += suite_rows(path, label)
    t0 = time.perf_counter()
    scored = [
        run_row(r, ks, args.repeats, args.confidence, args.bins, args.compare, args.seed)
        for r in rows
    ]
    result = {
        "command": "python benchmarks/calibration.py"
        + "".join(f" {shlex.quote(a)}" for a in (sys.argv[1:] if argv is None else argv)),
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "machine": f"{platform.processor() or platform.machine()}, competency {cp.__version__}",
        "repeats": args.repeats,
        "confidence": args.confidence,
        "rows": scored,
        "seconds": time.perf_counter() - t0,
    }
    atomic_write(args.out, lambda tmp: tmp.write_text(markdown(result)))
    if args.json is not None:
        atomic_write(args.json, lambda tmp: tmp.write_text(json.dumps(result, indent=1)))
    print(f"wrote {args.out} ({result['seconds']:.0f} s)", file=sys.stderr)
    return result


if __name__ == "__main__":
    main()
