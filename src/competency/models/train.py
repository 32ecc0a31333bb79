"""One training loop for every world model: Adam with a cosine learning-rate decay, a
validation split, early stopping, gradient clipping, and the RVAE's beta schedule through
``anneal``."""

from __future__ import annotations

import copy
import io
import json
import math
import zipfile
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np
import torch

from competency._io import atomic_write, first_line, read_bytes
from competency._progress import progress_bar
from competency.errors import CompetencyError, FileFormatError, InputError
from competency.models.base import Batch, WarmedUp, WorldModel
from competency.models.ensemble import Ensemble
from competency.seeds import bootstrap_rng, member_seed
from competency.support import attach_support, make_room_for_support
from competency.types import Trajectories


@dataclass(frozen=True)
class TrainConfig:
    """Training settings shared by the three models."""

    epochs: int = 50
    """Passes over the training episodes (early stopping may end sooner)."""
    batch_size: int = 32
    """Episodes per gradient step."""
    lr: float = 2e-3
    """Adam learning rate."""
    weight_decay: float = 0.0
    """Adam weight decay."""
    val_fraction: float = 0.1
    """Share of episodes held out for validation and early stopping."""
    patience: int = 8
    """Epochs without a better validation loss before stopping (counted after warm-up)."""
    grad_clip: float = 10.0
    """Max global gradient norm."""
    lr_final: float = 0.05
    """Learning rate at the end of a cosine decay, as a fraction of ``lr`` (1: constant)."""

    def __post_init__(self) -> None:
        # written as "not x > 0" so that a NaN fails too
        if (
            self.batch_size < 1
            or not self.lr > 0
            or not self.grad_clip > 0
            or self.patience < 1
            or not self.weight_decay >= 0
        ):
            raise InputError(
                f"bad training settings: batch_size {self.batch_size}, lr {self.lr}, "
                f"grad_clip {self.grad_clip}, patience {self.patience}, weight_decay "
                f"{self.weight_decay}"
            )
        if not 0 <= self.val_fraction < 1:
            raise InputError(f"val_fraction must lie in [0, 1), got {self.val_fraction}")
        if not 0 <= self.lr_final <= 1:
            raise InputError(f"lr_final must lie in [0, 1], got {self.lr_final}")


@dataclass
class TrainResult:
    """What training did: per-epoch losses, the epoch whose weights were kept."""

    history: list[dict[str, float]] = field(default_factory=list)
    best_epoch: int = -1
    best_val: float = math.inf


class DivergenceError(CompetencyError):
    """A loss or gradient became NaN or inf."""


def _to_batch(data: Trajectories, device: torch.device) -> Batch:
    T = data.horizon
    mask = (np.arange(T)[None, :] < data.lengths[:, None]).astype(np.float32)
    return Batch(
        torch.as_tensor(data.obs, device=device),
        torch.as_tensor(data.actions, device=device),
        torch.as_tensor(mask, device=device),
    )


def _save_state(path: Path, payload: dict) -> None:
    """Write the training state atomically. torch serialises it in memory and Python writes
    the bytes: torch's own file writer turns a full disk into a RuntimeError ("unexpected
    pos"), Python's gives the OSError that `atomic_write` names in one line."""
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    atomic_write(path, lambda tmp: tmp.write_bytes(buffer.getbuffer()))


def _load_state(path: Path, device: torch.device) -> dict:
    """A training state written by `_save_state`; loaded without unpickling objects, after
    checking the CRC-32 of every record of its zip (torch's reader checks none of them)."""
    raw = io.BytesIO(read_bytes(path, "training state"))
    try:
        with zipfile.ZipFile(raw) as z:
            bad = z.testzip()
        if bad is not None:
            raise ValueError(f"the CRC-32 of its record {bad} does not match")
        raw.seek(0)
        saved = torch.load(raw, map_location=device, weights_only=True)
        saved["header"] = json.loads(saved["header"])
    except Exception as e:  # torch raises many types for a torn or foreign file
        raise FileFormatError(
            f"{path} is not a competency training state, or is damaged ({first_line(e)})"
        ) from None
    return saved


def _rows(batch: Batch, idx: torch.Tensor) -> Batch:
    return Batch(batch.obs[idx], batch.actions[idx], batch.mask[idx])


def train(
    model: WorldModel,
    data: Trajectories,
    config: TrainConfig | None = None,
    *,
    epochs: int | None = None,
    seed: int = 0,
    device: str | torch.device | None = None,
    progress: bool = True,
    state_path: str | Path | None = None,
    resume: bool = False,
) -> TrainResult:
    """Fit ``model`` to ``data`` in place and keep the weights of the best validation epoch.

    Args:
        model: a `WorldModel` made for this data (`make_model`); an `Ensemble`'s members
            train one after the other, each with its own seed (`member_seed`) and, where
            the ensemble bootstraps, its own resample of the training episodes.
        data: `Trajectories` ``[E, T+1, S]``; episodes are split into train and validation.
        config: training settings; ``epochs`` overrides its epoch count.
        seed: fixes the split, the batches and the model's sampling noise.
        device: where to train (default: the model's device).
        progress: show a progress bar with the losses.
        state_path: where to write the full training state after every epoch (weights,
            optimiser, schedule, random streams, history; an ensemble's finished members),
            atomically.
        resume: continue from ``state_path`` as if the run had never stopped; a run killed
            mid-epoch loses only that epoch.

    Raises:
        DivergenceError: a loss or gradient became NaN or inf (the state file keeps the
            last good epoch).
    """
    config = config or TrainConfig()
    n_epochs = config.epochs if epochs is None else epochs
    if n_epochs < 1:
        raise InputError(f"epochs must be >= 1, got {n_epochs}")
    if data.state_dim != model.state_dim or data.action_dim != model.action_dim:
        raise InputError(
            f"data has state/action dims {data.state_dim}/{data.action_dim}, the model "
            f"{model.state_dim}/{model.action_dim}"
        )
    if resume and state_path is None:
        raise InputError("resume needs the training state file (state_path)")
    device = torch.device(device) if device is not None else model.device
    run = partial(
        _train, data=data, config=config, n_epochs=n_epochs, device=device, progress=progress
    )
    if not isinstance(model, Ensemble):
        return run(model, seed=seed, state_path=state_path, resume=resume)
    E, first, finished = model.n_members, 0, []
    if resume:
        saved = _load_state(Path(state_path), device)
        first = saved["header"]["run"].get("member", [0, E])[0]
        finished = saved.get("finished", [])
        if len(finished) != first or first >= E:
            raise InputError(f"{state_path} is the state of another training run")
    results = []
    for i, member in enumerate(model.members):
        if i < first:
            make_room_for_support(member, finished[i])
            member.load_state_dict(finished[i])
            member.to(device).eval()
            results.append(TrainResult())
            continue
        results.append(
            run(
                member,
                seed=member_seed(seed, i),
                state_path=state_path,
                resume=resume and i == first,
                member=(i, E),
                finished=finished,
                bootstrap=model.bootstrap and E > 1,
            )
        )
        finished = [*finished, copy.deepcopy(member.state_dict())]
    model.eval()
    history = [{**row, "member": i} for i, r in enumerate(results) for row in r.history]
    best = [r.best_val for r in results if math.isfinite(r.best_val)]
    return TrainResult(
        history, max(r.best_epoch for r in results), float(np.mean(best)) if best else math.inf
    )


def _train(
    model: WorldModel,
    *,
    data: Trajectories,
    config: TrainConfig,
    n_epochs: int,
    seed: int,
    device: torch.device,
    progress: bool,
    state_path: str | Path | None,
    resume: bool,
    member: tuple[int, int] | None = None,
    finished: list[dict] | None = None,
    bootstrap: bool = False,
) -> TrainResult:
    """`train` of one model: ``member`` is its index and the ensemble's size, ``finished``
    the weights of the members trained before it (kept in the state file), ``bootstrap``
    resamples its training episodes."""
    model.to(device)
    rng = np.random.default_rng(seed)
    order = rng.permutation(data.n_episodes)
    n_val = max(1, int(round(config.val_fraction * data.n_episodes))) if data.n_episodes > 1 else 0
    val_idx, train_idx = order[:n_val], order[n_val:]
    if len(train_idx) == 0:
        raise InputError("need at least two episodes to train (one is held out)")
    if bootstrap:
        train_idx = bootstrap_rng(seed).choice(train_idx, len(train_idx), replace=True)
    full = _to_batch(data, device)
    val = _rows(full, torch.as_tensor(val_idx, device=device)) if n_val else None
    gen = torch.Generator(device=device).manual_seed(seed)  # reparameterisation noise
    opt = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    steps_per_epoch = math.ceil(len(train_idx) / config.batch_size)
    total_steps = max(1, n_epochs * steps_per_epoch)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt,
        lambda k: (
            config.lr_final
            + (1 - config.lr_final)
            * 0.5
            * (1 + math.cos(math.pi * min(k, total_steps) / total_steps))
        ),
    )
    warmup = model.config.warmup if isinstance(model.config, WarmedUp) else 0.0
    result = TrainResult()
    best_state = copy.deepcopy(model.state_dict())
    stale, start = 0, 0
    run_id = {
        "kind": model.kind,
        "config": repr(model.config),
        "train": repr(config),
        "epochs": n_epochs,
        "seed": seed,
        "data": list(data.obs.shape),
        **({"member": list(member)} if member is not None else {}),
    }
    if resume:
        saved = _load_state(Path(state_path), device)
        if saved["header"]["run"] != run_id:
            raise InputError(
                f"{state_path} is the state of another training run (model, "
                "settings, seed or data differ)"
            )
        model.load_state_dict(saved["model"])
        opt.load_state_dict(saved["opt"])
        sched.load_state_dict(saved["sched"])
        gen.set_state(saved["gen"].cpu())  # a generator's state is a CPU byte tensor
        best_state = saved["best"]
        h = saved["header"]
        rng.bit_generator.state = h["rng"]
        result.history, result.best_val, result.best_epoch = (
            h["history"],
            h["best_val"],
            h["best_epoch"],
        )
        stale, start = h["stale"], h["epoch"]
    with progress_bar(  # a line per epoch where stdout is not a terminal
        model.kind, n_epochs, progress, unit="epochs", start=start, each=True, keep=True
    ) as advance:
        for epoch in range(start, n_epochs if stale < config.patience else start):
            anneal = (epoch + 1) / n_epochs
            model.train()
            sums: dict[str, float] = {}
            perm = rng.permutation(train_idx)
            n_batches = 0
            for i in range(0, len(perm), config.batch_size):
                batch = _rows(full, torch.as_tensor(perm[i : i + config.batch_size], device=device))
                loss, metrics = model.loss(batch, anneal, gen)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                norm = torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
                if not (torch.isfinite(loss) and torch.isfinite(norm)):
                    bad = next((k for k, v in metrics.items() if not math.isfinite(v)), "gradient")
                    model.load_state_dict(best_state)
                    raise DivergenceError(
                        f"{model.kind} training diverged at epoch {epoch + 1}: "
                        f"{bad} is not finite; kept the last good weights"
                    )
                opt.step()
                sched.step()
                n_batches += 1
                for k, v in {"loss": loss.item(), **metrics}.items():
                    sums[k] = sums.get(k, 0.0) + v
            row = {k: v / n_batches for k, v in sums.items()}
            row["epoch"] = epoch + 1
            if val is not None:
                model.eval()
                with torch.no_grad():
                    val_gen = torch.Generator(device=device).manual_seed(seed + 1)
                    row["val"] = model.loss(val, 1.0, val_gen)[0].item()
            else:
                row["val"] = row["loss"]
            result.history.append(row)
            past_warmup = anneal >= warmup
            if past_warmup and row["val"] < result.best_val:
                result.best_val, result.best_epoch = row["val"], epoch + 1
                best_state = copy.deepcopy(model.state_dict())
                stale = 0
            elif past_warmup:
                stale += 1
            if state_path is not None:
                header = {
                    "run": run_id,
                    "epoch": epoch + 1,
                    "rng": rng.bit_generator.state,
                    "history": result.history,
                    "best_val": result.best_val,
                    "best_epoch": result.best_epoch,
                    "stale": stale,
                }
                _save_state(
                    Path(state_path),
                    {
                        "model": model.state_dict(),
                        "best": best_state,
                        "opt": opt.state_dict(),
                        "sched": sched.state_dict(),
                        "gen": gen.get_state(),
                        "header": json.dumps(header),
                        **({"finished": finished} if member is not None else {}),
                    },
                )
            shown = "  ".join(f"{k} {v:.3f}" for k, v in row.items() if k not in ("epoch",))
            advance(shown)
            if stale >= config.patience:
                break
    model.load_state_dict(best_state)
    model.eval()
    model.fit_prior(_rows(full, torch.as_tensor(train_idx, device=device)))
    attach_support(model, data)
    return result
