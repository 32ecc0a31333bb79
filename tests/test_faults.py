"""Faults a user's machine throws: a full disk, a read-only folder, a file it may not read,
damaged files of every kind, a SIGKILL in the middle of a write, two runs on one store.
Each ends in one line and exit code 1, leaving nothing partial and nothing of the user's
overwritten, or (a damaged stage) in a one-line notice and the clean run's arrays.

The command line runs in this process (`competency.cli.main`, as the ``competency`` script
calls it), but for the SIGKILL and the two runs at once. Where the test may mount a tmpfs
(root with CAP_SYS_ADMIN), the full disk and the read-only folder are real filesystems;
elsewhere the operating system's refusal is injected at ``open``.
"""

from __future__ import annotations

import builtins
import errno
import io
import json
import os
import shutil
import subprocess
import sys
import uuid
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

import competency as cp
from competency import experiment
from competency.presets import get_preset
from competency.stages import Stages, source_hash
from conftest import cli_run

VARIANT = "cartpole-stochastic"
SIZES = ["--preset", "tiny", "--instances", "4", "--samples", "2", "--real", "2"]
EVALUATE = ["evaluate", "--variant", VARIANT, *SIZES]
"""`evaluate --stages S` makes the store `reproduce --out S` makes, without the report."""


def one_line(err: str, *parts: str) -> str:
    """The one line of ``err`` (an error: ``error: ...``), holding every one of ``parts``."""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("error: ") and "Traceback" not in err, err
    for part in parts:
        assert part in lines[0], (part, lines[0])
    return lines[0]


def arrays(root: Path) -> dict[str, bytes]:
    """Every artefact under ``root`` by its path (npz, npy and checkpoints are written
    deterministically, so equal arrays are equal bytes)."""
    return {
        str(p.relative_to(root)): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.suffix in (".npz", ".npy", ".pt") and not p.name.startswith(".")
    }


def leftovers(root: Path) -> list[str]:
    """Temporary files of interrupted writes under ``root``."""
    return [str(p) for p in root.rglob(".*") if ".tmp-" in p.name]


def ran(out: str) -> list[str]:
    """The stages a run made (logged ``<name> ...``)."""
    return [line.split()[0] for line in out.splitlines() if line.endswith(" ...")]


@pytest.fixture(scope="module")
def small():
    return replace(get_preset("tiny"), n_instances=4, n_samples=2, n_real=2)


@pytest.fixture(scope="module")
def clean(tmp_path_factory, small) -> Path:
    """A store made without a fault: `evaluate --stages` at `SIZES`, and the outcomes of
    instance 0 (`histogram --stages`'s stage)."""
    root = tmp_path_factory.mktemp("clean")
    stages = Stages(root, log=lambda line: None)
    setup = experiment.prepare(VARIANT, small, stages)
    experiment.run_variant(setup, stages)
    experiment.outcome_stage(setup, stages, 0, small.n_real, small.n_samples)
    return root


@pytest.fixture
def store(clean, tmp_path) -> Path:
    """A copy of the clean store to damage."""
    return Path(shutil.copytree(clean, tmp_path / "store"))


# --- the operating system's refusals -------------------------------------------------------


class Refusals:
    """Refusals injected at ``open`` (Python's, numpy's, zipfile's and pathlib's files all
    open there): a write-open under ``root`` after its first ``allow`` fails with ``code``;
    a read-open of ``root`` (or under it) fails with ``read_code``."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch):
        self.rules: list[tuple[Path, bool, int, list[int]]] = []
        real = io.open

        def refusing_open(file, mode="r", *args, **kwargs):
            if isinstance(file, str | os.PathLike):
                path = Path(os.path.abspath(os.fspath(file)))
                writing = any(c in mode for c in "wax+")
                for root, on_write, code, allow in self.rules:
                    if on_write == writing and (path == root or root in path.parents):
                        if allow[0] > 0:
                            allow[0] -= 1
                            break
                        raise OSError(code, os.strerror(code), str(file))
            return real(file, mode, *args, **kwargs)

        monkeypatch.setattr(io, "open", refusing_open)
        monkeypatch.setattr(builtins, "open", refusing_open)

    def refuse(self, root: Path, *, write: bool, code: int, allow: int = 0) -> None:
        self.rules.append((Path(os.path.abspath(root)), write, code, [allow]))

    def clear(self) -> None:
        self.rules.clear()


def mount_tmpfs(folder: Path, options: str) -> bool:
    """Mount a tmpfs on ``folder``; False where this process may not."""
    folder.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0 or shutil.which("mount") is None:
        return False
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)], capture_output=True
    )
    return r.returncode == 0


def unmount(folder: Path) -> None:
    subprocess.run(["umount", "-l", str(folder)], capture_output=True)


class FullDisk:
    """A folder whose filesystem has ``room`` bytes left (0: none): a tmpfs filled up with
    a filler file, or injected ``ENOSPC`` for writes past the first ``room // 4096``."""

    def __init__(self, folder: Path, how: str, monkeypatch: pytest.MonkeyPatch):
        self.folder, self.how = folder, how
        self.filler = folder / "filler"
        if how == "tmpfs":
            if not mount_tmpfs(folder, "size=4m"):
                pytest.skip("cannot mount a tmpfs here; the injected ENOSPC runs instead")
        else:
            folder.mkdir(parents=True)
            self.refusals = Refusals(monkeypatch)

    def fill(self, room: int = 0) -> None:
        if self.how == "tmpfs":
            with open(self.filler, "wb", buffering=0) as f:
                try:
                    while f.write(b"\0" * 4096):
                        pass
                except OSError as e:
                    assert e.errno == errno.ENOSPC
                f.truncate(max(0, f.tell() - room))
        else:
            self.refusals.refuse(self.folder, write=True, code=errno.ENOSPC, allow=room // 4096)

    def free(self) -> None:
        if self.how == "tmpfs":
            self.filler.unlink(missing_ok=True)
        else:
            self.refusals.clear()

    def files(self) -> list[str]:
        return sorted(str(p.relative_to(self.folder)) for p in self.folder.rglob("*"))


@pytest.fixture(params=["tmpfs", "injected"])
def full(request, tmp_path, monkeypatch):
    disk = FullDisk(tmp_path / "full", request.param, monkeypatch)
    yield disk
    if request.param == "tmpfs":
        unmount(disk.folder)


@pytest.fixture
def user_files(tmp_path_factory, capsys, monkeypatch) -> Path:
    """A folder with a data file and an MLP checkpoint trained on it (a fresh copy each test)."""
    made = tmp_path_factory.getbasetemp() / "user-files"
    if not made.exists():
        tmp = made.with_name(f"user-files-{uuid.uuid4().hex}")
        tmp.mkdir()
        code, _, err = cli_run(
            capsys, monkeypatch, "collect", "--preset", "tiny", "--out", tmp / "data.npz"
        )
        assert code == 0, err
        args = ["train", tmp / "data.npz", "--model", "mlp", "--preset", "tiny"]
        code, _, err = cli_run(capsys, monkeypatch, *args, "--out", tmp / "mlp.pt")
        assert code == 0, err
        tmp.rename(made)
    copy = tmp_path_factory.mktemp("user")
    for f in made.iterdir():
        shutil.copy(f, copy / f.name)
    return copy


def test_a_full_disk_under_collect_is_one_line_and_leaves_the_old_file(
    full, user_files, capsys, monkeypatch
):
    old = full.folder / "data.npz"
    old.write_bytes(b"the user's own file")
    full.fill()
    code, _, err = cli_run(
        capsys, monkeypatch, "collect", "--preset", "tiny", "--out", old, "--episodes", "200"
    )
    assert code == 1
    one_line(err, f"cannot write {old}: no space left on device")
    assert old.read_bytes() == b"the user's own file"  # nothing of the user's overwritten
    assert not leftovers(full.folder) and set(full.files()) - {"filler"} == {"data.npz"}
    full.free()
    code, _, err = cli_run(capsys, monkeypatch, "collect", "--preset", "tiny", "--out", old)
    assert code == 0, err
    assert old.read_bytes() == (user_files / "data.npz").read_bytes()  # as a clean run's


def test_a_full_disk_under_train_names_the_training_state_and_leaves_nothing(
    full, user_files, capsys, monkeypatch
):
    out = full.folder / "mlp.pt"
    full.fill()
    args = ["train", user_files / "data.npz", "--model", "mlp", "--preset", "tiny"]
    code, _, err = cli_run(capsys, monkeypatch, *args, "--out", out)
    assert code == 1
    # torch's own zip writer said "[enforce fail at inline_container.cc:672] unexpected pos"
    one_line(err, f"cannot write {out}.train-state: no space left on device")
    assert [f for f in full.files() if f != "filler"] == []
    full.free()
    code, _, err = cli_run(capsys, monkeypatch, *args, "--out", out)
    assert code == 0, err
    assert out.read_bytes() == (user_files / "mlp.pt").read_bytes()
    assert not (full.folder / "mlp.pt.train-state").exists()


def test_a_disk_that_fills_midway_through_a_store_is_one_line_and_a_rerun_ends_clean(
    full, clean, capsys, monkeypatch
):
    root = full.folder / "store"
    full.fill(room=64 * 1024)
    code, out, err = cli_run(capsys, monkeypatch, *EVALUATE, "--stages", root)
    assert code == 1
    line = one_line(err, "no space left on device", str(root))
    assert ran(out), "the disk filled before the first stage"
    assert not leftovers(root)
    # every sidecar written describes a whole file
    for side in root.rglob("*.stage.json"):
        record = json.loads(side.read_text())
        [(name, entry)] = record["files"].items()
        assert (side.parent / name).stat().st_size == entry["size"], line
    full.free()
    code, out, err = cli_run(capsys, monkeypatch, *EVALUATE, "--stages", root)
    assert code == 0, err
    assert "damaged" not in out and "missing" not in out
    assert {k: v for k, v in arrays(root).items() if "outcomes" not in k} == {
        k: v for k, v in arrays(clean).items() if "outcomes" not in k
    }


def test_a_read_only_folder_is_one_line(tmp_path, store, capsys, monkeypatch):
    ro = tmp_path / "ro"
    if os.geteuid() != 0:
        ro.mkdir()
        ro.chmod(0o555)
        cause = "permission denied"
    elif mount_tmpfs(ro, "size=1m,ro"):
        cause = "read-only file system"
    else:
        pytest.skip("root without mount: no folder it may not write")
    try:
        code, _, err = cli_run(capsys, monkeypatch, "collect", "--preset", "tiny", "--out", ro)
        assert code == 1  # a folder where a file should be
        one_line(err, f"{ro} is a directory")
        code, _, err = cli_run(
            capsys, monkeypatch, "collect", "--preset", "tiny", "--out", ro / "d.npz"
        )
        assert code == 1
        one_line(err, f"cannot write to {ro}: {cause}")
        code, _, err = cli_run(
            capsys, monkeypatch, "collect", "--preset", "tiny", "--out", ro / "sub" / "d.npz"
        )
        assert code == 1
        one_line(err, f"cannot write to {ro / 'sub'}: {cause}")
        assert list(ro.iterdir()) == []
    finally:
        if os.geteuid() == 0:
            unmount(ro)


def test_a_read_only_store_serves_its_finished_stages_and_names_one_to_remake(
    tmp_path, clean, capsys, monkeypatch
):
    ro = tmp_path / "ro"
    if os.geteuid() == 0 and not mount_tmpfs(ro, "size=4m"):
        pytest.skip("root without mount: no store it may not write")
    try:
        root = Path(shutil.copytree(clean, ro / "store"))
        (root / VARIANT / "truth-r2.npz").write_bytes(b"torn")
        if os.geteuid() == 0:
            subprocess.run(["mount", "-o", "remount,ro", str(ro)], check=True)
        else:
            for folder in (root, root / VARIANT):
                folder.chmod(0o555)
        code, out, err = cli_run(capsys, monkeypatch, *EVALUATE, "--stages", root)
        assert code == 1
        assert f"{VARIANT}/truth-r2.npz is damaged (4 bytes, expected" in out
        one_line(err, f"cannot write to {root / VARIANT}")
        if os.geteuid() == 0:
            subprocess.run(["mount", "-o", "remount,rw", str(ro)], check=True)
        (root / VARIANT / "truth-r2.npz").write_bytes(
            (clean / VARIANT / "truth-r2.npz").read_bytes()
        )
        if os.geteuid() == 0:
            subprocess.run(["mount", "-o", "remount,ro", str(ro)], check=True)
        code, out, err = cli_run(capsys, monkeypatch, *EVALUATE, "--stages", root)
        assert code == 0, err  # everything finished: nothing to write
        assert not ran(out) and "Brier" in out
    finally:
        if os.geteuid() == 0:
            unmount(ro)
        else:
            for folder in (ro / "store", ro / "store" / VARIANT):
                folder.chmod(0o755)


@pytest.mark.parametrize(
    "what, cause",
    [("data", errno.EACCES), ("checkpoint", errno.EACCES), ("data", errno.EIO)],
)
def test_a_file_it_may_not_read_is_one_line(what, cause, user_files, capsys, monkeypatch):
    path = user_files / ("data.npz" if what == "data" else "mlp.pt")
    if cause == errno.EACCES and os.geteuid() != 0:
        path.chmod(0)
    else:  # root reads any file: the refusal is injected
        Refusals(monkeypatch).refuse(path, write=False, code=cause)
    args = (
        ["train", path, "--model", "mlp", "--preset", "tiny", "--out", user_files / "x.pt"]
        if what == "data"
        else ["assess", path, "--preset", "tiny", "--samples", "2"]
    )
    code, _, err = cli_run(capsys, monkeypatch, *args)
    assert code == 1
    one_line(err, f"cannot read {path}: {os.strerror(cause).lower()}")
    assert not (user_files / "x.pt").exists()


def test_an_unreadable_store_file_is_one_line(store, capsys, monkeypatch):
    Refusals(monkeypatch).refuse(store / VARIANT / "rvae.pt", write=False, code=errno.EIO)
    code, _, err = cli_run(capsys, monkeypatch, *EVALUATE, "--stages", store)
    assert code == 1
    one_line(err, f"cannot read {store / VARIANT / 'rvae.pt'}: input/output error")


def test_the_python_api_raises_a_storage_error(full, user_files):
    full.fill()
    data = cp.load_trajectories(user_files / "data.npz")
    with pytest.raises(cp.StorageError, match="no space left on device") as e:
        cp.save_trajectories(data, full.folder / "d.npz")
    assert isinstance(e.value, OSError) and isinstance(e.value, cp.CompetencyError)
    assert e.value.errno == errno.ENOSPC and e.value.filename == str(full.folder / "d.npz")
    assert not leftovers(full.folder)


# --- damaged files --------------------------------------------------------------------------


def truncate(path: Path) -> str:
    size = path.stat().st_size
    path.write_bytes(path.read_bytes()[: size // 2])
    return f"damaged ({size // 2} bytes, expected {size})"


def flip(path: Path) -> str:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x08
    path.write_bytes(bytes(data))
    return f"damaged ({len(data)} bytes as expected, but not the bytes recorded: its sha256"


def delete(path: Path) -> str:
    path.unlink()
    return "missing"


STAGE_FILES = [
    "data.npz",
    "rvae.pt",
    "chunks/truth-r2-000003-000004.npz",
    "truth-r2.npz",
    "chunks/forecast-mlp-n2-000000-000003.npy",
    "forecast-rnn-n2.npy",
    "outcomes-0-r2-n2.npz",
]
"""A file of every kind of stage: the data, a model, a chunk and a merge of the truth and
of a forecast, an instance's outcomes (`histogram`'s stage)."""


@pytest.mark.parametrize("damage", [truncate, flip, delete])
@pytest.mark.parametrize("name", STAGE_FILES)
def test_a_damaged_stage_is_said_and_remade(name, damage, clean, store, capsys, monkeypatch):
    path = store / VARIANT / name
    said = damage(path)
    if name.startswith("outcomes"):
        args = ["histogram", "--variant", VARIANT, "--preset", "tiny", "--real", "2"]
        args += ["--samples", "2", "--out", store / "h.png"]
    else:
        args = EVALUATE
    code, out, err = cli_run(capsys, monkeypatch, *args, "--stages", store)
    assert code == 0, err
    notices = [line.strip() for line in out.splitlines() if "remaking it" in line]
    assert len(notices) == 1 and notices[0].startswith(f"{VARIANT}/{name} is {said}"), notices
    # the same bytes again: what was made from them stands
    assert ran(out) == [f"{VARIANT}/{name}"]
    assert arrays(store) == arrays(clean)
    assert not leftovers(store)


def test_a_remade_stage_of_other_bytes_remakes_what_depends_on_it(
    clean, store, capsys, monkeypatch
):
    truncate(store / VARIANT / "chunks/truth-r2-000000-000003.npz")
    real = experiment.save_truth

    def another_draw(ev, path):  # as if the remade chunk came out differently
        real(replace(ev, s0=ev.s0 + 1e-3), path)

    monkeypatch.setattr(experiment, "save_truth", another_draw)
    code, out, err = cli_run(capsys, monkeypatch, *EVALUATE, "--stages", store)
    assert code == 0, err
    forecasts = [f"{VARIANT}/chunks/forecast-{k}-n2-{c}.npy" for k in ("rvae", "rnn", "mlp")
                 for c in ("000000-000003", "000003-000004")]  # fmt: skip
    merges = [f"{VARIANT}/forecast-{k}-n2.npy" for k in ("rvae", "rnn", "mlp")]
    expected = [f"{VARIANT}/chunks/truth-r2-000000-000003.npz", f"{VARIANT}/truth-r2.npz"]
    assert ran(out) == expected + forecasts + merges
    # the models and the other chunk were not remade
    for name in ("data.npz", "rvae.pt", "chunks/truth-r2-000003-000004.npz"):
        assert (store / VARIANT / name).read_bytes() == (clean / VARIANT / name).read_bytes()


def test_a_damaged_sidecar_remakes_its_stage(clean, store, capsys, monkeypatch):
    side = store / VARIANT / "forecast-mlp-n2.npy.stage.json"
    side.write_text(side.read_text()[:40])
    code, out, err = cli_run(capsys, monkeypatch, *EVALUATE, "--stages", store)
    assert code == 0, err
    assert ran(out) == [f"{VARIANT}/forecast-mlp-n2.npy"]
    assert arrays(store) == arrays(clean)
    assert json.loads(side.read_text())["files"]["forecast-mlp-n2.npy"]["size"] > 0


def test_a_sidecar_records_the_size_and_hash_of_its_file(clean):
    import hashlib

    sides = list(clean.rglob("*.stage.json"))
    assert len(sides) == 1 + 3 + 2 + 1 + 3 * (2 + 1) + 1  # data, models, truth, forecasts, outcomes
    for side in sides:
        [(name, entry)] = json.loads(side.read_text())["files"].items()
        data = (side.parent / name).read_bytes()
        assert entry == {"size": len(data), "sha256": hashlib.sha256(data).hexdigest()}


TASK_MODULE = """
from dataclasses import replace
import competency as cp

TASK = replace(cp.get_task("cartpole-stochastic"), name="my-cartpole")
"""


@pytest.mark.parametrize("damage", [truncate, flip])
@pytest.mark.parametrize("what", ["data", "checkpoint", "training state", "task"])
def test_a_damaged_user_file_is_one_line(what, damage, user_files, capsys, monkeypatch):
    data, model = user_files / "data.npz", user_files / "mlp.pt"
    train = ["train", data, "--model", "mlp", "--preset", "tiny", "--out", user_files / "m.pt"]
    if what == "data":
        path, args, said = data, train, "is not a competency data file, or is damaged"
    elif what == "checkpoint":
        path, args = model, ["assess", model, "--preset", "tiny", "--samples", "2"]
        said = "is damaged" if damage is flip else "is not a competency checkpoint"
    elif what == "training state":
        path = user_files / "m.pt.train-state"
        tiny, episodes = get_preset("tiny"), cp.load_trajectories(data)
        model = cp.make_model("mlp", episodes, tiny.mlp)
        cp.train(model, episodes, tiny.train, epochs=1, progress=False, state_path=path)
        args, said = [*train, "--resume"], "is not a competency training state, or is damaged"
    else:
        if damage is flip:
            pytest.skip("Python source has no checksum: a flipped byte may still be Python")
        path = user_files / "my_task.py"
        path.write_text(TASK_MODULE)
        monkeypatch.chdir(user_files)
        args = ["collect", "--task", "my_task:TASK", "--preset", "tiny", "--out", "x.npz"]
        said = "cannot import my_task"
    before = path.read_bytes()
    damage(path)
    code, _, err = cli_run(capsys, monkeypatch, *args)
    assert code == 1
    one_line(err, said, *(() if what == "task" else (str(path),)))
    assert not (user_files / "m.pt").exists() and not (user_files / "x.npz").exists()
    assert path.read_bytes() != before  # left for the user to see, not replaced


@pytest.mark.parametrize("damage", [truncate, flip])
def test_a_damaged_file_of_logged_runs_is_one_line(damage, tmp_path):
    from competency import calibration

    task = cp.get_task(VARIANT)
    s0, params = task.instances(list(range(200)))
    path = tmp_path / "runs.npz"
    np.savez(
        path, s0=s0, outcomes=np.arange(200) % 2, **{f"param_{k}": v for k, v in params.items()}
    )
    assert len(calibration.load_runs(path, task, task.env_id).outcomes) == 200
    damage(path)
    with pytest.raises(cp.FileFormatError, match="is damaged") as e:
        calibration.load_runs(path, task, task.env_id)
    assert str(path) in str(e.value) and "\n" not in str(e.value)


def test_a_checkpoint_written_before_the_checksum_still_loads(user_files, tmp_path):
    from safetensors import safe_open

    model = user_files / "mlp.pt"
    with safe_open(str(model), framework="pt") as f:
        header = json.loads(f.metadata()["competency"])
        tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118
    del header["sha256"]
    old = tmp_path / "old.pt"
    save_file(tensors, str(old), metadata={"competency": json.dumps(header)})
    loaded = cp.load_model(old)
    assert all(torch.equal(v, tensors[k]) for k, v in loaded.state_dict().items())


# --- kills and races ------------------------------------------------------------------------

KILLED_IN_A_WRITE = """
import os, signal, sys
from competency import _io, cli

flush = _io._flush

def killed_mid_write(tmp):  # written in full to its temporary file, not yet in place
    if ".rvae.pt.tmp-" in os.path.basename(tmp):
        os.kill(os.getpid(), signal.SIGKILL)
    flush(tmp)

_io._flush = killed_mid_write
sys.argv = ["competency", *sys.argv[1:]]
cli.main()
"""


def competency(*args, script: str | None = None) -> subprocess.Popen:
    code = script or "from competency.cli import main; main()"
    return subprocess.Popen(
        [sys.executable, "-c", code, *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},  # the clean store's one torch thread
    )


def test_a_sigkill_in_the_middle_of_a_stages_write_leaves_nothing_partial(
    tmp_path, clean, capsys, monkeypatch
):
    root = tmp_path / "store"
    killed = competency(*EVALUATE, "--stages", root, script=KILLED_IN_A_WRITE)
    _, err = killed.communicate(timeout=300)
    assert killed.returncode == -9, err
    folder = root / VARIANT
    [torn] = leftovers(root)  # killed with its temporary file written, not renamed
    assert ".rvae.pt.tmp-" in torn
    assert not (folder / "rvae.pt").exists() and not (folder / "rvae.pt.stage.json").exists()
    source_hash.cache_clear()  # the package's files as the killed run read them
    code, out, err = cli_run(capsys, monkeypatch, *EVALUATE, "--stages", root)
    assert code == 0, err
    assert f"{VARIANT}/data.npz: done already" in out and f"{VARIANT}/rvae.pt ..." in out
    assert not leftovers(root)  # the killed write's temporary file is gone
    assert arrays(root) == {k: v for k, v in arrays(clean).items() if "outcomes" not in k}


def test_two_runs_at_once_on_one_store_end_as_one_run_alone(tmp_path, clean, capsys, monkeypatch):
    root = tmp_path / "store"
    runs = [competency(*EVALUATE, "--stages", root) for _ in range(2)]
    for proc in runs:
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err
    assert not leftovers(root)
    source_hash.cache_clear()  # the package's files as the two runs read them
    code, out, err = cli_run(capsys, monkeypatch, *EVALUATE, "--stages", root)
    assert code == 0, err
    assert not ran(out) and "remaking" not in out  # every sidecar matches its file
    assert arrays(root) == {k: v for k, v in arrays(clean).items() if "outcomes" not in k}
