"""World models behind one protocol (`WorldModel`), an explicit registry, and training."""

from __future__ import annotations

import re
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

from competency.errors import FileFormatError, InputError, unknown
from competency.models.base import Batch, ModelInfo, WorldModel, read_checkpoint
from competency.models.ensemble import Ensemble
from competency.models.gaussian_mlp import MLPConfig, ProbabilisticMLP
from competency.models.rnn import DeterministicRNN, RNNConfig
from competency.models.rvae import RecurrentVAE, RVAEConfig
from competency.models.rvae_paper import PaperRVAE, PaperRVAEConfig
from competency.models.train import DivergenceError, TrainConfig, TrainResult, train
from competency.seeds import member_seed
from competency.support import make_room_for_support
from competency.types import Trajectories

MODELS: dict[str, type[WorldModel]] = {
    "rvae": RecurrentVAE,
    "rnn": DeterministicRNN,
    "mlp": ProbabilisticMLP,
    "rvae-paper": PaperRVAE,
}
"""Model kinds by name: recurrent VAE, deterministic RNN, probabilistic MLP, and the paper's
own recurrent VAE."""

COMPARED = ("rvae", "rnn", "mlp")
"""The kinds every evaluation compares by default: the paper's three (``"rvae-paper"`` on
request)."""

__all__ = [
    "COMPARED",
    "MODELS",
    "Batch",
    "DivergenceError",
    "Ensemble",
    "MLPConfig",
    "PaperRVAEConfig",
    "ModelInfo",
    "RNNConfig",
    "RVAEConfig",
    "TrainConfig",
    "TrainResult",
    "WorldModel",
    "load_model",
    "make_model",
    "parse_name",
    "train",
]


ENSEMBLE_NAME = re.compile(r"^(?P<kind>.+)-x(?P<members>[0-9]+)$")
"""``"rvae-x5"``: an ensemble of five ``"rvae"`` models, wherever a model kind is named."""


def parse_name(name: str) -> tuple[str, int | None]:
    """``"rvae-x5"`` -> ``("rvae", 5)``, ``"rvae"`` -> ``("rvae", None)``; an unknown kind
    or an ensemble of fewer than one member is a one-line error."""
    match = ENSEMBLE_NAME.match(name)
    kind, members = (match["kind"], int(match["members"])) if match else (name, None)
    if kind not in MODELS:
        raise unknown("model", name, [*MODELS, "<kind>-x<E> (an ensemble of E)"])
    if members is not None and members < 1:
        raise InputError(f"an ensemble needs at least one member, got {name!r}")
    return kind, members


def _model_class(kind: str) -> type[WorldModel]:
    if kind not in MODELS:
        raise unknown("model", kind, MODELS)
    return MODELS[kind]


def make_model(
    kind: str,
    data: Trajectories,
    config: Any = None,
    *,
    seed: int = 0,
    ensemble: int | None = None,
    bootstrap: bool = False,
    **overrides: Any,
) -> WorldModel:
    """A new world model of ``kind`` sized for ``data`` and normalised on it.

    Args:
        kind: ``"rvae"``, ``"rnn"``, ``"mlp"`` or ``"rvae-paper"``; ``"<kind>-x<E>"``
            (``"rvae-x5"``) is ``ensemble=E`` of that kind.
        data: training `Trajectories`; the state and action dims and the normalisation
            statistics come from it.
        config: the kind's config dataclass (e.g. `RVAEConfig`); defaults where omitted.
        seed: fixes the initial weights (the global torch stream is left as it was).
        ensemble: make an `Ensemble` of this many members of ``kind`` (None: one model);
            member ``i`` starts from the weights of seed `member_seed` ``(seed, i)``.
        bootstrap: an ensemble's members each train on their own bootstrap resample of
            the training episodes, as PETS's do (False, the default: all on the same
            episodes, differing in seed only, so that each member trains as the single
            model of its seed would; a resample keeps about 63% of the distinct episodes,
            which costs every member).
        **overrides: fields of that config to change (``hidden=64``).
    """
    kind, named = parse_name(kind)
    if named is not None:
        if ensemble is not None and ensemble != named:
            raise InputError(f"model {kind}-x{named} is an ensemble of {named}, not {ensemble}")
        ensemble = named
    if ensemble is not None:
        if isinstance(ensemble, bool) or not isinstance(ensemble, int) or ensemble < 1:
            raise InputError(f"an ensemble needs at least one member, got {ensemble!r}")
        members = [
            make_model(kind, data, config, seed=member_seed(seed, i), **overrides)
            for i in range(ensemble)
        ]
        return Ensemble(members, bootstrap=bootstrap)
    cls = _model_class(kind)
    if not np.all(np.isfinite(data.obs)) or not np.all(np.isfinite(data.actions)):
        raise InputError("training data contain NaN or inf")
    config = config or cls.Config()
    if overrides:
        names = {f.name for f in fields(config)}
        bad = sorted(set(overrides) - names)
        if bad:
            raise InputError(f"{kind} has no setting {bad[0]!r}; it has {', '.join(sorted(names))}")
        config = type(config)(
            **{**{f.name: getattr(config, f.name) for f in fields(config)}, **overrides}
        )
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        model = cls(ModelInfo.from_data(data), config)
    model.norm.fit(data)
    return model


def load_model(
    path: str | Path, device: str | torch.device = "cpu", env_id: str | None = None
) -> WorldModel:
    """Load a checkpoint written by ``model.save``; never unpickles.

    Args:
        path: the checkpoint file.
        device: where to put the weights.
        env_id: when given, the checkpoint must be for this env.

    Raises:
        FileFormatError: missing, corrupt, of another format, or for another env.
    """
    header, tensors = read_checkpoint(path)
    kind = header.get("kind")
    if kind not in MODELS:
        raise FileFormatError(f"{path} holds an unknown model kind {kind!r}")
    cls = MODELS[kind]
    try:
        info_d = header["info"]
        info = ModelInfo(
            **{
                **info_d,
                "action_low": tuple(info_d["action_low"]),
                "action_high": tuple(info_d["action_high"]),
                "still": tuple(info_d.get("still", ())),
            }
        )
        config = cls.read_config(header)
        if "ensemble" in header:
            E = header["ensemble"]
            if not isinstance(E, int) or E < 1:
                raise KeyError(f"ensemble of {E!r} members")
            model = Ensemble([cls(info, config) for _ in range(E)], bool(header["bootstrap"]))
        else:
            model = cls(info, config)
        make_room_for_support(model, tensors)
        model.load_state_dict(tensors)
    except (KeyError, TypeError, RuntimeError, InputError) as e:
        raise FileFormatError(
            f"{path} does not match a {kind} model: {str(e).splitlines()[0]}"
        ) from None
    if env_id is not None and info.env_id != env_id:
        raise FileFormatError(f"{path} is a model of env {info.env_id!r}, not {env_id!r}")
    return model.to(device).eval()
