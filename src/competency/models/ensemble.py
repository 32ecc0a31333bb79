"""An ensemble of world models of one kind, stepped as one batched op (TS-inf).

The members share a kind and a config and differ in their seed (initial weights, the
validation episodes each holds out, the batches) and, where ``bootstrap`` is set, in the
training episodes each one sees (a bootstrap resample of the training split; off by
default, as in Lakshminarayanan et al.'s deep ensembles, who found the seed alone better
than bagging). In a forecast each trajectory keeps one member from start to end (PETS'
TS-inf: the spread between members is the model's epistemic uncertainty, the spread within
one member its aleatoric noise): row ``r`` of a batch is member ``r mod E``
(`member_of_rows`), so a sample's member is a fixed function of its position.

The members do not step in a Python loop: their weights are stacked along a leading member
dim (`torch.func.stack_module_state`) and one member's ``step`` is mapped over it with
`torch.func.vmap`, so that E members at K/E rows each cost about what one model costs at K
rows. Rows are grouped by member with a reshape (row ``r`` to group ``r mod E``), padded to
a multiple of E by repeating the first rows.
"""

from __future__ import annotations

import copy
import warnings
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import Tensor, nn
from torch.func import functional_call, stack_module_state, vmap

from competency.errors import InputError
from competency.models.base import (
    Batch,
    Normaliser,
    WorldModel,
    init_model_state,
    map_state_s,
)


def member_of_rows(n_rows: int, n_members: int) -> np.ndarray:
    """``[n_rows]`` the ensemble member that forecasts each row: ``r mod E``."""
    return np.arange(n_rows) % n_members


class EnsembleState(NamedTuple):
    """An ensemble forecast's state: the members' own states grouped by member (every
    tensor ``[E, ceil(K/E), ...]``), the current state ``s [K, S]`` in row order, and the
    members' stacked weights and buffers."""

    inner: Any
    s: Tensor
    weights: tuple[dict[str, Tensor], dict[str, Tensor]]


class _Method(nn.Module):
    """Calls a method of the wrapped model by name, so that `functional_call` can run
    ``init_state`` and ``step`` (it runs ``forward`` only)."""

    def __init__(self, model: WorldModel):
        super().__init__()
        self.m = model

    def forward(self, method: str, *args: Any) -> Any:
        if method == "init_state":
            return init_model_state(self.m, *args)
        return self.m.step(*args)


def _group(x: Tensor, E: int) -> Tensor:
    """``[K, ...]`` rows to ``[E, ceil(K/E), ...]``: group g holds rows g, g + E, ..."""
    K = len(x)
    pad = -K % E
    if pad:
        x = torch.cat([x, x[torch.arange(pad, device=x.device) % K]])
    return x.reshape(-1, E, *x.shape[1:]).transpose(0, 1)


def _ungroup(x: Tensor, K: int) -> Tensor:
    """``[E, M, ...]`` back to the first ``K`` rows in row order (the inverse of `_group`)."""
    return x.transpose(0, 1).reshape(-1, *x.shape[2:])[:K]


class Ensemble(WorldModel):
    """E trained world models of one kind behind the `WorldModel` protocol.

    ``kind`` is the members' (``"rvae"``), so that an ensemble stands wherever its kind
    does; ``n_members`` says how many it holds and `name` names it (``"rvae-x5"``, the name
    `competency.models.make_model` takes). `competency.models.train` trains the members one
    after the other.
    """

    stochastic = True  # even of deterministic members, the samples of different members differ

    def __init__(self, members: Sequence[WorldModel], bootstrap: bool = False):
        nn.Module.__init__(self)
        if len(members) < 1:
            raise InputError("an ensemble needs at least one member")
        first = members[0]
        if any(type(m) is not type(first) or m.config != first.config for m in members):
            raise InputError("the members of an ensemble must be of one kind and one config")
        self.kind = first.kind
        self.Config = first.Config
        self.info = first.info
        self.config = first.config
        self.bootstrap = bootstrap
        self.members = nn.ModuleList(members)

    @property
    def n_members(self) -> int:
        return len(self.members)

    @property
    def name(self) -> str:
        return f"{self.kind}-x{self.n_members}"

    @property
    def norm(self) -> Normaliser:  # type: ignore[override]
        """The first member's normaliser: every member is normalised on the same data."""
        return self.members[0].norm

    def _weights(self) -> tuple[dict[str, Tensor], dict[str, Tensor]]:
        """The members' stacked weights and buffers; makes ``_method``, a weightless copy
        of a member outside the module tree (no state_dict entries) that `functional_call`
        runs with them (made anew each time: training adds buffers to the members)."""
        object.__setattr__(self, "_method", _Method(copy.deepcopy(self.members[0]).to("meta")))
        params, buffers = stack_module_state(list(self.members))
        return (
            {f"m.{k}": v for k, v in params.items()},
            {f"m.{k}": v for k, v in buffers.items()},
        )

    def init_state(self, s0: Tensor, generator: torch.Generator | None = None) -> EnsembleState:
        E = self.n_members
        weights = self._weights()

        def init(params: dict, buffers: dict, s: Tensor) -> Any:
            return functional_call(self._method, (params, buffers), ("init_state", s, generator))

        inner = vmap(init, randomness="different")(*weights, _group(s0, E))
        return EnsembleState(inner, s0, weights)

    def step(
        self, state: EnsembleState, a: Tensor, generator: torch.Generator | None
    ) -> tuple[EnsembleState, Tensor]:
        E, K = self.n_members, len(a)
        inner = map_state_s(state.inner, _group(state.s, E))

        def step(params: dict, buffers: dict, st: Any, act: Tensor) -> Any:
            return functional_call(self._method, (params, buffers), ("step", st, act, generator))

        randomness = "different" if generator is not None else "error"
        with warnings.catch_warnings():
            # torch maps gru_cell over the members by a loop of its own, and says so
            warnings.filterwarnings("ignore", "There is a performance drop", UserWarning)
            inner, s_next = vmap(step, randomness=randomness)(*state.weights, inner, _group(a, E))
        s_next = _ungroup(s_next, K)
        return EnsembleState(inner, s_next, state.weights), s_next

    def loss(
        self, batch: Batch, anneal: float = 1.0, generator: torch.Generator | None = None
    ) -> tuple[Tensor, dict[str, float]]:
        raise InputError("an ensemble trains member by member (competency.models.train)")

    def checkpoint_header(self) -> dict[str, Any]:
        """The members' header, and how many there are (their tensors are ``members.<i>.``)."""
        return {
            **super().checkpoint_header(),
            "ensemble": self.n_members,
            "bootstrap": self.bootstrap,
        }


def members_of(model: WorldModel) -> list[WorldModel]:
    """The models that step as ``model``: an `Ensemble`'s members, or the model alone (the
    first holds what every member holds alike: the normaliser, the data's support)."""
    return list(model.members) if isinstance(model, Ensemble) else [model]
