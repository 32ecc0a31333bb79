"""`competency reproduce --backend ray`: the artefacts of a local Ray of 2 CPUs are the local
backend's bit for bit, and a killed run redoes only the chunks that had not finished."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from competency import reproduce as rp
from competency.presets import get_preset
from conftest import competency

ray = pytest.importorskip("ray")
from competency.distributed import RayBackend  # noqa: E402

VARIANTS = ("cartpole-stochastic", "pusher-stochastic")

# both tests on one pytest-xdist worker, so that one local Ray of 2 CPUs serves them
pytestmark = pytest.mark.xdist_group("ray")


@pytest.fixture(scope="module")
def backend():
    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
    yield RayBackend(threads=1)
    ray.shutdown()


def arrays(folder: Path) -> dict[str, list[np.ndarray] | bytes]:
    """Every artefact under ``folder``: a checkpoint's bytes, an array file's arrays."""
    out: dict[str, list[np.ndarray] | bytes] = {}
    for path in sorted(folder.rglob("*")):
        rel = str(path.relative_to(folder))
        if path.suffix == ".npy":
            out[rel] = [np.load(path)]
        elif path.suffix == ".npz":
            with np.load(path) as z:
                out[rel] = [z[k] for k in sorted(z.files)]
        elif path.suffix == ".pt":
            out[rel] = path.read_bytes()
    return out


def cli(*args: str) -> subprocess.CompletedProcess:
    """``competency ARGS`` end to end, in a subprocess (and the local Ray it starts)."""
    return subprocess.run(
        [sys.executable, "-m", "competency.cli", *args], capture_output=True, text=True, timeout=600
    )


def test_ray_gives_the_local_backends_artefacts_bit_for_bit(tmp_path):
    out, variants = tmp_path / "ray", [a for v in VARIANTS for a in ("--variant", v)]
    common = ["reproduce", "--preset", "tiny", *variants, "--threads", "1"]
    result = competency(*common, "--out", tmp_path / "local")  # in this process
    assert result.returncode == 0, result.stderr
    result = cli(*common, "--backend", "ray", "--out", str(out))  # a local Ray of 2 CPUs
    assert result.returncode == 0, result.stderr
    assert "(ray)" in result.stdout and "report ->" in result.stdout
    local, distributed = arrays(tmp_path / "local"), arrays(out)
    chunks = [k for k in local if "/chunks/" in k]
    assert len(chunks) == 2 * 4 * 2  # 6 instances in chunks of 3: truth and three forecasts
    assert sorted(local) == sorted(distributed)
    for name, value in local.items():
        other = distributed[name]
        if isinstance(value, bytes):
            assert value == other, name
        else:
            assert all(np.array_equal(a, b) for a, b in zip(value, other, strict=True)), name
    # the same figures in both reports
    table = [line for line in (out / "report.md").read_text().splitlines() if "| pusher" in line]
    assert table and all(line in (tmp_path / "local" / "report.md").read_text() for line in table)


def test_a_bad_ray_address_is_one_line(tmp_path):
    # in this process, before the module's own Ray (`backend`) starts: a Ray already
    # running here would be used whatever the address
    assert not ray.is_initialized()
    args = ["reproduce", "--preset", "tiny", "--out", str(tmp_path / "r")]
    result = competency(*args, "--backend", "ray", "--ray-address", "127.0.0.1:1")
    assert result.returncode == 1
    assert result.stderr.strip().splitlines() == [
        "error: cannot start or reach Ray at 127.0.0.1:1: Connection refused (is the cluster up?)"
    ]
    result = competency(*args, "--ray-address", "127.0.0.1:1")
    assert result.returncode == 1 and "--ray-address needs --backend ray" in result.stderr
    result = competency(*args, "--backend", "dask")
    assert result.returncode == 1
    assert "unknown backend 'dask'; choose one of: local, ray" in result.stderr
    assert not (tmp_path / "r").exists()  # nothing written


KILLED_RUN = """
import sys
from dataclasses import replace
from competency import reproduce as rp
from competency.distributed import RayBackend
from competency.presets import get_preset
preset = replace(get_preset("tiny"), n_instances=24, chunk=1)
rp.reproduce(preset, sys.argv[1], variants=("cartpole-stochastic",),
             backend=RayBackend(threads=1, num_cpus=2))
"""


def processes_with(marker: bytes) -> list[int]:
    """The live processes whose environment holds ``marker`` (a killed run's Ray workers
    inherit it from their driver, wherever they were started)."""
    pids = []
    for entry in Path("/proc").iterdir():
        try:
            if entry.name.isdigit() and marker in (entry / "environ").read_bytes():
                pids.append(int(entry.name))
        except OSError:  # gone, or a zombie (its environ reads empty or not at all)
            pass
    return pids


def kill_everything_with(marker: bytes, within: float = 60.0) -> None:
    """SIGKILL every process of a run, as a machine that loses power would: the driver's
    group and the workers Ray started outside it, until none is left."""
    deadline = time.monotonic() + within
    while pids := processes_with(marker):
        assert time.monotonic() < deadline, f"processes {pids} outlive SIGKILL"
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        time.sleep(0.1)


@pytest.mark.skipif(not Path("/proc/self/environ").exists(), reason="needs Linux's /proc")
def test_a_killed_ray_run_redoes_only_the_unfinished_chunks(tmp_path, backend):
    out = tmp_path / "run"
    key, tag = "COMPETENCY_KILLED_RUN", f"{os.getpid()}-{time.time_ns()}"  # this run's alone
    marker = f"{key}={tag}".encode()
    proc = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(KILLED_RUN), str(out)],
        start_new_session=True,  # the driver and the local Ray it starts: one group to kill
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env={**os.environ, key: tag},
    )
    chunks = out / "cartpole-stochastic" / "chunks"
    deadline = time.monotonic() + 240
    while not list(chunks.glob("forecast-rvae-*.npy.stage.json")):
        assert proc.poll() is None and time.monotonic() < deadline, "no forecast chunk finished"
        time.sleep(0.05)
    assert proc.pid in processes_with(marker)  # the scan sees the run
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    kill_everything_with(marker)  # no orphaned worker may finish a stage later

    finished = {
        p.relative_to(out): p.stat().st_mtime_ns
        for p in out.rglob("*")
        if p.is_file() and p.with_name(p.name + ".stage.json").exists()
    }
    assert any("chunks/forecast-" in str(p) for p in finished)
    assert not (out / "cartpole-stochastic" / "forecast-mlp-n8.npy").exists()  # not merged yet

    log: list[str] = []
    preset = replace(get_preset("tiny"), n_instances=24, chunk=1)
    rp.reproduce(preset, out, variants=("cartpole-stochastic",), log=log.append, backend=backend)
    for rel, mtime in finished.items():  # every finished stage untouched ...
        assert (out / rel).stat().st_mtime_ns == mtime, rel
    skipped = {line.split()[0].rstrip(":") for line in log if line.endswith("skipped")}
    assert skipped == {str(rel) for rel in finished}  # ... and skipped
    redone = {line.split()[0] for line in log if line.endswith("(ray)") and "..." in line}
    assert redone and not redone & skipped  # the rest ran once, on Ray
    assert all(len(np.load(out / "cartpole-stochastic" / f"forecast-{k}-n8.npy")) == 24
               for k in ("rvae", "rnn", "mlp"))  # fmt: skip
