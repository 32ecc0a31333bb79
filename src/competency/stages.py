"""The stage store behind every command: each artefact of an experiment (data, a model, the
ground truth, a forecast) written atomically beside a ``.stage.json`` that holds the hash of
everything it depends on, so that a rerun skips what is in place and remakes what changed.

A key hashes the stage's fully resolved config (the planner's sigma as the task fills it in,
the reward's weights, the horizons), its inputs' keys, the device, the package version and
a hash of the package's source files: editing the code never reuses a stale artefact.

The store verifies before it trusts: a sidecar records the size and SHA-256 of the file
its stage wrote, and a stage is skipped only if its file still has them; a missing,
truncated or altered file is said in one line and remade. The key a stage hands its
dependents is its own key and the hash of its file together, so a remade file that differs
from the one they were made from remakes them too, and one that is the same bytes (every
artefact is written deterministically) leaves them as they are.

`Stages.run_all` runs independent stages (the models' trainings, the chunks of a ground
truth or of a forecast) in turn in this process, or side by side on a backend that runs
them elsewhere (`competency.distributed.RayBackend`): either way each stage writes its own
artefact and sidecar, so a killed run of either kind redoes only what had not finished.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import inspect
import json
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from competency._io import atomic_write, storage_error
from competency.version import __version__

PACKAGE = Path(__file__).parent
"""The package's folder, whose source files every key hashes."""


def digest(config: Any) -> str:
    """A short hash of a JSON-able ``config`` (keys sorted)."""
    text = json.dumps(config, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def file_digest(path: Path) -> str:
    """A short hash of a file's bytes (a given checkpoint stands in for its training)."""
    return file_record(path)[HASH][:16]


HASH = "sha256"
"""The hash a sidecar records of its stage's file: SHA-256, at 1.5 GB/s on a CPU with SHA
instructions, twice BLAKE2b's there (docs/design.md, "The stage store", has the cost)."""

BLOCK = 1 << 20
"""Bytes read at a time while hashing a file."""


def file_record(path: Path) -> dict[str, Any]:
    """The size and `HASH` of the file ``path``, as a sidecar records them.

    Raises:
        StorageError: the operating system refused to read it.
    """
    h, size = hashlib.new(HASH), 0
    try:
        with open(path, "rb") as f:
            while block := f.read(BLOCK):
                h.update(block)
                size += len(block)
    except OSError as e:
        raise storage_error(e, path, "read") from None
    return {"size": size, HASH: h.hexdigest()}


def damage(path: Path, recorded: Any) -> str | None:
    """What is wrong with the file ``path`` against its ``recorded`` size and hash (None:
    nothing): ``"missing"``, or ``"damaged (100 bytes, expected 176)"``."""
    if not isinstance(recorded, dict):
        return "not recorded in its sidecar"
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        return "missing"
    except OSError as e:
        raise storage_error(e, path, "read") from None
    if size != recorded.get("size"):
        return f"damaged ({size} bytes, expected {recorded.get('size')})"
    if file_record(path)[HASH] != recorded.get(HASH):
        return f"damaged ({size} bytes as expected, but not the bytes recorded: its {HASH} differs)"
    return None


def sidecar(path: Path) -> Path:
    """The ``.stage.json`` beside the artefact ``path``."""
    return path.with_name(path.name + ".stage.json")


@functools.cache
def source_hash() -> str:
    """A short hash of every source file (``.py``, ``.cpp``) of the package, read once per
    process."""
    h = hashlib.sha256()
    for path in sorted(p for p in PACKAGE.rglob("*") if p.suffix in (".py", ".cpp")):
        h.update(path.relative_to(PACKAGE).as_posix().encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def describe(obj: Any) -> Any:
    """``obj`` as JSON-able data for a key: a dataclass as its type and fields, a function
    as its name and a hash of its source (a user's function outside the package changes
    the key when its code does), containers item by item; never a memory address."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        fields = {f.name: describe(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
        return {"type": type(obj).__qualname__, **fields}
    if isinstance(obj, dict):
        return {str(k): describe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple | frozenset | set):
        items = [describe(v) for v in obj]
        return sorted(items, key=str) if isinstance(obj, frozenset | set) else items
    if isinstance(obj, np.ndarray | np.generic):
        return obj.tolist()
    if obj is None or isinstance(obj, bool | int | float | str):
        return obj
    if callable(obj):
        try:
            source = hashlib.sha256(inspect.getsource(obj).encode()).hexdigest()[:16]
        except (OSError, TypeError):
            source = None
        name = getattr(obj, "__qualname__", type(obj).__qualname__)
        return {"function": f"{getattr(obj, '__module__', '')}.{name}", "source": source}
    return type(obj).__qualname__


Job = tuple[str, dict[str, Any], Callable[[Path], None]]
"""One stage to run: its artefact's name, its config and the function that writes it."""


class Backend(Protocol):
    """Where `Stages.run_all` runs the stages that are not finished yet."""

    parallel: bool
    """Whether it runs stages side by side (`competency.reproduce` then runs the variants
    side by side, too)."""

    def run_all(self, stages: Stages, jobs: list[Job]) -> list[float]:
        """Run every job (none is finished) under ``stages.root``; their seconds."""
        ...


@dataclass
class Stages:
    """Cached stages under ``root``: an artefact is remade only when its key changes."""

    root: Path
    log: Callable[[str], None] = print
    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)
    backend: Backend | None = None
    """Where `run_all` runs its stages (None: in turn, in this process)."""

    @staticmethod
    def key(config: dict[str, Any]) -> str:
        """The key of a stage of ``config`` (with the package's version and source)."""
        return digest({**config, "package_version": __version__, "source": source_hash()})

    def record(self, name: str, key: str) -> dict[str, Any] | None:
        """The sidecar of ``root/name`` where the stage is finished with ``key`` and its file
        is as the sidecar records it, else None; a missing or damaged file is said in one
        line (it is remade)."""
        path = self.root / name
        try:
            record = json.loads(sidecar(path).read_text())
        except FileNotFoundError:
            return None
        except ValueError:  # a torn or altered sidecar: the stage is redone
            return None
        except OSError as e:
            raise storage_error(e, sidecar(path), "read") from None
        if not isinstance(record, dict) or record.get("key") != key:
            return None
        files = record.get("files")
        wrong = damage(path, files.get(path.name) if isinstance(files, dict) else None)
        if wrong is not None:
            self.log(f"  {name} is {wrong}: remaking it")
            return None
        return record

    def finished(self, name: str, key: str) -> dict[str, Any] | None:
        """`record`, counting the stage as skipped where it is finished."""
        record = self.record(name, key)
        if record is not None:
            self.skipped.append(name)
            self.seconds[name] = float(record.get("seconds", 0.0))
            self.log(f"  {name}: done already ({self.seconds[name]:.0f} s), skipped")
        return record

    @staticmethod
    def made(key: str, record: dict[str, Any]) -> str:
        """The key a stage hands its dependents: its own ``key`` and the hash of the file
        its sidecar ``record`` holds (a remade file of other bytes remakes them)."""
        return digest({"key": key, "files": record["files"]})

    def run_all(self, jobs: list[Job]) -> list[tuple[Path, str]]:
        """The artefacts and keys (`made`) of ``jobs``, each run as `run` does: in turn
        here, or side by side on the backend (then each stage is logged when it finishes)."""
        if self.backend is None:
            return [self.run(*job) for job in jobs]
        keys = [self.key(config) for _, config, _ in jobs]
        records = [self.finished(name, key) for (name, _, _), key in zip(jobs, keys, strict=True)]
        todo = [job for job, record in zip(jobs, records, strict=True) if record is None]
        for (name, _, _), took in zip(todo, self.backend.run_all(self, todo), strict=True):
            self.ran.append(name)
            self.seconds[name] = took
        out = []
        for (name, _, _), key, record in zip(jobs, keys, records, strict=True):
            if record is None:  # made by the backend's worker: hash what it wrote (its key
                # is this one but where the package's files changed between its start and ours)
                record = {"files": {Path(name).name: file_record(self.root / name)}}
            out.append((self.root / name, self.made(key, record)))
        return out

    def run(
        self, name: str, config: dict[str, Any], make: Callable[[Path], None]
    ) -> tuple[Path, str]:
        """The artefact ``root/name`` and its key (`made`); ``make(path)`` writes it
        (atomically) unless a finished stage with the same key and an undamaged file is
        already there. The sidecar records the file's size and hash.

        Raises:
            StorageError: the store could not be read or written (no space, permission
                denied, a read-only filesystem); the stage's sidecar is not written.
        """
        path = self.root / name
        key = self.key(config)
        record = self.finished(name, key)
        if record is not None:
            return path, self.made(key, record)
        self.log(f"  {name} ...")
        t0 = time.perf_counter()
        make(path)
        took = time.perf_counter() - t0
        files = {path.name: file_record(path)}
        record = {"key": key, "config": config, "seconds": took, "files": files}
        atomic_write(sidecar(path), lambda tmp: tmp.write_text(json.dumps(record, default=str)))
        self.ran.append(name)
        self.seconds[name] = took
        self.log(f"  {name}: {took:.0f} s")
        return path, self.made(key, record)


@contextmanager
def store(folder: Path | None, log: Callable[[str], None] = print) -> Iterator[Stages]:
    """The stages of a command: under ``folder`` (kept and reused, progress to ``log``),
    else in a temporary folder removed afterwards (silent)."""
    if folder is not None:
        yield Stages(Path(folder), log=log)
        return
    with tempfile.TemporaryDirectory(prefix="competency-") as tmp:
        yield Stages(Path(tmp), log=lambda line: None)
