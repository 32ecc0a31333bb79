"""The WorldModel protocol, the shared normalisation, and checkpoints that cannot run code.

A world model is steppable, so that Algorithm 1 can interleave it with the policy:
``init_state(s0[K, S], generator) -> state``,
``step(state, a[K, A], generator) -> (state, s_next[K, S])``,
``loss(batch, anneal, generator) -> (scalar, metrics)``. States in and out are in the env's
own units; each model normalises inside and predicts the normalised change of state.
``step`` with ``generator=None`` is the model's deterministic mode (its mean prediction,
the latent at the prior's mode; for the RVAE's still dims the likelier of staying put or
moving, then the mean given that), which is how a planner uses any model.

The protocol is `WorldModel` itself, an abstract base: its required and optional parts are
declared there, and `competency.testing.check_world_model` checks a model against them.
"""

from __future__ import annotations

import hashlib
import inspect
import json
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar, NamedTuple, Protocol, runtime_checkable

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load, save
from torch import Tensor, nn

from competency._io import atomic_write, check_header, first_line, read_bytes
from competency.errors import ContractError, FileFormatError, InputError
from competency.types import Trajectories
from competency.version import __version__

CHECKPOINT_FORMAT = 2
"""Bumped whenever the layout of a checkpoint changes; other versions are refused (2: the
``"rvae"`` kind is the episode-latent model, the paper's is ``"rvae-paper"``). A kind's
config of an earlier version is converted or refused by its `WorldModel.read_config`."""


class Batch(NamedTuple):
    """Training sequences on one device.

    obs ``[Bt, T+1, S]``, actions ``[Bt, T, A]``, mask ``[Bt, T]`` (1 where step t is real).
    """

    obs: Tensor
    actions: Tensor
    mask: Tensor


class RecurrentState(NamedTuple):
    """A recurrent model's state: GRU hidden ``h [K, H]`` and current state ``s [K, S]``."""

    h: Tensor
    s: Tensor


STD_FLOOR = 1e-6
"""The smallest std a normalised dim gets (a dim constant in the data)."""


def real_steps(data: Trajectories) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """States ``[steps, S]``, actions ``[steps, A]`` and changes of state ``[steps, S]`` of
    the real (unpadded) steps of ``data``."""
    T = data.obs.shape[1] - 1
    mask = np.arange(T)[None, :] < data.lengths[:, None]  # [E, T]
    return data.obs[:, :-1][mask], data.actions[mask], (data.obs[:, 1:] - data.obs[:, :-1])[mask]


def floored_std(x: np.ndarray) -> np.ndarray:
    """``[D]`` the std of ``x [steps, D]`` per dim, floored at `STD_FLOOR`."""
    return np.maximum(x.std(0), STD_FLOOR)


class Normaliser(nn.Module):
    """Per-dimension mean and std of states, actions and state changes, from training data."""

    def __init__(self, state_dim: int, action_dim: int):
        super().__init__()
        for name, dim in (("s", state_dim), ("a", action_dim), ("d", state_dim)):
            self.register_buffer(f"{name}_mean", torch.zeros(dim))
            self.register_buffer(f"{name}_std", torch.ones(dim))

    def fit(self, data: Trajectories) -> None:
        """Statistics over the real (unpadded) steps of ``data``."""
        s, a, d = real_steps(data)
        for name, x in (("s", s), ("a", a), ("d", d)):
            getattr(self, f"{name}_mean").copy_(torch.as_tensor(x.mean(0)))
            getattr(self, f"{name}_std").copy_(torch.as_tensor(floored_std(x)))

    def inputs(self, s: Tensor, a: Tensor) -> Tensor:
        """``[..., S + A]`` normalised state and action."""
        return torch.cat([(s - self.s_mean) / self.s_std, (a - self.a_mean) / self.a_std], -1)

    def delta(self, s: Tensor, s_next: Tensor) -> Tensor:
        """``[..., S]`` normalised change of state (the models' target)."""
        return (s_next - s - self.d_mean) / self.d_std

    def next_state(self, s: Tensor, delta: Tensor) -> Tensor:
        """``[..., S]`` the state after a normalised change ``delta``."""
        return s + delta * self.d_std + self.d_mean


STILL_TOL = 1e-5
"""A state dim stands still in a step where it changes by at most this fraction of its
changes' std over the training data (a ball at rest moves by float rounding only)."""
STILL_SHARE = 0.05
"""A state dim that stands still on at least this share of the training steps is one the
data show at rest (`ModelInfo.still`)."""


def stood_still(d: Any, d_std: Any) -> Any:
    """``[..., S]`` True where a dim's change ``d`` is nil (`STILL_TOL` of the std of its
    changes, ``d_std``); arrays or tensors alike."""
    return abs(d) <= STILL_TOL * d_std


@dataclass(frozen=True)
class ModelInfo:
    """What a model was trained on; recorded in its checkpoint and checked on use."""

    env_id: str
    state_dim: int
    action_dim: int
    action_low: tuple[float, ...]
    action_high: tuple[float, ...]
    variant: str | None = None
    still: tuple[int, ...] = ()
    """The state dims the training data show standing still on at least `STILL_SHARE` of
    their steps (a ball at rest, a joint held at its limit; none before competency 0.7)."""

    def __post_init__(self) -> None:
        still = list(self.still)
        if still != sorted(set(still)) or any(
            not isinstance(i, int) or not 0 <= i < self.state_dim for i in still
        ):
            raise InputError(
                f"still dims must be distinct state dims in [0, {self.state_dim}) in order, "
                f"got {still}"
            )

    @classmethod
    def from_data(cls, data: Trajectories) -> ModelInfo:
        m = data.meta
        A = data.action_dim
        d = real_steps(data)[2]
        share = stood_still(d, floored_std(d)).mean(0) if len(d) else np.zeros(data.state_dim)
        return cls(
            env_id=str(m.get("env_id", "unknown")),
            state_dim=data.state_dim,
            action_dim=A,
            action_low=tuple(m.get("action_low", [-np.inf] * A)),
            action_high=tuple(m.get("action_high", [np.inf] * A)),
            variant=m.get("variant"),
            still=tuple(int(i) for i in np.flatnonzero(share >= STILL_SHARE)),
        )


@runtime_checkable
class WarmedUp(Protocol):
    """An optional part of a model's config: a loss that anneals over the first ``warmup``
    share of training (a KL warm-up), during which `train` keeps no model as its best."""

    warmup: float


class WorldModel(nn.Module, ABC):
    """The world-model protocol, and the base of our models: normalisation, dims, checkpoints.

    Required: ``kind``, ``init_state`` and ``step`` (shapes below); a model is made with a
    `ModelInfo`, whose dims and action bounds forecasts check against. Optional parts,
    declared here with their defaults, which a subclass overrides where it differs:

    - ``stochastic`` (True): False declares that ``step`` ignores its generator, so a
      forecast under a deterministic policy runs one trajectory per instance, not N.
    - ``init_takes_generator``: whether ``init_state`` takes the generator (a latent drawn
      once per trajectory). Undeclared, it is read once from ``init_state``'s signature
      when the class is defined, so a model whose ``init_state(s0)`` takes none works; a
      declared True that the signature contradicts is refused there.
    - ``loss`` (none: such a model forecasts but cannot be trained) and ``fit_prior``
      (nothing to fit).
    - ``rollout`` (``step`` in a loop, deterministic mode): what a planner scores by.
    - ``name`` (the kind; an ensemble's ``"rvae-x5"``), ``n_members`` (1; an `Ensemble`'s
      E) and ``norm`` (a `Normaliser`, or None: no bounds on forecast states).

    Subclasses set ``kind`` and ``Config``; our three differ only inside their own files.
    A model made without a config gets its kind's defaults, ``Config()``.
    """

    kind: ClassVar[str]
    Config: ClassVar[type | None] = None
    """The kind's config dataclass (None: a model without settings, a test's exact physics)."""
    stochastic: ClassVar[bool] = True
    init_takes_generator: ClassVar[bool] = True
    norm: Normaliser | None

    @classmethod
    def read_config(cls, header: dict[str, Any]) -> Any:
        """The `Config` of a checkpoint's ``header`` (`load_model`); a kind whose config
        changed converts an earlier version's settings here, or refuses them in one line."""
        return cls.Config(**header["config"])

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        takes = _takes_generator(cls.init_state)
        if "init_takes_generator" not in vars(cls):
            cls.init_takes_generator = takes
        elif cls.init_takes_generator and not takes:
            raise ContractError(
                f"{cls.__name__} declares init_takes_generator = True but its "
                "init_state(s0) takes no generator"
            )

    def __init__(self, info: ModelInfo, config: Any = None):
        super().__init__()
        self.info = info
        self.config = self.Config() if config is None and self.Config is not None else config
        self.norm = Normaliser(info.state_dim, info.action_dim)

    @property
    def state_dim(self) -> int:
        return self.info.state_dim

    @property
    def action_dim(self) -> int:
        return self.info.action_dim

    @property
    def device(self) -> torch.device:
        if self.norm is not None:
            return self.norm.s_mean.device
        tensors = [*self.parameters(), *self.buffers()]
        return tensors[0].device if tensors else torch.device("cpu")

    @property
    def name(self) -> str:
        """How forecasts and reports name the model: its kind, unless set."""
        return self.__dict__.get("_name") or self.kind

    @name.setter
    def name(self, value: str) -> None:
        self.__dict__["_name"] = value

    @property
    def n_members(self) -> int:
        """How many models stand behind this one (an `Ensemble`'s E)."""
        return 1

    @property
    def noise_scale(self) -> Tensor | None:
        """The factor on the std of every draw a forecast's step makes, fitted where the
        data's episodes end (`competency.dispersion.fit_dispersion`, buffer ``dispersion``,
        saved with the weights); None: not fitted, the draws as trained."""
        return self._buffers.get("dispersion")

    @abstractmethod
    def init_state(self, s0: Tensor, generator: torch.Generator | None = None) -> Any:
        """The model's state for starting states ``s0 [K, S]``; a model with a latent drawn
        once per trajectory draws it here with ``generator`` (``None``: the prior's mode).

        The state is ``s0`` itself (a tensor) or a NamedTuple whose field ``s`` is the
        current state ``[K, S]`` (forecasts replace it by the state they keep in bounds)."""

    @abstractmethod
    def step(self, state: Any, a: Tensor, generator: torch.Generator | None) -> tuple[Any, Tensor]:
        """Advance by actions ``a [K, A]``; returns the new state and ``s_next [K, S]``
        (float32, on ``a``'s device; the new state's ``s`` is ``s_next``).

        Samples with ``generator`` only (same stream, same draws); ``None`` gives the
        deterministic (mean) prediction.
        """

    def rollout(self, state: Any, actions: Tensor) -> Tensor:
        """States ``[K, T, S]`` after each of the actions ``actions [K, T, A]`` from
        ``state``, in the deterministic mode: what a planner scores its candidates by."""
        states = actions.new_empty(*actions.shape[:2], self.state_dim)
        for t in range(actions.shape[1]):
            state, states[:, t] = self.step(state, actions[:, t], None)
        return states

    def loss(
        self, batch: Batch, anneal: float = 1.0, generator: torch.Generator | None = None
    ) -> tuple[Tensor, dict[str, float]]:
        """Training loss on ``batch``; ``anneal`` in [0, 1] is the training progress.
        Returns a scalar tensor and named floats to log."""
        raise ContractError(f"the {self.kind} model declares no loss: it cannot be trained")

    def fit_prior(self, batch: Batch) -> None:
        """Called by `train` with the training episodes once the kept weights are in place:
        a model whose prior is fitted to the data (the RVAE's episode prior) fits it here."""

    def checkpoint_header(self) -> dict[str, Any]:
        """What a checkpoint says about the model beside its tensors."""
        return {
            "format": "competency.model",
            "format_version": CHECKPOINT_FORMAT,
            "kind": self.kind,
            "config": asdict(self.config),
            "info": asdict(self.info),
            "package_version": __version__,
        }

    def save(self, path: str | Path) -> Path:
        """Write weights, config, normalisation and provenance to one safetensors file, with
        a hash of its header and tensors that `read_checkpoint` checks (`CHECKSUM`)."""
        header = self.checkpoint_header()
        tensors = {k: v.detach().cpu().contiguous() for k, v in self.state_dict().items()}
        # the tensors' bytes do not depend on the metadata (their offsets count from the end
        # of the header), so the hash of a first serialisation holds for the second
        body = _tensor_bytes(save(tensors, metadata={"competency": json.dumps(header)}))
        header[CHECKSUM] = _checksum(header, body)
        data = save(tensors, metadata={"competency": json.dumps(header)})
        return atomic_write(path, lambda tmp: tmp.write_bytes(data))


CHECKSUM = "sha256"
"""The checkpoint header's entry with the SHA-256 of the rest of the header and of the
tensors' bytes (a checkpoint written before competency checked it has none, and is read
unchecked). One metadata entry, not two: safetensors writes its metadata in no fixed order,
and the same model must give the same bytes (the stage store's hash)."""


def _tensor_bytes(data: bytes) -> memoryview:
    """The tensors' bytes of a safetensors file: all that follows its 8-byte header length
    and its JSON header."""
    n = int.from_bytes(data[:8], "little")
    return memoryview(data)[8 + n :]


def _checksum(header: dict[str, Any], body: bytes | memoryview) -> str:
    rest = {k: v for k, v in header.items() if k != CHECKSUM}
    h = hashlib.sha256(json.dumps(rest, sort_keys=True).encode())
    h.update(body)
    return h.hexdigest()


def read_checkpoint(path: str | Path) -> tuple[dict[str, Any], dict[str, Tensor]]:
    """The JSON header and tensors of a checkpoint; never unpickles anything, and refuses a
    checkpoint whose bytes differ from those it was written with (`CHECKSUM`).

    Raises:
        FileFormatError: missing, not a competency checkpoint, truncated or altered.
        StorageError: the operating system refused to read it.
    """
    data = read_bytes(path, "checkpoint")
    try:
        tensors = load(data)
        n = int.from_bytes(data[:8], "little")
        meta = json.loads(data[8 : 8 + n]).get("__metadata__") or {}
        header = json.loads(meta["competency"])
        if not isinstance(header, dict):
            raise ValueError("its competency header is not a JSON object")
    except (SafetensorError, KeyError, ValueError, TypeError, AttributeError) as e:
        raise FileFormatError(
            f"{path} is not a competency checkpoint (safetensors with a competency header): "
            f"{first_line(e)}"
        ) from None
    if CHECKSUM in header and header[CHECKSUM] != _checksum(header, _tensor_bytes(data)):
        raise FileFormatError(
            f"{path} is damaged: its bytes are not those it was written with (its SHA-256 "
            "differs from the one in its header); retrain it or restore a copy"
        )
    check_header(header, path, "competency.model", CHECKPOINT_FORMAT, "checkpoint", "retrain it")
    return header, tensors


def _takes_generator(init_state: Any) -> bool:
    """Whether an ``init_state`` takes a generator (read once, when a class is defined)."""
    try:
        return "generator" in inspect.signature(init_state).parameters
    except (TypeError, ValueError):  # no signature to read: a builtin
        return True


def init_model_state(model: WorldModel, s0: Tensor, generator: torch.Generator | None) -> Any:
    """``model.init_state(s0, generator)``, or ``init_state(s0)`` for a model that declares
    ``init_takes_generator = False`` (`WorldModel`)."""
    if model.init_takes_generator:
        return model.init_state(s0, generator)
    return model.init_state(s0)


def map_state_s(state: Any, s: Tensor) -> Any:
    """The model state with its current state ``s`` replaced (a bare tensor state is ``s``)."""
    if isinstance(state, Tensor):
        return s
    try:
        return state._replace(s=s)
    except (AttributeError, TypeError, ValueError):  # not a NamedTuple with a field s
        raise ContractError(
            f"a WorldModel state is a {type(state).__name__}; the contract is a tensor s "
            "[K, S] or a NamedTuple with a field s [K, S]"
        ) from None


def action_bounds(model: WorldModel, device: torch.device) -> tuple[Tensor, Tensor]:
    """``[A]`` low and high action bounds the model was trained within, on ``device``."""
    low = torch.tensor(model.info.action_low, dtype=torch.float32, device=device)
    high = torch.tensor(model.info.action_high, dtype=torch.float32, device=device)
    return low, high


def check_states(s: Any, dim: int, what: str = "starting states") -> Tensor:
    """``[K, dim]`` float32 tensor from ``s``, or a one-line error naming the problem."""
    t = torch.as_tensor(np.asarray(s, dtype=np.float32) if not isinstance(s, Tensor) else s)
    if t.ndim != 2 or t.shape[1] != dim:
        raise InputError(f"{what} must have shape [K, {dim}], got {list(t.shape)}")
    if not torch.isfinite(t).all():
        raise InputError(f"{what} contain NaN or inf")
    return t.float()


def check_step(out: Any, K: int, S: int, source: str) -> tuple[Any, Tensor]:
    """``(state, s_next)`` from what ``step`` returned, or a `ContractError` naming the
    broken part in one line (``source``: which model). Cheap: nothing waits on a GPU."""
    if type(out) not in (tuple, list) or len(out) != 2:
        raise ContractError(
            f"{source} WorldModel.step returned a {type(out).__name__}; the contract is "
            "a pair (state, s_next [K, S])"
        )
    state, s = out
    if not isinstance(s, Tensor):
        raise ContractError(
            f"{source} WorldModel.step returned s_next as a {type(s).__name__}; the contract "
            f"is a float32 tensor [K, S] = [{K}, {S}]"
        )
    if s.shape != (K, S):
        raise ContractError(
            f"{source} WorldModel.step returned s_next of shape {list(s.shape)}; the "
            f"contract is [K, S] = [{K}, {S}]"
        )
    if not s.is_floating_point():
        raise ContractError(
            f"{source} WorldModel.step returned s_next of dtype {s.dtype}; the contract is float32"
        )
    return state, s
