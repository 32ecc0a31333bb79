"""MPC planner throughput: model-steps per second vs a raw GRUCell at the same batch, and
seconds per action for K = 1, 100 and 3,200 planning problems, with peak memory.

One planner action for K problems rolls K x M candidates H steps through the planning
model (a deterministic RNN). Its rate is also given as a share of the machine's FLOP rate
(a large fp32 matmul), counting the planning model's matmuls (the GRU and its head) per
model step. On a CPU where the native kernel builds (`competency.native`), the largest K
is also timed on torch's ops (``COMPETENCY_NATIVE=0``), for the kernel's gain. With
``--precision bfloat16`` (or float16) the planner rolls its candidates out in that precision
(`MPCConfig.precision`), and the largest K is timed in float32 as well, with the largest
difference between the two precisions' actions from the same problems and noise, as a
share of the action range. The last line is JSON. Run: ``python benchmarks/planner.py``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import time
from dataclasses import replace

import torch

import competency as cp
from _flops import flop_rate, gru_cell_flops, step_flops
from competency import native
from competency.models.base import action_bounds
from competency.policies.mpc import CPU_ROWS, GPU_ROWS, PRECISIONS, MPCConfig, MPCPolicy
from competency.presets import get_preset


def peak_rss_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="quick", help="planning-model size from this preset")
    ap.add_argument("--candidates", type=int, default=MPCConfig.candidates, help="M")
    ap.add_argument("--horizon", type=int, default=MPCConfig.horizon, help="H")
    ap.add_argument("--problems", type=int, nargs="+", default=[1, 100, 3200], help="K values")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    ap.add_argument("--max-rows", type=int, default=0, help="MPCConfig.max_rows (0: default)")
    ap.add_argument("--precision", default="float32", choices=list(PRECISIONS))
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    task = cp.get_task("cartpole-stochastic")
    data = cp.collect(task.make_env(), 64, 20, seed=0)  # sizes and normalisation only
    model = cp.make_model("rnn", data, get_preset(args.preset).planner).to(device).eval()
    config = MPCConfig(
        horizon=args.horizon,
        candidates=args.candidates,
        max_rows=args.max_rows or None,
        precision=args.precision,
    )
    agent = MPCPolicy(model, task.reward, config)
    H, M = config.horizon, config.candidates

    def sync() -> None:
        if device.type == "cuda":
            torch.cuda.synchronize()

    def seconds_per_action(K: int, agent: MPCPolicy = agent) -> tuple[float, torch.Tensor]:
        """Seconds per action for K problems, and the first action taken."""
        obs = torch.as_tensor(data.obs[:, 0]).repeat(K // 64 + 1, 1)[:K].to(device)
        carry = agent.reset(obs)
        carry, first = agent.act(carry, obs)  # warm up
        sync()
        if device.type == "cuda":
            torch.cuda.reset_peak_memory_stats()
        t0 = time.perf_counter()
        n = 3 if K <= 100 else 1
        for _ in range(n):
            carry, _ = agent.act(carry, obs)
        sync()
        return (time.perf_counter() - t0) / n, first

    low_precision = args.precision != "float32"  # autocast: torch's ops, not the kernel
    kernel = native.kernel_name() if device.type == "cpu" and not low_precision else "torch"
    results = {}
    firsts = {}
    for K in args.problems:
        sec, firsts[K] = seconds_per_action(K)
        mem = torch.cuda.max_memory_allocated() / 2**30 if device.type == "cuda" else peak_rss_gib()
        results[K] = {
            "seconds_per_action": sec,
            "model_steps_per_s": K * M * H / sec,
            "peak_gib": mem,
        }
        print(
            f"K = {K:5d}: {sec:8.3f} s per action, {K * M * H / sec:12,.0f} model-steps/s, "
            f"peak {'GPU' if device.type == 'cuda' else 'RSS'} {mem:.2f} GiB"
        )
    max_rows = config.max_rows or (GPU_ROWS if device.type == "cuda" else CPU_ROWS)
    rows = min(max_rows, max(args.problems) * M)
    cell = torch.nn.GRUCell(model.state_dim + model.action_dim, model.config.hidden).to(device)
    x = torch.randn(rows, model.state_dim + model.action_dim, device=device)
    gru = 0.0
    with torch.inference_mode():
        h = torch.zeros(rows, model.config.hidden, device=device)
        cell(x, h)
        for _ in range(3):  # best of three
            sync()
            t0 = time.perf_counter()
            for _ in range(H):
                h = cell(x, h)
            sync()
            gru = max(gru, rows * H / (time.perf_counter() - t0))
    best_k = max(args.problems)
    float32 = action_diff = None
    if low_precision:  # the same problems and noise in float32
        full = MPCPolicy(model, task.reward, replace(config, precision="float32"))
        float32, first = seconds_per_action(best_k, full)
        low, high = action_bounds(model, device)
        action_diff = ((firsts[best_k] - first).abs().max() / (high - low).max()).item()
        print(
            f"K = {best_k:5d} in float32: {float32:8.3f} s per action; the largest "
            f"difference of the first actions: {action_diff:.2e} of the action range"
        )
    torch_ops = None
    if kernel == "native":  # the same K on torch's ops, for the kernel's gain
        os.environ[native.ENV] = "0"
        native.kernels.cache_clear()
        torch_ops = seconds_per_action(best_k)[0]
        print(f"K = {best_k:5d} on torch ops: {torch_ops:8.3f} s per action")
    peak = flop_rate(device)
    flops = step_flops(model, torch.as_tensor(data.obs[:, 0]).to(device), model.action_dim)
    gru_flops = gru_cell_flops(cell)
    best = results[best_k]["model_steps_per_s"]
    print(f"raw GRUCell at {rows} rows: {gru:12,.0f} cell-steps/s")
    print(
        f"FLOP rate {peak / 1e9:.0f} GFLOP/s ({torch.get_num_threads()} threads); the planner "
        f"at K = {best_k}: {best * flops / 1e9:.1f} GFLOP/s ({flops:.0f} FLOPs a model "
        f"step), {best * flops / peak:.2f} of it"
    )
    print(
        json.dumps(
            {
                "device": str(device),
                "kernel": kernel,
                "precision": args.precision,
                "M": M,
                "H": H,
                "seconds_per_action": {
                    str(k): round(v["seconds_per_action"], 4) for k, v in results.items()
                },
                "peak_gib": round(max(v["peak_gib"] for v in results.values()), 2),
                "vs_gru_roofline": round(results[best_k]["model_steps_per_s"] / gru, 2),
                "gflops": round(peak / 1e9),
                "vs_flop_rate": round(best * flops / peak, 2),
                "gru_vs_flop_rate": round(gru * gru_flops / peak, 2),
                "native_vs_torch_ops": round(torch_ops / results[best_k]["seconds_per_action"], 2)
                if torch_ops
                else None,
                "vs_float32": round(float32 / results[best_k]["seconds_per_action"], 2)
                if float32
                else None,
                "action_diff_vs_float32": action_diff,
            }
        )
    )


if __name__ == "__main__":
    main()
