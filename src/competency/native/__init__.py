"""Native CPU kernels, compiled on this machine the first time they are needed.

One kernel today: the MPC planner's rollout of its deterministic RNN (`rnn_rollout`,
``rnn_rollout.cpp``), which runs a step's elementwise work in one pass per row instead of
a dozen passes of eager torch over the whole chunk (docs/results/speed.md, for what it gains).
It is built with torch's own extension builder (``torch.utils.cpp_extension``: a C++
compiler, and ninja, a dependency) under torch's extension cache (``TORCH_EXTENSIONS_DIR``, else
``~/.cache/torch_extensions``), in a folder named by a hash of the source, the flags,
torch's and Python's versions and this CPU's model and instruction sets, so that a cache
shared between unlike machines, or kept across a torch upgrade, never hands one another's
build.

Where it cannot be built (no compiler), or with ``COMPETENCY_NATIVE=0``, the planner runs
on torch ops, as before. The two agree up to float rounding (tested), not bit for bit:
the kernel folds the normalisation into the weights and computes exp by its own
polynomial, so a forecast planned with it is another draw of the same distribution, not
the same numbers; `kernel_name` goes into the keys of planning stages for that reason.
"""

from __future__ import annotations

import functools
import hashlib
import os
import platform
import shutil
import sys
import time
import warnings
from pathlib import Path
from types import ModuleType
from typing import Any

import torch
from torch import Tensor

ENV = "COMPETENCY_NATIVE"
"""Set to ``0`` to run the planner on torch ops only (no build)."""

SOURCE = Path(__file__).with_name("rnn_rollout.cpp")
FLAGS = ("-O3", "-march=native", "-fopenmp-simd", "-fno-math-errno", "-fno-trapping-math")
"""``-march=native``: the build is this CPU's own (AVX-512 here ran the kernel at twice the
rate of AVX2); ``-fopenmp-simd`` honours the loops' ``omp simd`` without OpenMP threads."""


def _cpu() -> str:
    """This CPU's model and instruction-set flags, for the build's name."""
    try:
        info = Path("/proc/cpuinfo").read_text()
        lines = [ln for ln in info.splitlines() if ln.startswith(("model name", "flags"))]
        return "\n".join(sorted(set(lines)))
    except OSError:
        return f"{platform.machine()} {platform.processor()}"


def _ninja_on_path() -> None:
    """Put the ``ninja`` package's binary (a dependency) on the PATH where no other is, as
    torch's builder calls it by name: a virtual environment not activated has its
    ``bin`` off the PATH."""
    if shutil.which("ninja") is None:
        try:
            import ninja
        except ImportError:
            return
        os.environ["PATH"] = os.pathsep.join([ninja.BIN_DIR, os.environ.get("PATH", "")])


STALE_LOCK_S = 900
"""A build lock older than this (s) was left by a killed build, not held by a running one."""


@functools.cache
def kernels() -> ModuleType | None:
    """The compiled kernels, built on first call (about 30 s here) and cached on disk; None
    where ``COMPETENCY_NATIVE=0`` or the build fails (one warning says why)."""
    if os.environ.get(ENV, "1").strip() == "0":
        return None
    source = SOURCE.read_bytes()
    ident = f"{FLAGS}{torch.__version__}{sys.version}{_cpu()}".encode()
    key = hashlib.sha256(source + ident).hexdigest()[:12]
    name = f"competency_native_{key}"
    try:
        from torch.utils.cpp_extension import get_default_build_root, load

        _ninja_on_path()
        root = Path(os.environ.get("TORCH_EXTENSIONS_DIR") or get_default_build_root())
        build = root / "competency" / name
        lock = build / "lock"  # torch's build baton: a build killed midway leaves it behind,
        # and every later load would wait on it forever; a real build takes 30 s to minutes
        if lock.exists() and time.time() - lock.stat().st_mtime > STALE_LOCK_S:
            lock.unlink(missing_ok=True)
        if not any(build.glob(f"{name}.*")):  # not yet built here
            print(
                "competency: building the native planner kernel (once per machine)",
                file=sys.stderr,
                flush=True,
            )
            build.mkdir(parents=True, exist_ok=True)
        return load(
            name,
            [str(SOURCE)],
            extra_cflags=list(FLAGS),
            build_directory=str(build),
            verbose=False,
        )
    except Exception as exc:  # no compiler, no ninja, a failed build: torch ops instead
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:200]
        warnings.warn(
            f"competency: the native planner kernel did not build ({first}); the planner "
            f"runs on torch ops (set {ENV}=0 to skip the build)",
            RuntimeWarning,
            stacklevel=2,
        )
        return None


def kernel_name() -> str:
    """``"native"`` where the kernel runs here, else ``"torch"``; planning stages' keys
    hold it, since the two differ in float rounding."""
    return "native" if kernels() is not None else "torch"


def rnn_rollout(model: Any, h: Tensor, s: Tensor, actions: Tensor) -> Tensor | None:
    """States ``[R, T, S]`` of the deterministic RNN ``model`` (`models.rnn`) from GRU state
    ``h [R, H]`` and state ``s [R, S]`` through ``actions [R, T, A]``, by the native kernel;
    None where it does not apply (not built, not float32 on a CPU, autograd on, a head
    other than one SiLU layer, under an autocast), and the caller steps the model instead."""
    if (
        s.device.type != "cpu"
        or torch.is_autocast_enabled("cpu")
        or {s.dtype, h.dtype, actions.dtype} != {torch.float32}
        or actions.device != s.device
        or torch.is_grad_enabled()
        or model.config.head_layers != 1
    ):
        return None
    ext = kernels()
    if ext is None:
        return None
    gru, (l1, _, l2), norm, S = model.gru, model.out, model.norm, model.state_dim
    H = gru.hidden_size
    # the input normalisation folded into the input gates: W ((x - m) / sd) = (W / sd) x - ...
    w = gru.weight_ih_l0 / torch.cat([norm.s_std, norm.a_std])  # [3H, S + A]
    bx = gru.bias_ih_l0 - w @ torch.cat([norm.s_mean, norm.a_mean])
    bx = torch.cat([bx[: 2 * H] + gru.bias_hh_l0[: 2 * H], bx[2 * H :]])
    # the change's de-normalisation folded into the output layer
    w2 = l2.weight * norm.d_std[:, None]
    b2 = l2.bias * norm.d_std + norm.d_mean
    return ext.rnn_rollout(
        s.contiguous(),
        h.contiguous(),
        actions.contiguous(),
        w[:, :S].t().contiguous(),
        w[:, S:].t().contiguous(),
        bx.contiguous(),
        gru.weight_hh_l0.contiguous(),
        gru.bias_hh_l0[2 * H :].contiguous(),
        l1.weight.contiguous(),
        l1.bias.contiguous(),
        w2.contiguous(),
        b2.contiguous(),
    )
