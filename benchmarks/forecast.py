"""Forecast throughput: batched Algorithm 1 vs the per-sample loop, and vs a raw GRUCell.

Prints model-steps per second (one model step = one trajectory advanced one time step,
policy included) for:
  * batched: `competency.forecast`, all B x N rows stepped together (chunked);
  * loop: Algorithm 1 as written, one sample at a time (batch of one);
  * roofline: a bare ``nn.GRUCell`` of the RVAE decoder's size at the same batch size;
  * with ``--ensemble E``: an ensemble of E such models at the same rows (each row one
    member's, the members stepped as one batched op), against the single model.
The last line is JSON with the ratios. Run: ``python benchmarks/forecast.py``.

``--memory N`` instead measures the peak memory of what `competency assess` does with N
samples of one CartPole instance over the whole horizon: the criteria and outcomes
evaluated chunk by chunk, 20 trajectories kept (`forecast(evaluate=..., keep=...)`), beside
what keeping every trajectory would take.
"""

from __future__ import annotations

import argparse
import json
import resource
import time

import torch

import competency as cp
from _flops import flop_rate, gru_cell_flops, step_flops
from competency.agent import bind_policy
from competency.forecast import forecast_rows
from competency.presets import get_preset


def rate(fn, steps: int, repeat: int = 3) -> float:
    """Best of ``repeat`` runs of ``fn``, in steps per second."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return steps / best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="rvae", choices=list(cp.MODELS))
    ap.add_argument("--preset", default="quick", help="model sizes from this preset")
    ap.add_argument("--instances", type=int, default=100, help="B")
    ap.add_argument("--samples", type=int, default=100, help="N (B x N rows in the batch)")
    ap.add_argument("--horizon", type=int, default=50, help="T steps per measurement")
    ap.add_argument("--loop-samples", type=int, default=10, help="samples timed in the loop")
    ap.add_argument("--ensemble", type=int, default=0, help="also time an ensemble of E")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    ap.add_argument("--memory", type=int, default=0, help="peak memory of N samples instead")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    task = cp.get_task("cartpole-stochastic")
    preset = get_preset(args.preset)
    data = cp.collect(task.make_env(), 64, 20, seed=0)  # sizes and normalisation only
    model = cp.make_model(args.model, data, preset.model_config(args.model)).to(device).eval()
    agent = task.make_agent()
    if args.memory:
        return memory(model, agent, task, data, args.memory, device)
    B, N, T = args.instances, args.samples, args.horizon
    s0 = torch.as_tensor(data.obs[:B, 0] if B <= 64 else data.obs[:, 0].repeat(B // 64 + 1, 0)[:B])

    def sync() -> None:
        if device.type == "cuda":
            torch.cuda.synchronize()

    def batched() -> None:
        cp.forecast(model, agent, s0, T, N, seed=0, device=device)
        sync()

    gen = torch.Generator(device=device).manual_seed(0)
    n_loop = args.loop_samples

    def loop() -> None:  # Algorithm 1 as written: for each sample, for each step
        for n in range(n_loop):
            forecast_rows(model, agent, s0[n % B : n % B + 1].to(device), T, gen)
        sync()

    hidden = getattr(model.config, "hidden", 128)
    extra = getattr(model.config, "latent", 0)
    cell = torch.nn.GRUCell(model.state_dim + model.action_dim + extra, hidden).to(device)
    x = torch.randn(B * N, model.state_dim + model.action_dim + extra, device=device)

    @torch.inference_mode()
    def roofline() -> None:
        h = torch.zeros(B * N, hidden, device=device)
        for _ in range(T):
            h = cell(x, h)
        sync()

    batched()  # warm up
    # a deterministic model under a deterministic agent steps one row per instance
    rows = B if not model.stochastic and bind_policy(agent).deterministic else B * N
    r_batched = rate(batched, rows * T)
    r_loop = rate(loop, n_loop * T, repeat=2)
    r_gru = rate(roofline, B * N * T)
    extra = {}
    if args.ensemble:
        config = preset.model_config(args.model)
        ens = cp.make_model(args.model, data, config, ensemble=args.ensemble).to(device).eval()

        def ensemble() -> None:
            cp.forecast(ens, agent, s0, T, N, seed=0, device=device)
            sync()

        ensemble()  # warm up
        r_ens = rate(ensemble, B * N * T)  # an ensemble forecasts every sample
        extra = {
            "ensemble": args.ensemble,
            "ensemble_steps_per_s": round(r_ens),
            "ensemble_vs_single": round(r_ens / r_batched, 2),
        }
    print(
        f"{args.model} (hidden {hidden}) on {device}, {torch.get_num_threads()} threads, "
        f"B x N = {B * N} rows, T = {T}"
    )
    print(f"  batched forecast : {r_batched:12,.0f} model-steps/s")
    print(f"  per-sample loop  : {r_loop:12,.0f} model-steps/s")
    print(f"  raw GRUCell      : {r_gru:12,.0f} cell-steps/s")
    peak = flop_rate(device)
    flops = step_flops(model, s0.to(device), model.action_dim)
    gru_flops = gru_cell_flops(cell)
    print(
        f"  FLOP rate {peak / 1e9:.0f} GFLOP/s: the forecast's model step ({flops:.0f} FLOPs) "
        f"at {r_batched * flops / peak:.2f} of it, the GRUCell at {r_gru * gru_flops / peak:.2f}"
    )
    if extra:
        print(
            f"  ensemble of {args.ensemble:<4} : {extra['ensemble_steps_per_s']:12,.0f} "
            "model-steps/s"
        )
    print(
        json.dumps(
            {
                "model": args.model,
                "rows": B * N,
                "device": str(device),
                "batched_steps_per_s": round(r_batched),
                "loop_steps_per_s": round(r_loop),
                "gru_steps_per_s": round(r_gru),
                "batched_vs_loop": round(r_batched / r_loop, 1),
                "vs_gru_roofline": round(r_batched / r_gru, 2),
                "gflops": round(peak / 1e9),
                "vs_flop_rate": round(r_batched * flops / peak, 2),
                "gru_vs_flop_rate": round(r_gru * gru_flops / peak, 2),
                **extra,
            }
        )
    )


def memory(model, agent, task, data, n: int, device: torch.device) -> None:
    """Peak RSS of `assess`'s forecast of ``n`` samples of one instance."""
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**10
    t0 = time.perf_counter()
    fc = cp.forecast(
        model, agent, data.obs[:1, 0], task.horizon, n, seed=0, device=device,
        evaluate=[task.success, *task.outcomes], keep=min(n, 20),
    )  # fmt: skip
    p = float(cp.probability(fc, task.success)[0])
    seconds = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**10
    full = n * ((task.horizon + 1) * model.state_dim + task.horizon * model.action_dim) * 4
    print(
        f"{args_line(model, device)}: {n:,} samples x {task.horizon} steps in {seconds:.0f} s, "
        f"peak RSS {peak:.0f} MiB ({before:.0f} MiB before the forecast); every trajectory "
        f"kept would be {full / 2**30:.1f} GiB"
    )
    print(json.dumps({"model": model.kind, "samples": n, "horizon": task.horizon, "p": p,
                      "seconds": round(seconds, 1), "peak_rss_mib": round(peak),
                      "rss_before_mib": round(before),
                      "all_trajectories_gib": round(full / 2**30, 1)}))  # fmt: skip


def args_line(model, device: torch.device) -> str:
    return f"{model.kind} on {device}, {torch.get_num_threads()} threads"


if __name__ == "__main__":
    main()
