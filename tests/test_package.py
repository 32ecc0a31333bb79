"""The package's names load on first use and stay what they are whatever is imported first."""

import subprocess
import sys


def test_a_submodule_imported_first_does_not_hide_its_function():
    code = (
        "import competency.monitor, competency.compare, competency.rollout\n"
        "import competency.forecast as f\n"
        "import competency as cp\n"
        "print(callable(cp.forecast), callable(cp.rollout), cp.forecast is f,\n"
        "      callable(cp.monitor) and callable(cp.compare),\n"
        "      type(sys.modules['competency.forecast']).__name__)"
    )
    out = subprocess.run([sys.executable, "-c", "import sys\n" + code], capture_output=True,
                         text=True, check=True).stdout.split()  # fmt: skip
    assert out == ["True", "True", "True", "True", "module"]


def test_a_function_named_as_its_submodule_is_the_function():
    code = "import competency as cp; print(callable(cp.forecast), callable(cp.rollout))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()  # fmt: skip
    assert out == ["True", "True"]
