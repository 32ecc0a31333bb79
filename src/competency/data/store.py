"""``.npz`` save/load of `Trajectories` with a JSON metadata header (no pickles)."""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from competency._io import atomic_write, check_header, first_line, read_bytes, write_npz
from competency.errors import FileFormatError
from competency.types import Params, Trajectories
from competency.version import __version__

FORMAT_VERSION = 1
"""Bumped whenever the layout of a data file changes; other versions are refused."""

PARAM_PREFIX = "param_"
"""A task parameter ``name`` is stored as the array ``param_<name>`` of an ``.npz``."""


def param_arrays(params: Params) -> dict[str, np.ndarray]:
    """Task parameters (name -> ``[K, P]``) as ``.npz`` entries."""
    return {PARAM_PREFIX + k: np.asarray(v) for k, v in params.items()}


def read_params(z: Any) -> Params:
    """The task parameters stored in an open ``.npz`` by `param_arrays`."""
    return {k[len(PARAM_PREFIX) :]: z[k] for k in z.files if k.startswith(PARAM_PREFIX)}


def save_trajectories(data: Trajectories, path: str | Path) -> Path:
    """Write ``data`` to ``path`` (``.npz``) atomically, with its metadata and format version."""
    meta = {
        **data.meta,
        "format": "competency.trajectories",
        "format_version": FORMAT_VERSION,
        "package_version": __version__,
    }

    arrays = {
        "obs": data.obs,
        "actions": data.actions,
        "lengths": data.lengths,
        "meta": np.array(json.dumps(meta)),
        **param_arrays(data.params),
    }
    return atomic_write(path, lambda tmp: write_npz(tmp, arrays, compressed=True))


def load_trajectories(path: str | Path, env_id: str | None = None) -> Trajectories:
    """Read a data file written by `save_trajectories`.

    Args:
        path: the ``.npz`` file.
        env_id: when given, the file must have been collected on this env.

    Raises:
        FileFormatError: missing, corrupt (truncated or altered: every array's CRC-32 is
            checked), of another format version, or for another env.
        StorageError: the operating system refused to read it.
    """
    raw = read_bytes(path, "data file")
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            arrays = {k: z[k] for k in ("obs", "actions", "lengths")}
            params = read_params(z)
    except Exception as e:  # numpy, zipfile and zlib raise many types for a damaged file
        raise FileFormatError(
            f"{path} is not a competency data file, or is damaged ({first_line(e)})"
        ) from None
    check_header(
        meta, path, "competency.trajectories", FORMAT_VERSION, "data file", "collect it again"
    )
    if env_id is not None and meta.get("env_id") != env_id:
        raise FileFormatError(f"{path} holds data of env {meta.get('env_id')!r}, not {env_id!r}")
    return Trajectories(arrays["obs"], arrays["actions"], arrays["lengths"], meta, params)
