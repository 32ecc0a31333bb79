"""Monitor benchmark: do `competency.monitor`'s alarms keep their false-alarm rate, catch the
failures early, and does reassessing help?

For each row (a paper variant or a suite row) the default RVAE is trained at ``--preset``'s
sizes (in a stage store, so a second run reuses it), the agent runs ``--calibration`` real
runs (the successful ones set the conformal threshold) and ``--test`` fresh runs (each watched
by the monitor). Per row and alpha:

- the false-alarm rate on the successful test runs, against alpha plus two Monte Carlo
  standard errors (`monte_carlo_se`: the guarantee is over the draw of both the calibration
  and the test runs, so both spreads count);
- the share of failing test runs alarmed before they fail (and of those the start's forecast
  did not expect, P >= 0.5: where the world surprised the model), and the median lead time: the
  failure is the first step after which the run, held where it is, fails for good (a fall);
  where that holds from the start (a deadline missed, not a fall), the horizon;
- the Brier against the real outcomes of P(success) reassessed at mid-horizon (the real path
  so far, N forecasts of the rest) and of the start's forecast, with the paired difference;
- the time of one reassessment (N over the remaining horizon) on the row's first test run,
  from mid-horizon and from the first step, and that time scaled to the slowest machine kind
  (a 2-core CPU whose 2,048-square fp32 matmul runs at about 67 GFLOP/s) by the matmul rate
  measured in the same run (an estimate: a forecast step is not all matmul).

Run ``python benchmarks/monitor.py --rows cartpole-stochastic,pusher-partially-observable,invpend
--store DIR --json OUT.json``; ``--trained`` then reuses the checkpoints that run left in the
store even where the code has changed since (a stage's key hashes the package's source).
The last line printed is the JSON.
"""

from __future__ import annotations

import argparse
import json
import platform
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch

import competency as cp
from _flops import flop_rate
from competency.experiment import Given, prepare
from competency.metrics import paired_interval
from competency.monitor import (
    conformal_threshold,
    floor_of,
    reassess,
    run_scores,
    step_levels,
    surprise,
)
from competency.presets import get_preset
from competency.rollout import rollout
from competency.seeds import monitor_seeds
from competency.stages import store
from competency.tasks import Task

SLOW_MACHINE = 67e9
"""FLOP/s of the slowest machine kind's 2,048-square fp32 matmul (issue 31)."""
AGENTS = {"cartpole-stochastic": "lqr", "cartpole-deterministic": "lqr"}
"""The agent of each paper variant here (others: the task's default, the MPC planner)."""


def suite_task(name: str) -> Task:
    """A `benchmarks/models.py` row as a `Task` with its controller as the one agent."""
    from models import ROWS  # the suite's rows, beside this file

    row = ROWS[name]
    if row.hidden is not None:
        raise SystemExit(f"row {name} has a hidden factor (a wrapper): pick a row without one")
    env = row.make_env()
    return Task(
        name=name,
        env_id=row.env_id,
        env_kwargs=dict(row.env_kwargs),
        horizon=row.horizon,
        dt=float(env.unwrapped.dt),
        success=row.success,
        outcomes=(),
        agents={"controller": lambda task, planner, options: row.policy()},
        summary=row.controller,
    )


def monte_carlo_se(alpha: float, n_test: int, n_calibration: int) -> float:
    """The Monte Carlo standard error of one split's false-alarm rate about alpha: the test
    runs' binomial spread and the calibration runs' (the rate a conformal threshold of n
    runs leaves is Beta-distributed about alpha with variance about alpha (1 - alpha) / (n + 1))."""
    return float(np.sqrt(alpha * (1 - alpha) * (1 / max(n_test, 1) + 1 / (n_calibration + 1))))


def failure_steps(task: Task, runs: cp.Trajectories) -> np.ndarray:
    """``[E]`` the step each run fails for good (see the module's doc); T where it succeeds."""
    E, T = len(runs), runs.horizon
    out = np.full(E, T)
    for e in np.flatnonzero(~cp.met(task.success, runs)):
        obs, act = runs.obs[e], runs.actions[e]
        held = np.broadcast_to(obs, (T + 1, *obs.shape)).copy()  # [t, T+1, S]: held at t
        for t in range(T + 1):
            held[t, t + 1 :] = obs[t]
        params = {k: np.repeat(v[e : e + 1], T + 1, 0) for k, v in runs.params.items()}
        ok = task.success(held, np.broadcast_to(act, (T + 1, *act.shape)), params)
        later_ok = np.flip(np.cumsum(np.flip(ok)))  # [t] successes held at t or later
        first = int(np.argmax(later_ok == 0)) if (later_ok == 0).any() else T
        out[e] = first if first > 0 else T
    return out


def one_row(name: str, args: argparse.Namespace) -> dict:
    task = suite_task(name) if name not in cp.TASKS else cp.get_task(name)
    preset = get_preset(args.preset)
    t0 = time.perf_counter()
    folder = args.store / name / task.name
    given = Given(agent=AGENTS.get(name))
    if args.trained and (folder / "rvae.pt").exists():  # the checkpoints a first run trained
        planner = folder / "planner.pt"
        given = Given(AGENTS.get(name), [folder / "rvae.pt"], planner if planner.exists() else None)
    with store(args.store / name, print) as cache:
        setup = prepare(task, preset, cache, seed=0, device="cpu", kinds=["rvae"], given=given)
    model, policy = next(iter(setup.models.values())), setup.policy
    trained = time.perf_counter() - t0
    env = task.make_env()
    cal = rollout(env, policy, monitor_seeds(0, args.calibration, 0), task.horizon)
    test = rollout(env, policy, monitor_seeds(0, args.test, 1), task.horizon)
    rolled = time.perf_counter() - t0 - trained
    ok_cal, ok_test = cp.met(task.success, cal), cp.met(task.success, test)
    good = cal.subset(np.flatnonzero(ok_cal))
    floor = floor_of(good)
    cal_scores = run_scores(surprise(model, good, floor, args.particles, 0))
    z = surprise(model, test, floor, args.particles, 0)
    level = step_levels(z)  # [E, T]
    fails = failure_steps(task, test)
    mid = task.horizon // 2
    t1 = time.perf_counter()
    start = reassess(model, task, policy, test, np.zeros(len(test), int), args.samples, 0)
    half = reassess(model, task, policy, test, np.full(len(test), mid), args.samples, 1)
    o = ok_test.astype(float)
    b_start, b_mid = (start - o) ** 2, (half - o) ** 2
    d, lo, hi = paired_interval(b_mid, b_start)
    reassessed = time.perf_counter() - t1
    alphas = []
    for alpha in args.alpha:
        thr = conformal_threshold(cal_scores, alpha)
        alarmed = level > thr  # [E, T]
        first = np.where(alarmed.any(1), alarmed.argmax(1) + 1, np.iinfo(int).max)
        n_good, n_bad = int(ok_test.sum()), int((~ok_test).sum())
        false = float((first[ok_test] < np.iinfo(int).max).mean()) if n_good else float("nan")
        se = monte_carlo_se(alpha, n_good, int(ok_cal.sum()))
        caught = (first <= fails) & ~ok_test
        lead = (fails - first)[caught] * task.dt
        unexpected = ~ok_test & (start >= 0.5)  # failures the start's forecast did not expect
        alphas.append(
            {
                "alpha": alpha,
                "threshold": thr,
                "false_alarm_rate": false,
                "se": se,
                "within": bool(false <= alpha + 2 * se),
                "successes": n_good,
                "failures": n_bad,
                "failures_alarmed": float(caught.sum() / n_bad) if n_bad else float("nan"),
                "median_lead_s": float(np.median(lead)) if len(lead) else float("nan"),
                "unexpected_failures": int(unexpected.sum()),
                "unexpected_failures_alarmed": float(caught[unexpected].mean())
                if unexpected.any()
                else float("nan"),
            }
        )
    one = test.subset(np.arange(1))
    times = {}
    for label, step in (("mid", mid), ("first", 1)):
        reassess(model, task, policy, one, np.array([step]), args.samples, 2)  # warm
        ts = []
        for _ in range(args.repeats):
            t = time.perf_counter()
            reassess(model, task, policy, one, np.array([step]), args.samples, 2)
            ts.append(time.perf_counter() - t)
        times[label] = float(np.median(ts))
    return {
        "row": name,
        "agent": setup.agent,
        "horizon": task.horizon,
        "dt": task.dt,
        "calibration_runs": len(cal),
        "calibration_successes": int(ok_cal.sum()),
        "test_runs": len(test),
        "test_success_rate": float(ok_test.mean()),
        "alphas": alphas,
        "brier_start": float(b_start.mean()),
        "brier_mid": float(b_mid.mean()),
        "brier_mid_minus_start": [d, lo, hi],
        "reassess_s": times,
        "runs": {  # per test run, for other analyses
            "success": ok_test.tolist(),
            "start": start.tolist(),
            "mid": half.tolist(),
            "failure_step": fails.tolist(),
            "largest_surprise": run_scores(z).tolist(),
        },
        "seconds": {"train": trained, "rollouts": rolled, "reassessments": reassessed},
    }


def markdown(rows: list[dict], rate: float | None) -> str:
    """The tables of ``rows``; the reassessment's time scaled by ``rate`` (the matmul rate
    measured in the same run; None: rows logged by another run, left unscaled)."""
    out = [
        "| row | agent | alpha | false alarms on successes (n) | alpha + 2 SE | failures "
        "alarmed (n) | of them unexpected: alarmed (n) | median lead | Brier at start | "
        "Brier reassessed at T/2 | difference [95%] |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        d, lo, hi = r["brier_mid_minus_start"]
        for a in r["alphas"]:
            a = {**a, "se": monte_carlo_se(a["alpha"], a["successes"], r["calibration_successes"])}
            out.append(
                f"| {r['row']} | {r['agent']} | {a['alpha']:g} | {a['false_alarm_rate']:.3f} "
                f"({a['successes']}) | {a['alpha'] + 2 * a['se']:.3f} | "
                f"{a['failures_alarmed']:.2f} ({a['failures']}) | "
                f"{a.get('unexpected_failures_alarmed', float('nan')):.2f} "
                f"({a.get('unexpected_failures', '?')}) | "
                f"{a['median_lead_s']:.2f} s | "
                f"{r['brier_start']:.4f} | {r['brier_mid']:.4f} | "
                f"{d:+.4f} [{lo:+.4f}, {hi:+.4f}] |"
            )
    scaled = " from step 1, scaled to 67 GFLOP/s |" if rate else ""
    out += ["", f"| row | reassessment from T/2 | from step 1 |{scaled}",
            "|---|---|---|" + ("---|" if rate else "")]  # fmt: skip
    for r in rows:
        t = r["reassess_s"]
        line = f"| {r['row']} | {t['mid']:.3f} s | {t['first']:.3f} s |"
        out.append(line + (f" {t['first'] * rate / SLOW_MACHINE:.3f} s |" if rate else ""))
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", default="cartpole-stochastic,pusher-partially-observable,invpend")
    ap.add_argument("--store", type=Path, default=Path("monitor-store"))
    ap.add_argument("--preset", default="demo")
    ap.add_argument(
        "--trained",
        action="store_true",
        help="use the checkpoints a first run left in --store (rvae.pt, planner.pt)",
    )
    ap.add_argument("--calibration", type=int, default=200)
    ap.add_argument("--test", type=int, default=200)
    ap.add_argument("--samples", type=int, default=100)
    ap.add_argument("--particles", type=int, default=32)
    ap.add_argument("--alpha", type=float, nargs="+", default=[0.05, 0.1, 0.2])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    ap.add_argument("--json", type=Path)
    ap.add_argument(
        "--render",
        type=Path,
        nargs="+",
        help="print the tables of rows that runs logged (their JSON lines) and stop",
    )
    args = ap.parse_args()
    if args.render:
        logged = [json.loads(line) for path in args.render for line in path.read_text().splitlines()
                  if line.startswith('{"row"')]  # fmt: skip
        print(markdown(logged, None))
        return
    if args.threads:
        torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    rows = []
    for name in args.rows.split(","):
        rows.append(one_row(name, args))
        print(json.dumps(rows[-1]), flush=True)
    rate = flop_rate(torch.device("cpu"))
    out = {
        "command": shlex.join([Path(sys.executable).name, *sys.argv]),
        "machine": f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} "
        f"torch threads, matmul {rate / 1e9:.0f} GFLOP/s",
        "seconds": time.perf_counter() - t0,
        "rows": rows,
        "markdown": markdown(rows, rate),
    }
    print(out["markdown"])
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
