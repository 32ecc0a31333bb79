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


def test_our_envs_are_registered_once_gymnasium_is_imported_after_competency():
    r = _python(
        "import competency, sys\n"
        "assert 'gymnasium' not in sys.modules\n"
        "import gymnasium as gym\n"
        "print(gym.make('competency/CartPoleContinuous-v0').spec.max_episode_steps)\n"
    )
    assert r.returncode == 0, r.stderr
    assert int(r.stdout) > 0


def test_the_help_lists_the_librarys_names():
    from competency import calibration
    from competency.cli import options
    from competency.models import MODELS
    from competency.presets import PRESETS
    from competency.tasks import TASKS, VARIANTS

    assert options.VARIANTS == tuple(TASKS) == tuple(VARIANTS)
    assert options.PRESETS == tuple(PRESETS)
    assert options.MODELS == tuple(MODELS)
    assert options.BINS == calibration.BINS


@pytest.mark.parametrize("name", ["MODELS", "Trajectories", "calibration", "envs", "load_model"])
def test_the_packages_names_load_on_first_use(name):
    import competency as cp

    assert getattr(cp, name) is not None and name in dir(cp)
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        cp.nothing  # noqa: B018
