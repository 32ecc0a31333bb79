"""Atomic file writes, reads and path checks shared by every artefact writer and reader:
an operating-system refusal (no space, permission denied, a read-only filesystem, an I/O
error) becomes one `StorageError` naming the path and the cause."""

from __future__ import annotations

import os
import re
import socket
import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from competency.errors import FileFormatError, InputError, StorageError


def storage_error(e: OSError, path: str | Path, doing: str) -> StorageError:
    """``e`` as one line: ``cannot <doing> <path>: <cause>`` (the path the user gave)."""
    cause = e.strerror or str(e) or type(e).__name__
    cause = cause[:1].lower() + cause[1:] if cause[1:2].islower() else cause
    return StorageError(f"cannot {doing} {path}: {cause}", e.errno, str(path))


def atomic_write(path: str | Path, write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp)`` on a temporary file beside ``path``, then rename it into place.

    A killed process leaves either the old file or the new one, never a torn one; the new
    file is flushed to the disk (``fsync``) before it replaces the old, so that a full disk
    or an I/O error that a filesystem reports late still leaves the old file. A symbolic
    link is written through: its target is replaced (atomically, from a temporary file in
    the target's folder) and the link stays. A FIFO, a device or another file that is not a
    regular one is refused and left as it was. Returns ``path`` as given.

    Raises:
        StorageError: the operating system refused a step (the temporary file is removed).
    """
    given = path = Path(path)
    if path.is_symlink():
        path = Path(os.path.realpath(path))
    if path.is_dir():
        raise InputError(f"{given} is a directory; give a file name")
    if path.exists() and not path.is_file():
        raise InputError(f"{given} is not a regular file (a FIFO, device or socket); not replaced")
    folder = path.parent
    if folder.exists() and not folder.is_dir():
        raise InputError(f"cannot write to {folder}: it is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        _remove_killed_writes(path)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=_tmp_prefix(path), suffix=path.suffix)
    except OSError as e:
        raise storage_error(e, folder, "write to") from None
    os.close(fd)
    try:
        write(Path(tmp))
        _flush(tmp)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give what open() would
        os.replace(tmp, path)
    except OSError as e:
        Path(tmp).unlink(missing_ok=True)
        raise storage_error(e, given, "write") from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return given


HOST = re.sub(r"[^A-Za-z0-9_]", "_", socket.gethostname())
"""This machine's name as a temporary file's name holds it."""


def _tmp_prefix(path: Path) -> str:
    """``.<name>.tmp-<host>-<pid>-``: whose temporary file of ``path`` it is (`mkstemp`
    adds a random part without ``-``)."""
    return f".{path.name}.tmp-{HOST}-{os.getpid()}-"


def _remove_killed_writes(path: Path) -> None:
    """Remove the temporary files of ``path`` that a killed process of this machine left
    (SIGKILL or a power cut leave no chance to remove them). A live process's, or another
    machine's on a shared filesystem, is left alone."""
    pattern = re.compile(rf"\.{re.escape(path.name)}\.tmp-{HOST}-(\d+)-[^-]*$")
    for tmp in path.parent.glob(f".{_glob_escape(path.name)}.tmp-*"):
        found = pattern.match(tmp.name)
        if found and not _alive(int(found.group(1))):
            tmp.unlink(missing_ok=True)


def _glob_escape(name: str) -> str:
    """``name`` with glob's special characters taken literally."""
    return re.sub(r"([*?\[])", r"[\1]", name)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def _flush(path: str | Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)  # Linux flushes a file's data through any descriptor of it
    finally:
        os.close(fd)


ZIP_TIME = (1980, 1, 1, 0, 0, 0)
"""The time stamp of every record of a `write_npz` file (zip's earliest)."""


def write_npz(path: str | Path, arrays: dict[str, np.ndarray], compressed: bool = False) -> None:
    """``np.savez`` (``compressed``: ``np.savez_compressed``) with a fixed time stamp on every
    record, so that the same arrays always give the same bytes: a stage's hash then says
    whether a remade artefact is the one its dependents were made from."""
    method = zipfile.ZIP_DEFLATED if compressed else zipfile.ZIP_STORED
    with zipfile.ZipFile(path, "w", compression=method, allowZip64=True) as z:
        for name, value in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=ZIP_TIME)
            info.compress_type, info.external_attr = method, 0o644 << 16
            with z.open(info, "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(value), allow_pickle=False)


def read_bytes(path: str | Path, what: str) -> bytes:
    """The bytes of the ``what`` file ``path`` (a data file, a checkpoint), read whole so that
    what follows parses memory, where every error is the file's and none the disk's.

    Raises:
        FileFormatError: ``path`` is missing or a directory.
        StorageError: the operating system refused to read it.
    """
    path = existing_file(path, what)
    try:
        return path.read_bytes()
    except OSError as e:
        raise storage_error(e, path, "read") from None


def first_line(e: BaseException) -> str:
    """The first line of ``e``'s message (its type where it has none), at most 160 characters:
    what a parser deep in numpy, torch or zipfile says, fit for a one-line error."""
    text = str(e).strip()
    return (text.splitlines()[0] if text else type(e).__name__)[:160]


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _read_umask()
"""Read once at import: changing the umask to read it races with other threads' files."""


def _umask() -> int:
    return _UMASK


def check_header(header: dict, path: Path, kind: str, version: int, what: str, remedy: str) -> None:
    """Refuse a file whose JSON header is not ``kind`` at format ``version``."""
    from competency.version import __version__

    if header.get("format") != kind:
        raise FileFormatError(f"{path} is not a competency {what}")
    if header.get("format_version") != version:
        raise FileFormatError(
            f"{path} has {what} format version {header.get('format_version')}; this "
            f"competency {__version__} reads version {version}; {remedy}"
        )


def existing_file(path: str | Path, what: str) -> Path:
    """``path`` as a Path, or a one-line error if it is missing or a directory."""
    path = Path(path)
    if path.is_dir():
        raise FileFormatError(f"{what} {path} is a directory, not a file")
    if not path.exists():
        raise FileFormatError(f"{what} {path} does not exist")
    return path
