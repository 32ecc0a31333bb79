"""benchmarks/hidden_factor.py on one of the suite's rows: its ground truth is the suite's
own, and a world without the hidden factor scores as another world."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "hidden_factor.py"


def run(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, str(SCRIPT), *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)


def test_a_strength_row_drawn_without_its_factor_is_measurably_another_world(tmp_path):
    out = tmp_path / "hf.json"
    r = run("--rows", "pendulum-strength", "--worlds", "episode,none", "--reruns", "4",
            "--json", str(out))  # fmt: skip
    assert r.returncode == 0, r.stderr
    [row] = json.loads(out.read_text())["results"]
    assert row["name"] == "pendulum-strength"
    assert row["oracle"] == pytest.approx(0.1172, abs=1e-4)  # docs/results/models.md's truth
    worlds = {s["world"]: s for s in row["scores"]}
    assert worlds["episode"]["excess"] > 0  # 4 re-runs estimate p with noise
    mean, low, high = worlds["none"]["vs_episode"]
    assert low > 0.02, worlds  # full strength in every run is not the row's world


@pytest.mark.parametrize(
    "args,message",
    [
        (["--rows", "invpend"], "'invpend' is no hidden-factor row"),
        (["--rows", "pendulum-strength", "--worlds", "sometimes"], "unknown world 'sometimes'"),
        (["--store", "nowhere"], "holds no run of reproduce"),
        ([], "give --store DIR"),
    ],
)
def test_bad_arguments_are_one_line(args, message):
    r = run(*args)
    assert r.returncode != 0 and message in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
