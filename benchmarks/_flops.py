"""The machine's FLOP rate and the FLOPs of a model step, for the benchmarks' ratios."""

from __future__ import annotations

import time

import torch


def flop_rate(device: torch.device, n: int = 2048, repeat: int = 20) -> float:
    """FLOP/s of a large fp32 matmul (``n x n`` by ``n x n``) on ``device``, best of
    ``repeat``: what this device can do at best."""
    a = torch.randn(n, n, device=device)
    b = torch.randn(n, n, device=device)
    a @ b  # warm up
    best = float("inf")
    for _ in range(repeat):
        if device.type == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        a @ b
        if device.type == "cuda":
            torch.cuda.synchronize()
        best = min(best, time.perf_counter() - t0)
    return 2 * n**3 / best


def gru_cell_flops(cell: torch.nn.GRUCell) -> int:
    """FLOPs of one step of ``cell`` per row: its two matmuls, ``[in] x [in, 3h]`` and
    ``[h] x [h, 3h]``, at 2 FLOPs a multiply-add (elementwise work not counted)."""
    return 6 * cell.hidden_size * (cell.input_size + cell.hidden_size)


def step_flops(model, s0: torch.Tensor, action_dim: int) -> float:
    """FLOPs of one `WorldModel.step` per row from ``s0 [K, S]``, as torch's FLOP counter
    counts them (its matmuls; elementwise work not counted)."""
    from torch.utils.flop_counter import FlopCounterMode

    gen = torch.Generator(device=s0.device).manual_seed(0)
    state = model.init_state(s0, gen)
    a = torch.zeros(len(s0), action_dim, device=s0.device)
    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        model.step(state, a, gen)
    return counter.get_total_flops() / len(s0)
