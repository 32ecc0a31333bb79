"""Atomic file writes and path checks shared by every artefact writer."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from competency.errors import FileFormatError, InputError


def atomic_write(path: str | Path, write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp)`` on a temporary file beside ``path``, then rename it into place.

    A killed process leaves either the old file or the new one, never a torn one. A
    symbolic link is written through: its target is replaced (atomically, from a temporary
    file in the target's folder) and the link stays. A FIFO, a device or another file that
    is not a regular one is refused and left as it was. Returns ``path`` as given.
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
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{path.name}.", suffix=path.suffix)
    except OSError as e:
        raise InputError(f"cannot write to {folder}: {e.strerror or e}") from None
    os.close(fd)
    try:
        write(Path(tmp))
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give what open() would
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return given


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
