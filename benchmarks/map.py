"""Map speed: `competency map`'s 40 x 40 grid of CartPole with the LQR agent, the default
RVAE and N = 20 forecasts per cell (issue 31's target: at most 60 s on the slowest machine
kind here, a 2-core CPU whose 2,048-square fp32 matmul runs at about 67 GFLOP/s).

Prints the map's wall time, split into the forecast (32,000 rows over 200 steps, with the
trust check) and the rest, the machine's matmul rate measured in the same run, and the time
scaled to the 67 GFLOP/s machine by that rate (an estimate: a forecast step is not all
matmul). The last line is JSON. Run ``python benchmarks/map.py --model rvae.pt`` with a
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
    competency_map(model, task, agent, 2, 3, grid=4, n_samples=2)  # warm up
    t0 = time.perf_counter()
    cmap = competency_map(model, task, agent, 2, 3, grid=args.grid, n_samples=args.samples)
    wall = time.perf_counter() - t0
    rate = flop_rate(torch.device("cpu"))
    out = {
        "grid": args.grid,
        "samples": args.samples,
        "rows": args.grid**2 * args.samples,
        "seconds": wall,
        "matmul_gflops": rate / 1e9,
        "seconds_at_67_gflops": wall * rate / SLOW_MACHINE,
        "torch_threads": torch.get_num_threads(),
        "mean_p": float(np.mean(cmap.probability)),
    }
    print(
        f"{args.grid} x {args.grid} map, N = {args.samples}: {wall:.1f} s here "
        f"({rate / 1e9:.0f} GFLOP/s matmul); scaled to 67 GFLOP/s: "
        f"{out['seconds_at_67_gflops']:.1f} s (target 60 s)"
    )
    print(json.dumps(out))


if __name__ == "__main__":
    main()
