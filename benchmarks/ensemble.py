"""Is an ensemble at least as good as its single model? Brier against the re-runs, paired.

On the variants of a finished ``competency reproduce`` folder (``--run``): the ensemble of
``--members`` RVAEs of the folder's preset, trained on the folder's data, forecast in the
folder's chunks at the folder's chunk seeds and sample count (``--samples``, that of its
``forecast-rvae-n<N>.npy``), scored against the folder's ground truth beside the folder's
single RVAE. Members differ in seed only (the default; ``train --bootstrap`` resamples):
such an ensemble's member 0 *is* the single model (`competency.seeds.member_seed`), so the folder's
``rvae.pt`` stands in for it and only the other members are trained. Before anything
else it forecasts the single model's first chunk of the first variant again and checks it
equals the folder's (the replica of reproduce's forecast stage is exact).

Trained members and forecasts go under ``--out`` (a rerun skips what is there). Per variant
it prints Brier against the re-runs of the ensemble and of the single model, ensemble -
single with its 95% paired interval, the oracle's floor and the epistemic share; then the
same less the spread that drawing the forecasts adds on its own (p(1 - p) / (n - 1) of n
forecasts), for the ensemble, the single model and each member from its own N/E forecasts:
the ensemble's is at most its members' mean (the Brier score is convex), and member 0 is
the single model, so where the others score above it the single model is the better seed
and no average of them need beat it. The last line is JSON.

Run: ``competency reproduce --preset quick --samples 100 --out q`` (the whole store: data,
checkpoints, truth, chunks), then ``python benchmarks/ensemble.py --run q --out ens``: on
the quick preset at N = 100 about an hour on 2 cores (``--workers``).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from pathlib import Path

import numpy as np
import torch

from competency import seeds as streams
from competency.data import load_trajectories
from competency.evaluate import Evaluation, epistemic_share
from competency.experiment import (
    Given,
    forecast_chunk,
    forecast_name,
    instance_chunks,
    load_truth,
    prepare,
    truth_name,
)
from competency.metrics import paired_interval, rerun_brier
from competency.models import load_model, make_model, train
from competency.models.ensemble import Ensemble
from competency.presets import get_preset
from competency.stages import Stages


def score(f: np.ndarray, ev: Evaluation) -> np.ndarray:
    """``[B]`` Brier against ``ev``'s re-runs of probabilities ``f``."""
    return rerun_brier(f, ev.true_successes, ev.n_real)


def sampling_noise(p: np.ndarray, n: float) -> np.ndarray:
    """What drawing ``n`` forecasts adds to a Brier score on its own, estimated without bias
    from their frequency ``p``: p(1 - p) / (n - 1)."""
    return p * (1 - p) / (n - 1)


def _member(run: Path, out: Path, preset: str, variant: str, i: int) -> str:
    """Train member ``i`` (> 0) of ``variant``'s seed-only ensemble, as `train` trains it."""
    torch.set_num_threads(1)
    path = out / variant / f"member-{i}.pt"
    if path.exists():
        return str(path)
    p = get_preset(preset)
    data = load_trajectories(run / variant / "data.npz")
    seed = streams.member_seed(0, i)
    model = make_model("rvae", data, p.model_config("rvae"), seed=seed)
    train(model, data, p.train, seed=seed, progress=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    model.save(path)
    return str(path)


def _forecast(
    run: Path, preset: str, samples: int, variant: str, model_path: str, a: int, b: int
) -> np.ndarray:
    """The pooled (and each member's) probability of instances ``[a, b)``, by reproduce's
    own forecast stage (with every checkpoint given, `prepare` runs no stage of its own)."""
    torch.set_num_threads(1)
    p = get_preset(preset)
    folder = run / variant
    given = Given(checkpoints=[Path(model_path)], planner=folder / "planner.pt")
    ev = load_truth(folder / truth_name(p.n_real))
    rows = {k: v[a:b] for k, v in ev.params.items()}
    seed = streams.chunk_seed(0, int(ev.instance_seeds[a]))
    with tempfile.TemporaryDirectory() as tmp:
        setup = prepare(variant, p, Stages(Path(tmp), log=lambda _: None), given=given)
        [model] = setup.models.values()
        path = Path(tmp) / "chunk.npy"
        cpu = torch.device("cpu")
        forecast_chunk(path, model=model, policy=setup.policy, task=setup.task, s0=ev.s0[a:b],
                       params=rows, n_samples=samples, seed=seed, device=cpu)  # fmt: skip
        return np.load(path, allow_pickle=False)


class InProcess(Executor):
    """``--workers 1``: each job runs at once, in this process (no fork of a process whose
    torch threads have run)."""

    def submit(self, fn, /, *args, **kwargs):  # type: ignore[no-untyped-def]
        done: Future = Future()
        done.set_result(fn(*args, **kwargs))
        return done


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, required=True, help="a finished reproduce folder")
    ap.add_argument("--out", type=Path, required=True, help="members and forecasts go here")
    ap.add_argument("--preset", default="quick", help="the folder's preset")
    ap.add_argument("--samples", type=int, default=100, help="N of its forecast-rvae-n<N>.npy")
    ap.add_argument("--members", type=int, default=5)
    ap.add_argument("--variants", default=None, help="comma-separated (default: the folder's)")
    ap.add_argument("--workers", type=int, default=2, help="processes (1: this one)")
    args = ap.parse_args(argv)
    p = get_preset(args.preset)
    variants = (
        args.variants.split(",")
        if args.variants
        else sorted(d.name for d in args.run.iterdir() if (d / "rvae.pt").exists())
    )
    single = {v: args.run / v / forecast_name("rvae", args.samples) for v in variants}
    for path in single.values():
        if not path.exists():
            raise SystemExit(f"{path} is missing: reproduce --samples {args.samples} first")
    t0 = time.perf_counter()
    chunks = instance_chunks(p.n_instances, p.chunk)
    with ProcessPoolExecutor(args.workers) if args.workers > 1 else InProcess() as pool:
        v0, (a, b) = variants[0], chunks[0]
        model0 = str(args.run / v0 / "rvae.pt")
        again = pool.submit(_forecast, args.run, args.preset, args.samples, v0, model0, a, b)
        if not np.array_equal(again.result(), np.load(single[v0])[a:b]):
            raise SystemExit(f"{v0}: the single model's first chunk differs from the folder's")
        print(f"{v0}: the single model's chunk [{a}, {b}) forecast again: identical", flush=True)
        trained = {
            (v, i): pool.submit(_member, args.run, args.out, args.preset, v, i)
            for v in variants
            for i in range(1, args.members)
        }
        ensembles = {v: args.out / v / f"rvae-x{args.members}.pt" for v in variants}
        for v in variants:
            paths = [trained[v, i].result() for i in range(1, args.members)]
            if not ensembles[v].exists():  # a rerun's is there already
                members = [load_model(m) for m in [args.run / v / "rvae.pt", *paths]]
                Ensemble(members, bootstrap=False).save(ensembles[v])
        print(f"members trained or found ({time.perf_counter() - t0:.0f} s)", flush=True)
        saved = {
            v: args.out / v / forecast_name(f"rvae-x{args.members}", args.samples) for v in variants
        }
        parts = {
            (v, a): pool.submit(
                _forecast, args.run, args.preset, args.samples, v, str(ensembles[v]), a, b
            )
            for v in variants
            if not saved[v].exists()
            for a, b in chunks
        }
        for v in variants:
            if not saved[v].exists():
                np.save(saved[v], np.concatenate([parts[v, a].result() for a, _ in chunks]))
    rows = []
    for v in variants:
        forecasts = np.load(saved[v])
        ev = load_truth(args.run / v / truth_name(p.n_real))
        f, members = forecasts[:, 0], forecasts[:, 1:]
        one = np.load(single[v])
        sq_ens, sq_one = score(f, ev), score(one, ev)
        diff, lo, hi = paired_interval(sq_ens, sq_one)
        share = epistemic_share(members, args.samples)
        # the pooled forecast's noise: its E members' of N/E forecasts each, weighted 1 / E^2
        n = args.samples / args.members
        own = [float(np.mean(score(m, ev) - sampling_noise(m, n))) for m in members.T]
        noise = sampling_noise(members, n).sum(1) / args.members**2
        pooled = float(np.mean(sq_ens - noise))
        alone = float(np.mean(sq_one - sampling_noise(one, args.samples)))
        row = {
            "variant": v,
            "ensemble": float(sq_ens.mean()),
            "single": float(sq_one.mean()),
            "ensemble_minus_single": [diff, lo, hi],
            "oracle": float(ev.oracle),
            "epistemic_share": share,
            "less_sampling": {"ensemble": pooled, "single": alone, "members": own},
        }
        rows.append(row)
        print(
            f"{v}: x{args.members} {row['ensemble']:.4f}  single {row['single']:.4f}  "
            f"x{args.members} - single {diff:+.4f} [{lo:+.4f}, {hi:+.4f}]  "
            f"oracle {row['oracle']:.4f}  epistemic share {share:.1%}\n  less their sampling "
            f"noise: x{args.members} {pooled:.4f}  single {alone:.4f}  members "
            f"{' '.join(f'{b:.4f}' for b in own)} (mean {np.mean(own):.4f})"
        )
    seconds = time.perf_counter() - t0
    print(json.dumps({"members": args.members, "samples": args.samples, "rows": rows,
                      "seconds": seconds}))  # fmt: skip


if __name__ == "__main__":
    main()
