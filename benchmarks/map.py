"""Map speed: `competency map`'s 40 x 40 grid of CartPole with the LQR agent, the default
RVAE and N = 20 forecasts per cell (issue 31's target: at most 60 s on the slowest machine
kind here, a 2-core CPU whose 2,048-square fp32 matmul runs at about 67 GFLOP/s).

Prints the wall time of the refined map (the default: N/4 forecasts per cell first, N where
a cell or a neighbour is not unanimous, 2N where it is uncertain) and of the flat one (N in
every cell, 32,000 rows over 200 steps), both with the trust check, their ratio, how far the
refined map's probabilities are from the flat map's, the machine's matmul rate measured in
the same run, and each time scaled to the 67 GFLOP/s machine by that rate (an estimate: a
forecast step is not all matmul). The map is over cart velocity and pole angle. The last
line is JSON. Run ``python benchmarks/map.py --model rvae.pt`` with a
default RVAE of cartpole-stochastic (`competency train DATA --model rvae`); without
``--model`` it trains one at the ``tiny`` preset's sizes first (the sizes do not change the
model's step cost, only its quality).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

import competency as cp
from _flops import flop_rate
from competency.maps import competency_map
from competency.presets import get_preset

SLOW_MACHINE = 67e9
"""FLOP/s of the slowest machine kind's 2,048-square fp32 matmul (issue 31)."""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, help="a default RVAE checkpoint of cartpole-stochastic")
    ap.add_argument("--grid", type=int, default=40)
    ap.add_argument("--samples", type=int, default=20)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    task = cp.get_task("cartpole-stochastic")
    if args.model is None:
        tiny = get_preset("tiny")
        data = cp.collect(task.make_env(), tiny.n_episodes, tiny.collect_horizon, seed=0)
        model = cp.make_model("rvae", data, seed=0)
        cp.train(model, data, tiny.train, seed=0, progress=False)
    else:
        model = cp.load_model(args.model)
    agent = task.make_agent("lqr")
    competency_map(model, task, agent, 1, 2, grid=4, n_samples=2)  # warm up
    maps, walls = {}, {}
    for refine in (True, False):  # refined (the default) and N in every cell, in one run
        t0 = time.perf_counter()
        maps[refine] = competency_map(model, task, agent, 1, 2, grid=args.grid,
                                      n_samples=args.samples, refine=refine)  # fmt: skip
        walls[refine] = time.perf_counter() - t0
    rate = flop_rate(torch.device("cpu"))
    fine, flat = maps[True], maps[False]
    gap = np.abs(fine.probability - flat.probability)
    sd = np.sqrt(np.clip(flat.probability * (1 - flat.probability), 1e-12, None) / args.samples)
    out = {
        "grid": args.grid,
        "samples": args.samples,
        "forecasts": {"refined": int(fine.samples.sum()), "flat": int(flat.samples.sum())},
        "seconds": {"refined": walls[True], "flat": walls[False]},
        "matmul_gflops": rate / 1e9,
        "seconds_at_67_gflops": {
            k: v * rate / SLOW_MACHINE
            for k, v in (("refined", walls[True]), ("flat", walls[False]))
        },  # fmt: skip
        "torch_threads": torch.get_num_threads(),
        "mean_abs_gap": float(gap.mean()),
        "cells_gap_over_3_sd": float((gap > 3 * sd + 1e-9).mean()),
        "settled_share": float((fine.samples < args.samples).mean()),
    }
    scaled = out["seconds_at_67_gflops"]
    print(
        f"{args.grid} x {args.grid} map, N = {args.samples}: refined {walls[True]:.1f} s "
        f"({out['forecasts']['refined']} forecasts), flat {walls[False]:.1f} s "
        f"({out['forecasts']['flat']}), ratio {walls[False] / walls[True]:.2f} "
        f"({rate / 1e9:.0f} GFLOP/s matmul here); scaled to 67 GFLOP/s: refined "
        f"{scaled['refined']:.1f} s, flat {scaled['flat']:.1f} s (target 60 s); mean |refined - "
        f"flat| {out['mean_abs_gap']:.3f}, cells beyond 3 sd of the flat map's sampling "
        f"{out['cells_gap_over_3_sd']:.1%}"
    )
    print(json.dumps(out))


if __name__ == "__main__":
    main()
