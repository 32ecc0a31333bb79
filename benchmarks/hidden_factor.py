"""Does a hidden per-episode factor decide the outcomes? The true simulator, run again from
every instance with the factor drawn five ways:

* ``episode``: once per episode, as the variant draws it (a second draw of the ground
  truth: what any estimate from R re-runs scores against the first);
* ``step``: afresh at every step from the same range, a Markovian world: what a model
  without memory (the probabilistic MLP) can at best represent, with perfect physics;
* ``mean``: fixed at the middle of its range in every episode;
* ``rms``: an action-noise level fixed at the root mean square of its range, the same
  per-step variance as the variant's (a strength: the middle, as ``mean``);
* ``none``: no factor (no action noise, full strength): the world without it.

Each world's success frequencies from R re-runs (new streams) are scored against the ground
truth's re-runs like a forecast (`competency.rerun_brier`), beside the oracle's floor,
with the paired difference to the ``episode`` world. Where ``step`` scores as ``episode``
does, an episode latent has nothing to win: whatever a model gains there it gains from the
per-step dynamics. Where ``none`` does too, the factor does not move the outcome at all.

Two sources of instances: ``--store DIR`` (a `competency reproduce` folder) for the paper's
hidden-factor variants, whose ground truth, instances and planner it reads (the batched
envs' own per-episode draws, `envs.cartpole.CartPoleBatch` and `envs.pusher.PusherBatch`,
are replaced before each step); and ``--rows`` for the hidden-factor rows of
`benchmarks/models.py`, whose ground truth it draws here as that suite does (its wrappers'
factor replaced before each step). Run ``python benchmarks/hidden_factor.py --store DIR``
on the folder of ``competency reproduce --preset quick --out DIR``: about 3 minutes per
variant and world on one core of this machine (worlds side by side with ``--jobs 2``); the
suite's rows take seconds to a minute each.
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import shlex
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

import competency as cp
from competency.envs import cartpole, pusher
from competency.experiment import load_truth, stored_run
from competency.metrics import oracle_brier, paired_interval, rerun_brier
from competency.presets import get_preset
from competency.rollout import real_successes

VARIANTS = ("cartpole-stochastic", "pusher-stochastic", "pusher-partially-observable")
SUITE_ROWS = ("invpend-noise", "pendulum-strength", "mountaincar-strength")
WORLDS = ("episode", "step", "mean", "rms", "none")
RERUN_OFFSET = 777_000_000
"""Added to the instances' reset seeds: the re-runs' streams differ from the truth's."""


def factor_value(world: str, name: str, low: float, high: float, K: int, rng) -> np.ndarray:
    """``[K]`` a factor's values for one step in ``world`` (not ``episode``)."""
    if world == "step":
        return rng.uniform(low, high, K)
    if world == "none":
        return np.full(K, 1.0 if name == "strength" else 0.0)
    if world == "rms" and name == "noise":
        return np.full(K, np.sqrt((low * low + low * high + high * high) / 3))
    return np.full(K, (low + high) / 2)


def draw_batch_factors(world: str, seed: int = 7) -> None:
    """Make the batched CartPole and Pusher draw their hidden factors as ``world`` says."""
    rng = np.random.default_rng(seed)
    for cls in (cartpole.CartPoleBatch, pusher.PusherBatch):
        step = cls.step

        def redrawn(self, actions, step=step):
            K = self.num_envs
            self._frac = factor_value(world, "noise", *self.noise, K, rng)
            if hasattr(self, "strength"):
                self._strength = factor_value(world, "strength", *self.strength, K, rng)
            if self.noise[1] > 0:
                self._noisy = np.flatnonzero(self._frac > 0)
            return step(self, actions)

        cls.step = redrawn


def suite_row(name: str, world: str, seed: int = 7):
    """The suite's row ``name`` with its wrapper's factor drawn as ``world`` says."""
    import models  # benchmarks/models.py, beside this script

    row = models.ROWS[name]
    if world == "episode":
        return row
    rng = np.random.default_rng(seed)
    kind = "noise" if issubclass(row.hidden, models.HiddenActionNoise) else "strength"

    class Redrawn(row.hidden):
        def step(self, action):
            self.factor = float(factor_value(world, kind, self.low, self.high, 1, rng)[0])
            return super().step(action)

    return replace(row, hidden=Redrawn)


def run_world(source: str, name: str, world: str, preset: str, reruns: int) -> dict:
    """Success counts ``[B]`` in R re-runs of one variant (``source``: its store) or suite
    row (``source == "suite"``) in ``world``; the suite's ``truth`` is its own ground truth
    (`benchmarks/models.py`'s ``ground_truth``), the worlds' re-runs stepped as it steps them
    (``rerun_successes``)."""
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    if source == "suite":
        import models

        if world == "truth":  # the suite's own, to the bit
            k = models.ground_truth(models.ROWS[name], models.Sizes(reruns=reruns))["successes"]
            return {"k": k.tolist(), "R": reruns, "seconds": time.perf_counter() - t0}
        row, sizes = suite_row(name, world), models.Sizes()
        seeds = np.arange(sizes.instances, dtype=np.int64) + models.INSTANCE_OFFSET
        policy = row.policy()
        real = cp.rollout(models.ROWS[name].make_env, policy, seeds, row.horizon)
        k = models.rerun_successes(
            row, policy, real.obs[:, 0], real.params, seeds + RERUN_OFFSET, reruns
        )
        return {"k": k.tolist(), "R": reruns, "seconds": time.perf_counter() - t0}
    if world != "episode":
        draw_batch_factors(world)
    task, ev = cp.get_task(name), load_truth(stored_run(Path(source) / name).truth)
    planner = cp.load_model(Path(source) / name / "planner.pt")
    policy = task.build_agent(get_preset(preset), planner, "mpc")
    env, success, horizon = task.make_env(), task.success, task.horizon
    s0, params, rerun_seeds = ev.s0, ev.params, ev.instance_seeds + RERUN_OFFSET
    k = real_successes(env, policy, success, s0, rerun_seeds, reruns, horizon, params=params)
    return {"k": k.tolist(), "R": reruns, "seconds": time.perf_counter() - t0}


def score(
    k: np.ndarray, R: int, worlds: dict[str, dict], forecasts: dict[str, np.ndarray]
) -> tuple[list[dict], float]:
    """Each world's and model's Brier against the truth's ``k [B]`` successes in R re-runs,
    with the paired difference to the ``episode`` world, and the oracle's floor."""
    per = {w: rerun_brier(np.asarray(r["k"]) / r["R"], k, R) for w, r in worlds.items()}
    per.update({m: rerun_brier(f, k, R) for m, f in forecasts.items()})
    ref, floor = per.get("episode"), oracle_brier(k, R)
    rows = []
    for name, b in per.items():
        vs = paired_interval(b, ref) if ref is not None and name != "episode" else None
        rows.append(
            {
                "world": name,
                "brier": float(b.mean()),
                "excess": float(b.mean() - floor),
                "vs_episode": list(vs) if vs else None,
                "seconds": worlds[name]["seconds"] if name in worlds else None,
            }
        )
    return rows, floor


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", type=Path, help="a `competency reproduce` --out folder")
    ap.add_argument("--variants", default=",".join(VARIANTS), help="of the store")
    ap.add_argument("--rows", default="", help=f"the suite's: any of {', '.join(SUITE_ROWS)}")
    ap.add_argument("--worlds", default=",".join(WORLDS))
    ap.add_argument("--preset", default="quick", help="the store's preset (its planner)")
    ap.add_argument("--reruns", type=int, default=0, help="R per world (0: the truth's)")
    ap.add_argument("--jobs", type=int, default=1, help="worlds run side by side")
    ap.add_argument("--out", type=Path, help="Markdown table")
    ap.add_argument("--json", type=Path, help="every number")
    args = ap.parse_args()
    variants = args.variants.split(",") if args.store else []
    rows, worlds = [r for r in args.rows.split(",") if r], args.worlds.split(",")
    if not variants and not rows:
        sys.exit("hidden_factor.py: give --store DIR (its variants) or --rows (the suite's)")
    for v in variants:
        if v not in VARIANTS:
            sys.exit(f"hidden_factor.py: {v!r} has no hidden factor to redraw ({VARIANTS})")
        if not (args.store / v / "run.json").exists():
            sys.exit(f"hidden_factor.py: {args.store / v} holds no run of reproduce")
    for r in rows:
        if r not in SUITE_ROWS:
            sys.exit(f"hidden_factor.py: {r!r} is no hidden-factor row ({SUITE_ROWS})")
    for w in worlds:
        if w not in WORLDS:
            sys.exit(f"hidden_factor.py: unknown world {w!r}; use {', '.join(WORLDS)}")
    t0 = time.perf_counter()
    stored = {v: stored_run(args.store / v) for v in variants}
    truths = {v: load_truth(stored[v].truth) for v in variants}
    jobs = {(v, w): (str(args.store), truths[v].n_real) for v in variants for w in worlds}
    if rows:
        import models  # benchmarks/models.py, beside this script

        R = models.Sizes().reruns  # the suite's own
        for r in rows:
            jobs.update({(r, w): ("suite", R) for w in ("truth", *worlds)})
    # a fresh process per world: its env classes patched for it alone
    with ProcessPoolExecutor(args.jobs, max_tasks_per_child=1) as pool:
        futures = {  # the suite's truth keeps its own R, as the store's does
            (name, w): pool.submit(
                run_world, src, name, w, args.preset, R if w == "truth" else args.reruns or R
            )
            for (name, w), (src, R) in jobs.items()
        }
        done = {key: f.result() for key, f in futures.items()}
    lines = [
        "# Does the hidden factor decide the outcome?",
        "",
        f"`python benchmarks/hidden_factor.py {shlex.join(sys.argv[1:])}`",
        "",
        f"- date: {datetime.datetime.now(datetime.UTC).isoformat(timespec='seconds')}",
        f"- machine: {platform.platform()}, torch {torch.__version__}, competency "
        f"{cp.__version__}; {time.perf_counter() - t0:.0f} s in all",
        "- worlds: the true simulator with the hidden factor drawn per episode (as the "
        "variant draws it), afresh at every step, fixed at the middle of its range, fixed at "
        "its root mean square (an action noise), or absent; R re-runs from each instance "
        "with new streams, scored against the ground truth's re-runs like a forecast.",
        "",
        "| variant or row | world | Brier (re-runs) | - oracle | - episode [95% paired] |",
        "|---|---|---|---|---|",
    ]
    results = []
    for name in variants + rows:
        mine = {w: done[name, w] for w in worlds}
        if name in truths:
            ev = truths[name]
            k, R = ev.true_successes, ev.n_real
            forecasts = {
                m: np.load(stored[name].forecasts[m]).reshape(len(k), -1)[:, 0]
                for m in ("rvae", "mlp", "rnn")
                if m in stored[name].forecasts
            }
        else:
            truth = done[name, "truth"]
            k, R, forecasts = np.asarray(truth["k"]), truth["R"], {}
        scored, floor = score(k, R, mine, forecasts)
        for s in scored:
            d = s["vs_episode"]
            diff = f"{d[0]:+.4f} [{d[1]:+.4f}, {d[2]:+.4f}]" if d else ""
            lines.append(
                f"| {name} | {s['world']} | {s['brier']:.4f} | {s['excess']:+.4f} | {diff} |"
            )
        lines.append(f"| {name} | oracle | {floor:.4f} | | |")
        results.append({"name": name, "oracle": floor, "scores": scored})
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.write_text(text)
    if args.json:
        runs = {f"{n}/{w}": r for (n, w), r in done.items()}
        args.json.write_text(json.dumps({"results": results, "runs": runs}))


if __name__ == "__main__":
    main()
