"""What a trained world model keeps of its data, for `competency.trust` to tell where a
forecast leaves it: a sample of the training transitions' normalised ``[s_t, a_t]``, the
radius within which held-out transitions find their k-th nearest neighbour in it, and,
where the data's episodes end before the horizon, where they end. `train` attaches it
(`attach_support`) and a checkpoint saves it with the weights."""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from competency.types import Trajectories

SUPPORT_POINTS = 4096
"""Training transitions kept as the data's support (fewer where the data hold fewer)."""
NEIGHBOURS = 5
"""A point's distance to the data is to its k-th nearest support point."""
QUANTILE = 0.99
"""The support's radius: this quantile of held-out training transitions' distances."""
ENDS_SHARE = 0.1
"""A side of a dim is one where the data's episodes end if this share of the states they
ended at lie beyond the range of the states they ran through."""
STILL = 1e-3
"""A dim whose states range over less than this (normalised) is one the data hold still
(InvertedDoublePendulum's constraint force, nonzero only at the end): it says nothing of
where episodes end."""


def transitions(model: torch.nn.Module, obs: Tensor, actions: Tensor) -> Tensor:
    """``[..., S + A]`` normalised ``[s_t, a_t]`` of ``obs [..., T+1, S]``, ``actions
    [..., T, A]`` (the last state has no action and is left out)."""
    return model.norm.inputs(obs[..., :-1, :], actions)


def knn(points: Tensor, support: Tensor, k: int, chunk: int = 8192) -> Tensor:
    """``[P]`` distance of each of ``points [P, D]`` to its k-th nearest ``support`` row."""
    out = []
    for i in range(0, len(points), chunk):
        d = torch.cdist(points[i : i + chunk], support)
        out.append(d.topk(min(k, support.shape[0]), largest=False).values[:, -1])
    return torch.cat(out) if out else points.new_zeros(0)


def normalised(model: torch.nn.Module, obs: Tensor) -> Tensor:
    """``[..., S]`` normalised states ``obs [..., S]``."""
    return (obs - model.norm.s_mean) / model.norm.s_std


@torch.no_grad()
def attach_support(model: torch.nn.Module, data: Trajectories, seed: int = 0) -> None:
    """Keep a sample of ``data``'s transitions in ``model`` (buffers ``support [M, S+A]``
    and ``support_radius []``, saved with its weights) for `trust`, and where episodes end
    before the horizon the normalised range beyond which they end (``support_ends [2, S]``:
    the low and high ends of each dim, -inf or inf where no episode ends beyond it)."""
    T = data.horizon
    real = np.arange(T)[None, :] < data.lengths[:, None]  # [E, T]
    obs = torch.as_tensor(data.obs, device=model.device)
    actions = torch.as_tensor(data.actions, device=model.device)
    points = transitions(model, obs, actions)[torch.as_tensor(real, device=model.device)]
    rng = np.random.default_rng(seed)
    order = torch.as_tensor(rng.permutation(len(points)), device=model.device)
    held = min(len(points) // 5, SUPPORT_POINTS // 4)
    kept = points[order[held : held + SUPPORT_POINTS]]
    if len(kept) <= NEIGHBOURS or held < 1:
        return  # too little data to say where it ends
    radius = torch.quantile(knn(points[order[:held]], kept, NEIGHBOURS), QUANTILE)
    model.register_buffer("support", kept)  # replaces one kept by an earlier training
    model.register_buffer("support_radius", radius)
    model._buffers.pop("support_ends", None)  # one kept by an earlier training
    early = np.flatnonzero(data.lengths < T)  # episodes the env ended
    if len(early):
        ran = normalised(model, obs[:, :-1][torch.as_tensor(real, device=model.device)])
        ends = normalised(model, obs[torch.as_tensor(early), torch.as_tensor(data.lengths[early])])
        low, high = ran.min(0).values, ran.max(0).values  # [S]
        varied = high - low > STILL
        below = varied & ((ends < low).float().mean(0) >= ENDS_SHARE)
        above = varied & ((ends > high).float().mean(0) >= ENDS_SHARE)
        inf = torch.full_like(low, torch.inf)
        bounds = torch.stack([torch.where(below, low, -inf), torch.where(above, high, inf)])
        model.register_buffer("support_ends", bounds)


def end_steps(model: torch.nn.Module, obs: Tensor) -> Tensor:
    """``[...]`` the first step ``t >= 1`` at which states ``obs [..., T+1, S]`` lie beyond
    the range where the data's episodes end (``support_ends``, `attach_support`), ``T + 1``
    where none does: where a run or a forecast ends as the data's episodes did."""
    bounds = model.support_ends
    return first_end(bounds, normalised(model, obs.to(bounds.device)))


def first_end(bounds: Tensor, states: Tensor) -> Tensor:
    """``[...]`` the index of the first of the normalised ``states [..., C, S]`` beyond
    ``bounds [2, S]`` (`support_ends`), ``C`` where none is; the first, a start, is never
    an end."""
    done = ((states < bounds[0]) | (states > bounds[1])).any(-1)  # [..., C]
    done[..., 0] = False
    first = done.to(torch.uint8).argmax(-1)
    return torch.where(done.any(-1), first, torch.full_like(first, done.shape[-1]))


def make_room_for_support(model: torch.nn.Module, tensors: dict[str, Tensor]) -> None:
    """Register the buffers that training adds and a checkpoint's ``tensors`` hold (the
    support's, ``support_ends``, the fitted noise scale ``dispersion``, or
    ``members.<i>.support`` of an ensemble) on ``model``, so that they load with it."""
    for key, value in tensors.items():
        path, _, name = key.rpartition(".")
        if name in ("support", "support_radius", "support_ends", "dispersion"):
            owner = model.get_submodule(path) if path else model
            owner.register_buffer(name, torch.empty_like(value))
