"""Does the trust score pick out the forecasts that miss? AUROC on CartPole, in and out of
the training distribution.

On cartpole-stochastic with the LQR agent: random-action data from Gymnasium's starting
states; instances drawn as the task draws them ("in"), and the same starts with the state
dims ``--dims`` (default the cart's and the pole's velocities; 0 is the cart's position)
drawn uniformly within ``--scale`` times the largest the data hold ("out", most of them
beyond anything in the data). Each instance's true probability
comes from R real re-runs from its state; a forecast *misses* where its probability is more
than ``--miss`` from the re-runs' frequency. Per model of ``--models`` (an ensemble is
``<kind>-x<E>``) it prints the AUROC, with its bootstrap 95% interval, of
`competency.trust.trust`'s score (how far the
forecasts leave the data) and of its `Trust.risk` (the forecast's own f (1 - f)) for
picking out the misses, per set and on both together, and
for an ensemble also that of the members' disagreement (the epistemic std of p) and of the
two ranks' mean, and how many instances the low-trust warning flags (the forecast leaves
the data, or the members disagree beyond `competency.trust.DISAGREE`) and how many of
those miss. The last line is JSON. Run: ``python benchmarks/trust.py`` (about 20
minutes on 2 cores at the default sizes; ``--episodes 200 --epochs 2 --instances 20`` for a
smoke run).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch
from scipy.stats import rankdata
from sklearn.metrics import roc_auc_score

import competency as cp
from competency.evaluate import ground_truth, real_successes
from competency.models.train import TrainConfig
from competency.seeds import instance_seeds
from competency.trust import trust


def auroc(score: np.ndarray, miss: np.ndarray) -> float | None:
    """AUROC of ``score`` for ``miss``; None where one class is empty."""
    return float(roc_auc_score(miss, score)) if 0 < miss.sum() < len(miss) else None


def auroc_interval(score: np.ndarray, miss: np.ndarray, n: int = 1000) -> list[float] | None:
    """Bootstrap 95% interval of `auroc` over the instances (resamples with one class empty
    are skipped): on a few misses the AUROC alone says little."""
    if auroc(score, miss) is None:
        return None
    rng = np.random.default_rng(0)
    idx = rng.integers(len(miss), size=(n, len(miss)))
    values = [a for i in idx if (a := auroc(score[i], miss[i])) is not None]
    return [float(v) for v in np.quantile(values, [0.025, 0.975])] if values else None


def _cell(value: float | None, ci: list[float] | None) -> str:
    """An AUROC and its interval as printed: ``0.932 [0.90-0.96]``, ``-`` for none."""
    return "-" if value is None or ci is None else f"{value:.3f} [{ci[0]:.2f}-{ci[1]:.2f}]"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default="rvae,rvae-x5", help="kinds or <kind>-x<E>")
    ap.add_argument("--episodes", type=int, default=3000)
    ap.add_argument("--epochs", type=int, default=16)
    ap.add_argument("--instances", type=int, default=200, help="B per set")
    ap.add_argument("--reruns", type=int, default=20, help="R")
    ap.add_argument("--samples", type=int, default=40, help="N")
    ap.add_argument("--scale", type=float, default=3.0, help="out-of-data range, x the data's")
    ap.add_argument(
        "--dims", default="1,3", help="state dims drawn out of the data (1,3: the velocities)"
    )
    ap.add_argument("--miss", type=float, default=0.3, help="|p - p_true| that is a miss")
    ap.add_argument("--data", default=None, help="training data (.npz) instead of collecting")
    ap.add_argument("--checkpoints", default=None, help="trained models to score, comma-separated")
    ap.add_argument(
        "--bootstrap",
        action="store_true",
        help="an ensemble's members each train on a bootstrap resample of the episodes",
    )
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--json", default=None, help="write the JSON line here, too")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    task = cp.get_task("cartpole-stochastic")
    agent = task.make_agent()
    if args.data:
        data = cp.load_trajectories(args.data, env_id=task.env_id)
    else:
        data = cp.collect(task.make_env(), args.episodes, 20, seed=0, variant=task.name)
    ev = ground_truth(task, agent, args.instances, args.reruns, seed=0)
    rng = np.random.default_rng(0)
    dims = [int(d) for d in args.dims.split(",")]
    reach = np.abs(data.obs[..., dims]).max((0, 1))  # the data's largest values
    s0_out = ev.s0.copy()
    s0_out[:, dims] = rng.uniform(-args.scale, args.scale, (args.instances, len(dims))) * reach
    seeds_out = instance_seeds(1, args.instances)
    k_out = real_successes(
        task.make_env(), agent, task.success, s0_out, seeds_out, args.reruns, task.horizon
    )
    sets = {"in": (ev.s0, ev.true_p), "out": (s0_out, k_out / args.reruns)}
    outside = (np.abs(s0_out[:, dims]) > reach).any(-1).mean()
    print(
        f"cartpole-stochastic, LQR: {data.n_episodes} x {data.horizon} random steps, "
        f"B = {args.instances} "
        f"per set, R = {args.reruns}, N = {args.samples}; {outside:.0%} of the out starts "
        f"beyond the data in dims {args.dims}; truth in {time.perf_counter() - t0:.0f} s"
    )
    result = {"sizes": vars(args), "outside": float(outside), "models": {}}
    train = TrainConfig(epochs=args.epochs, batch_size=32)
    given = [p for p in (args.checkpoints or "").split(",") if p]
    for name in given or [n.strip() for n in args.models.split(",") if n.strip()]:
        t1 = time.perf_counter()
        if given:
            model = cp.load_model(name, env_id=task.env_id)
        else:
            model = cp.make_model(name, data, seed=0, bootstrap=args.bootstrap)
            cp.train(model, data, train, seed=0, progress=False)
        scores: dict[str, dict[str, np.ndarray]] = {}
        for key, (s0, p_true) in sets.items():
            fc = cp.forecast(model, agent, s0, task.horizon, args.samples, seed=0)
            u = cp.uncertainty(fc, task.success)
            t = trust(model, fc, task.dt, task.success)
            scores[key] = {
                "miss": np.abs(u.probability - p_true) > args.miss,
                "trust": t.score,
                "risk": t.risk,
                "disagreement": np.sqrt(u.epistemic),
                "low": t.low,
            }
        both = {k: np.concatenate([scores["in"][k], scores["out"][k]]) for k in scores["in"]}
        scores["both"] = both
        kinds = ["trust", "risk"] + (["disagreement", "combined"] if fc.members is not None else [])
        row: dict[str, dict[str, float | int | list[float] | None]] = {}
        for key, s in scores.items():
            s["combined"] = rankdata(s["trust"]) + rankdata(s["disagreement"])
            row[key] = {"misses": int(s["miss"].sum()), "n": len(s["miss"])}
            # the warning as a user sees it: how many it flags, and how many misses among them
            row[key].update(low=int(s["low"].sum()), low_misses=int((s["low"] & s["miss"]).sum()))
            row[key].update({k: auroc(s[k], s["miss"]) for k in kinds})
            row[key].update({f"{k}_ci": auroc_interval(s[k], s["miss"]) for k in kinds})
        result["models"][name] = row
        print(f"{name} ({time.perf_counter() - t1:.0f} s): AUROC for |p - p_true| > {args.miss}")
        for key, r in row.items():
            cells = "  ".join(f"{k} {_cell(r[k], r[k + '_ci'])}" for k in kinds)
            flags = f"low trust on {r['low']} ({r['low_misses']} of them misses)"
            print(f"  {key:>4}: {r['misses']:>3} misses of {r['n']:>3}  {cells}  {flags}")
    line = json.dumps(result)
    print(line)
    if args.json:
        with open(args.json, "w") as f:
            f.write(line + "\n")


if __name__ == "__main__":
    main()
