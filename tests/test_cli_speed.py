"""The command line answers at once: ``import competency.cli`` loads none of the heavy
libraries (each command imports what it needs inside its body), ``competency --help``
exits 0, and the names the help lists are the library's."""

import json
import subprocess
import sys

import pytest

HEAVY = ("torch", "mujoco", "matplotlib", "sklearn", "ray", "ppi_py", "gymnasium")


def _python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


def test_importing_the_cli_loads_no_heavy_library():
    code = (
        "import json, sys\n"
        "import competency.cli\n"
        f"print(json.dumps([m for m in {list(HEAVY)!r} if m in sys.modules]))\n"
    )
    r = _python(code)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == []


def test_a_heavy_import_is_seen_by_the_same_check():
    """The check above can fail: the library proper does load torch."""
    r = _python("import sys, competency.models; print('torch' in sys.modules)")
    assert r.returncode == 0 and r.stdout.strip() == "True", r.stderr


def test_competency_help_exits_0_and_lists_every_command():
    r = subprocess.run(
        [sys.executable, "-m", "competency.cli", "--help"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    from competency.cli import COMMANDS

    for name, short_help, _ in COMMANDS:
        assert name in r.stdout and short_help[:30] in r.stdout


REFUSED_AT_ONCE = [
    (["evaluate", "--preset", "huge"], "unknown preset 'huge'"),
    (["collect", "--variant", "cartpole-windy"], "unknown variant 'cartpole-windy'"),
    (["train", "data.npz", "--model", "gan"], "unknown model 'gan'"),
    (["collect", "--seed", "-3"], "--seed must lie in"),
    (["collect", "--noise", "0.1"], "give --agent"),
    (["assess", "missing.pt"], "checkpoint missing.pt does not exist"),
    (["map", "missing.pt", "--x", "0", "--y", "1"], "checkpoint missing.pt does not exist"),
    (["calibrate", "m.pt", "--confidence", "2"], "--confidence must be in (0, 1)"),
    (["reproduce", "--variant", "pusher-windy"], "unknown variant 'pusher-windy'"),
    (["evaluate", "--instances", "0"], "--instances must be >= 1, got 0"),
    (["evaluate", "--real", "1"], "--real must be >= 2, got 1"),
    (["evaluate", "--ensemble", "0"], "--ensemble needs at least one member"),
    (["evaluate", "--agent", "nosuch"], "unknown agent for cartpole-stochastic 'nosuch'"),
    (["evaluate", "--planner-precision", "fp8"], "--planner-precision must be one of"),
    (["histogram", "--agent", "lqr"], "unknown agent for pusher-stochastic 'lqr'"),
    (["collect", "--episodes", "0"], "--episodes must be >= 1, got 0"),
    (["train", "data.npz", "--epochs", "0"], "--epochs must be >= 1, got 0"),
    (["assess", "m.pt", "--samples", "0"], "--samples must be >= 1, got 0"),
    (["reproduce", "--backend", "slurm"], "unknown backend 'slurm'"),
    (["evaluate", "--data", "expert"], "unknown training data 'expert'"),
    (["reproduce", "--threads", "0"], "--threads must be >= 1, got 0"),
    (["reproduce", "--ray-address", "auto"], "--ray-address needs --backend ray"),
]


def test_an_argument_the_command_line_can_refuse_alone_is_refused_before_torch_loads(tmp_path):
    code = (
        "import contextlib, io, json, sys\n"
        "from competency.cli import main\n"
        "said = []\n"
        f"for args in {[args for args, _ in REFUSED_AT_ONCE]!r}:\n"
        "    sys.argv, err = ['competency', *args], io.StringIO()\n"
        "    with contextlib.redirect_stderr(err):\n"
        "        try:\n"
        "            main()\n"
        "        except SystemExit as e:\n"
        "            said.append([e.code, err.getvalue(), 'torch' in sys.modules])\n"
        "print(json.dumps(said))\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=tmp_path
    )
    assert r.returncode == 0, r.stderr
    said = json.loads(r.stdout)
    assert len(said) == len(REFUSED_AT_ONCE)
    for (args, message), (exit_code, err, torch_loaded) in zip(REFUSED_AT_ONCE, said, strict=True):
        assert exit_code == 1 and message in err and len(err.strip().splitlines()) == 1, args
        assert not torch_loaded, args


def test_our_envs_are_registered_once_gymnasium_is_imported_after_competency():
    r = _python(
        "import competency, sys\n"
        "assert 'gymnasium' not in sys.modules\n"
        "import gymnasium as gym\n"
        "print(gym.make('competency/CartPoleContinuous-v0').spec.max_episode_steps)\n"
    )
    assert r.returncode == 0, r.stderr
    assert int(r.stdout) > 0


def test_the_help_and_the_early_checks_use_the_librarys_names():
    from competency import calibration, experiment
    from competency.cli import options
    from competency.models import MODELS
    from competency.policies.mpc import PRECISIONS
    from competency.presets import PRESETS
    from competency.tasks import TASKS, VARIANTS

    assert options.VARIANTS == tuple(TASKS) == tuple(VARIANTS)
    assert options.PRESETS == tuple(PRESETS)
    assert options.MODELS == tuple(MODELS)
    assert options.BINS == calibration.BINS
    assert options.AGENTS == {name: tuple(task.agents) for name, task in TASKS.items()}
    assert options.PRECISIONS == tuple(PRECISIONS)
    assert options.DATA == experiment.DATA


@pytest.mark.parametrize("name", ["MODELS", "Trajectories", "calibration", "envs", "load_model"])
def test_the_packages_names_load_on_first_use(name):
    import competency as cp

    assert getattr(cp, name) is not None and name in dir(cp)
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        cp.nothing  # noqa: B018


def test_a_task_of_ones_own_gets_first_try_sizes_unless_it_asks_for_more():
    from competency.cli import options

    assert options.preset_for(None, own_task=True) == options.FIRST_TRY == "demo"
    assert options.preset_for(None, own_task=False) == "quick"
    assert options.preset_for("paper", own_task=True) == "paper"
