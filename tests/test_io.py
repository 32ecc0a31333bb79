"""Output paths: every artefact goes through `atomic_write`, which writes a symbolic link
through to its target and refuses what is not a regular file."""

import os
import stat

import numpy as np
import pytest

import competency as cp
from competency._io import atomic_write


def _write(text):
    return lambda tmp: tmp.write_text(text)


def test_a_symlink_is_written_through_to_its_target(tmp_path):
    (tmp_path / "real").mkdir()
    target = tmp_path / "real" / "report.md"
    target.write_text("old")
    link = tmp_path / "report.md"
    link.symlink_to(target)
    assert atomic_write(link, _write("new")) == link
    assert link.is_symlink() and target.read_text() == "new"
    # the temporary file was made in the target's folder and is gone
    assert sorted(p.name for p in (tmp_path / "real").iterdir()) == ["report.md"]


def test_a_dangling_symlink_creates_its_target(tmp_path):
    link = tmp_path / "out.npz"
    link.symlink_to(tmp_path / "made.npz")
    cp.save_trajectories(
        cp.Trajectories(np.zeros((1, 2, 1), np.float32), np.zeros((1, 1, 1)), np.ones(1)), link
    )
    assert link.is_symlink() and (tmp_path / "made.npz").stat().st_size > 0


def test_a_fifo_is_refused_and_left_as_it_was(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    with pytest.raises(cp.InputError, match="not a regular file") as e:
        atomic_write(fifo, _write("data"))
    assert "\n" not in str(e.value)
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    assert list(tmp_path.iterdir()) == [fifo]  # no temporary file left beside it


def test_a_device_is_refused_and_left_as_it_was(tmp_path):
    null = "/dev/null"
    before = os.lstat(null)
    with pytest.raises(cp.InputError, match="not a regular file"):
        atomic_write(null, _write("data"))
    after = os.lstat(null)
    assert stat.S_ISCHR(after.st_mode) and after.st_ino == before.st_ino
    # the same through a link to it
    link = tmp_path / "null"
    link.symlink_to(null)
    with pytest.raises(cp.InputError, match="not a regular file"):
        atomic_write(link, _write("data"))
    assert link.is_symlink() and os.lstat(null).st_ino == before.st_ino


def test_a_fifo_named_as_out_on_the_command_line_gives_one_line(tmp_path):
    import subprocess
    import sys

    os.mkfifo(tmp_path / "data.npz")
    r = subprocess.run(
        [sys.executable, "-m", "competency.cli", "collect", "--preset", "tiny"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 1 and "not a regular file" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert stat.S_ISFIFO(os.lstat(tmp_path / "data.npz").st_mode)
