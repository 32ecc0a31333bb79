"""What the `paper` preset costs: time a slice of every stage at the paper's sizes on one
device and extrapolate to the whole `competency reproduce --preset paper`.

Per variant, at the paper's model sizes, N, R, M and H:
  * collect: ``--episodes`` random-action episodes, scaled to the preset's 20,000;
  * train: one epoch of each model and the planner on them, scaled to the preset's
    episodes and epochs (early stopping may end sooner: an upper bound);
  * truth: ``--instances`` instances x (1 + R) real runs of the MPC agent over the first
    ``--steps`` steps of the horizon, scaled to 1000 instances and the whole horizon;
  * forecast: the same instances x N forecasts by each model, scaled the same way.
Planning dominates truth and forecast and costs the same at every step, so their time
grows linearly in the steps. Untrained weights cost what trained ones do. With
``--workers W`` the extrapolation also divides the chunked stages (truth, forecasts) and
the trainings among W workers, as `--backend ray` runs them. The last line is JSON.

Run: ``python benchmarks/paper_slice.py --device cuda`` (GPU: `benchmarks/gpu.sh`), or on a
CPU with a thin slice: ``--instances 1 --steps 3``.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import torch

import competency as cp
from competency import native
from competency.evaluate import ground_truth
from competency.models import COMPARED
from competency.policies.mpc import PRECISIONS
from competency.presets import get_preset
from competency.tasks import VARIANTS


def timed(fn, *args, **kwargs) -> tuple[float, object]:
    """Seconds of ``fn(*args, **kwargs)`` (GPU work finished), and what it returned."""
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    if torch.cuda.is_available():
        torch.cuda.synchronize()
    return time.perf_counter() - t0, out


def stage_times(name: str, args: argparse.Namespace, device: torch.device) -> dict:
    """Stage -> (measured s, extrapolated s, workers it divides among) of one variant."""
    paper = get_preset("paper")
    paper = replace(paper, mpc=replace(paper.mpc, precision=args.precision))
    task = cp.get_task(name)
    steps = args.steps or task.horizon
    scale = (paper.n_instances / args.instances) * (task.horizon / steps)
    t_collect, data = timed(cp.collect, task.make_env(), args.episodes, 20, 0, task.name)
    models = {k: cp.make_model(k, data, paper.model_config(k), seed=0) for k in COMPARED}
    planner = cp.make_model("rnn", data, paper.planner, seed=1)
    one_epoch = replace(paper.train, epochs=1)
    t_train = {
        k: timed(cp.train, m, data, one_epoch, device=device, progress=False)[0]
        for k, m in {**models, "planner": planner}.items()
    }
    agent = task.build_agent(paper, planner.to(device), "mpc")
    t_truth, truth = timed(
        ground_truth, replace(task, horizon=steps), agent, args.instances, paper.n_real, 0, device
    )
    t_forecast = {
        k: timed(
            cp.forecast, m, agent, truth.s0, steps, paper.n_samples, 0,
            device=device, params=truth.params,
        )[0]
        for k, m in models.items()
    }  # fmt: skip
    epochs = paper.n_episodes / args.episodes * paper.train.epochs
    return {
        "collect": (t_collect, t_collect * paper.n_episodes / args.episodes, 1),
        **{f"train {k}": (t, t * epochs, len(t_train)) for k, t in t_train.items()},
        "truth": (t_truth, t_truth * scale, args.workers),
        **{f"forecast {k}": (t, t * scale, args.workers) for k, t in t_forecast.items()},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--instances", type=int, default=10, help="instances timed per variant")
    ap.add_argument("--steps", type=int, default=0, help="steps timed (0: the whole horizon)")
    ap.add_argument("--episodes", type=int, default=500, help="episodes collected and trained")
    ap.add_argument("--workers", type=int, default=1, help="extrapolate to W workers too")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's)")
    ap.add_argument("--precision", default="float32", choices=list(PRECISIONS), help="planner's")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    if device.type == "cpu":  # the planner kernel's build or load: once a process, not a stage
        native.kernels()
    rows, measured, one, spread = [], 0.0, 0.0, 0.0
    for name in args.variants.split(","):
        stages = stage_times(name, args, device)
        for stage, (m, e, _) in stages.items():
            print(f"{name:28s} {stage:16s} measured {m:8.1f} s, extrapolated {e / 3600:8.2f} h")
        measured += sum(m for m, _, _ in stages.values())
        one += sum(e for _, e, _ in stages.values())
        # W workers: the trainings side by side (the longest bounds them), the chunks of
        # truth and forecasts shared out; collection is one stage
        trainings = [e for k, (_, e, _) in stages.items() if k.startswith("train")]
        spread += stages["collect"][1] + max(max(trainings), sum(trainings) / args.workers)
        spread += sum(e / w for k, (_, e, w) in stages.items() if k.startswith(("truth", "fore")))
        rows.append({"variant": name, **{k: round(e) for k, (_, e, _) in stages.items()}})
    print(
        f"paper preset on {device} ({torch.get_num_threads()} threads): measured slice "
        f"{measured:.0f} s, extrapolated {one / 3600:.1f} h on one worker, "
        f"{spread / 3600:.1f} h on {args.workers}"
    )
    summary = {
        "device": str(device),
        "precision": args.precision,
        "threads": torch.get_num_threads(),
        "instances": args.instances,
        "steps": args.steps,
        "episodes": args.episodes,
        "workers": args.workers,
        "measured_s": round(measured, 1),
        "extrapolated_h": round(one / 3600, 1),
        "extrapolated_workers_h": round(spread / 3600, 1),
        "extrapolated_s_by_stage": rows,
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
