"""The files of a run in a stage store (``reproduce --out``, ``--stages``): each variant's
ground truth, its models' probabilities, Figure 5's outcome samples and the run's manifest.

A variant's folder holds the artefacts of every size it was run at (the sizes are in the
names: `truth_name`, `forecast_name`, `outcomes_name`), and one manifest, ``run.json``
(`RunManifest`), of the run that last finished there: which files are its own. Whatever
reads a store back (`competency.experiment.stored_run`, the benchmarks) reads the manifest;
the reports' ``results.json`` is written for people and never read back.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from competency._io import atomic_write, write_npz
from competency.data.store import param_arrays, read_params
from competency.errors import FileFormatError
from competency.evaluate import Evaluation

MANIFEST = "run.json"
"""The manifest's file in a variant's folder."""

MANIFEST_FORMAT, MANIFEST_VERSION = "competency-run", 1
"""What a manifest's ``format`` and ``format_version`` say."""


def _file_name(name: str) -> str:
    return name.replace(":", "_").replace("/", "_")


def truth_name(n_real: int) -> str:
    """The file of a variant's ground truth from ``n_real`` re-runs (``truth-r20.npz``):
    the sizes are in the names, so that runs at other sizes keep their artefacts beside
    these in one store instead of replacing them."""
    return f"truth-r{n_real}.npz"


def forecast_name(model: str, n_samples: int) -> str:
    """The file of model ``model``'s probabilities from ``n_samples`` forecasts per instance
    (``forecast-rvae-n20.npy``; `truth_name` says why the size is in it)."""
    return f"forecast-{_file_name(model)}-n{n_samples}.npy"


def outcomes_name(instance: int, n_real: int, n_samples: int) -> str:
    """The file of every outcome of instance ``instance`` from ``n_real`` real runs and
    ``n_samples`` forecasts per model (``outcomes-1000005-r6-n8.npz``, paper Figure 5)."""
    return f"outcomes-{instance}-r{n_real}-n{n_samples}.npz"


@dataclass(frozen=True)
class RunManifest:
    """What one variant's run left in its folder: its sizes and the names of its files
    (relative to the folder), written by `competency.experiment.run_variant`."""

    variant: str
    """The task's name (the folder's)."""
    agent: str
    """The agent assessed (`competency.tasks.Task.agent_name`)."""
    preset: str
    """The preset whose sizes the run used."""
    seed: int
    device: str
    """The torch device type of the models and forecasts (``"cpu"``)."""
    n_instances: int
    """B, the instances scored."""
    n_samples: int
    """N, forecasts per instance and model."""
    n_real: int
    """R, real re-runs per instance."""
    truth: str
    """The ground truth's file (`truth_name`)."""
    forecasts: dict[str, str]
    """Model name -> the file of its probabilities (`forecast_name`), in the run's order."""
    models: dict[str, str]
    """Model name -> its checkpoint: the store's file (``rvae.pt``) where the run trained
    it, else the path of the checkpoint given."""
    planner: str | None = None
    """The planning model's file or path (None: the agent plans with none)."""
    outcomes: str | None = None
    """Figure 5's samples (`outcomes_name`; None: none drawn)."""
    data: str | None = None
    """The data the models trained on, ``data.npz`` (random actions) or ``agent-data.npz``
    (the agent's episodes; None: every model was given)."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Anything else a caller records (kept as given)."""

    def to_json(self) -> str:
        record = {"format": MANIFEST_FORMAT, "format_version": MANIFEST_VERSION}
        return json.dumps({**record, **asdict(self)}, indent=2) + "\n"

    @classmethod
    def from_json(cls, text: str, where: str = "the manifest") -> RunManifest:
        """The manifest of ``text``; a one-line `FileFormatError` naming ``where`` if it is
        not one of this format."""
        try:
            record = json.loads(text)
        except ValueError as e:
            raise FileFormatError(f"{where} is not JSON ({e})") from None
        if not isinstance(record, dict) or record.get("format") != MANIFEST_FORMAT:
            raise FileFormatError(f"{where} is not a competency run manifest")
        if record.get("format_version") != MANIFEST_VERSION:
            raise FileFormatError(
                f"{where} has run manifest format version {record.get('format_version')}; "
                f"this competency reads version {MANIFEST_VERSION}: rerun the command"
            )
        names = {f.name for f in fields(cls)}
        try:
            manifest = cls(**{k: v for k, v in record.items() if k in names})
        except TypeError as e:  # a field missing
            raise FileFormatError(f"{where} is not a complete run manifest ({e})") from None
        wrong = [
            f"{f.name} {type(getattr(manifest, f.name)).__name__}"
            for f in fields(cls)
            if f.name in ("n_instances", "n_samples", "n_real", "seed")
            and not isinstance(getattr(manifest, f.name), int)
            or f.name in ("forecasts", "models")
            and not isinstance(getattr(manifest, f.name), dict)
        ]
        if wrong:
            raise FileFormatError(f"{where} has fields of the wrong type: {', '.join(wrong)}")
        return manifest


def write_manifest(manifest: RunManifest, folder: Path) -> Path:
    """Write ``manifest`` as ``folder/run.json`` atomically (`MANIFEST`), unless the same
    manifest is there already (a rerun that ran nothing touches nothing); returns its path."""
    path, text = Path(folder) / MANIFEST, manifest.to_json()
    try:
        if path.read_text() == text:
            return path
    except (OSError, UnicodeDecodeError):
        pass  # none yet, or not one to keep
    return atomic_write(path, lambda tmp: tmp.write_text(text))


def read_manifest(folder: Path) -> RunManifest:
    """The manifest of the run in the variant folder ``folder``.

    Raises:
        FileFormatError: ``folder`` holds none, or one that is not of this format.
    """
    path = Path(folder) / MANIFEST
    try:
        text = path.read_text()
    except OSError as e:
        raise FileFormatError(
            f"{folder} holds no {MANIFEST} of a finished run ({e.strerror or e}); run "
            "reproduce (or evaluate --stages) into it first"
        ) from None
    return RunManifest.from_json(text, str(path))


def manifests(root: Path) -> dict[str, RunManifest]:
    """Variant -> the manifest of every variant folder of the store ``root`` that has one,
    by folder name."""
    found = sorted(Path(root).glob(f"*/{MANIFEST}"))
    return {p.parent.name: read_manifest(p.parent) for p in found}


class StoredRun(NamedTuple):
    """Where one variant's run in a store keeps its ground truth and its models'
    probabilities (`stored_run`)."""

    truth: Path
    forecasts: dict[str, Path]
    """By model, those of the run's models whose forecasts are in place."""
    n_samples: int
    """Forecasts per instance (N) behind ``forecasts``."""
    manifest: RunManifest | None = None
    """The run's manifest, whole."""


def stored_run(folder: Path) -> StoredRun:
    """The artefacts of the run whose manifest (`read_manifest`) is in ``folder``."""
    folder = Path(folder)
    m = read_manifest(folder)
    fcs = {name: folder / file for name, file in m.forecasts.items()}
    there = {name: p for name, p in fcs.items() if p.exists()}
    return StoredRun(folder / m.truth, there, m.n_samples, m)


def save_truth(ev: Evaluation, path: Path) -> None:
    """Write the ground truth of ``ev`` (`truth_name`) atomically; `load_truth` reads it."""
    meta = {"task": ev.task, "agent": ev.agent, "n_real": ev.n_real, "oracle": ev.oracle}
    arrays = {
        "instance_seeds": ev.instance_seeds,
        "s0": ev.s0,
        "outcomes": ev.outcomes,
        "true_successes": ev.true_successes,
        "meta": np.array(json.dumps(meta)),
        **param_arrays(ev.params),
    }
    atomic_write(path, lambda tmp: write_npz(tmp, arrays))


def load_truth(path: Path) -> Evaluation:
    """The ground truth a truth stage wrote (`truth_name`), without scores."""
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            params = read_params(z)
            return Evaluation(
                task=meta["task"],
                agent=meta["agent"],
                instance_seeds=z["instance_seeds"],
                s0=z["s0"],
                outcomes=z["outcomes"],
                true_successes=z["true_successes"],
                n_real=int(meta["n_real"]),
                n_samples=0,
                oracle=float(meta["oracle"]),
                params=params,
            )
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as e:
        raise FileFormatError(f"{path} is not a ground-truth file of reproduce ({e})") from None


def save_array(f: np.ndarray, path: Path) -> None:
    """Write one array as ``.npy`` atomically (a forecast stage's probabilities)."""
    atomic_write(path, lambda tmp: np.save(tmp, f, allow_pickle=False))


def save_outcomes(
    real: dict[str, np.ndarray], forecasts: dict[str, dict[str, np.ndarray]], path: Path
) -> None:
    """Write Figure 5's samples atomically: ``real/<outcome>`` and, per model in order,
    ``m<i>/<outcome>`` (`load_outcomes` reads them back by the same order)."""
    arrays = {f"real/{k}": v for k, v in real.items()}
    for i, drawn in enumerate(forecasts.values()):
        arrays.update({f"m{i}/{k}": v for k, v in drawn.items()})
    atomic_write(path, lambda tmp: write_npz(tmp, arrays))


def load_outcomes(
    path: Path, outcomes: list[str], models: list[str]
) -> tuple[dict[str, np.ndarray], dict[str, dict[str, np.ndarray]]]:
    """The real runs' and each of ``models``' (in the order they were saved) values of
    ``outcomes`` from a file `save_outcomes` wrote."""
    try:
        with np.load(path, allow_pickle=False) as z:
            real = {o: z[f"real/{o}"] for o in outcomes}
            fcs = {name: {o: z[f"m{i}/{o}"] for o in outcomes} for i, name in enumerate(models)}
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as e:
        raise FileFormatError(f"{path} is not an outcomes file of reproduce ({e})") from None
    return real, fcs
