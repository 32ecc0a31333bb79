"""The docs site: the tutorial's code runs as written, and the README stays a front door."""

import importlib.util
import re
from pathlib import Path

import numpy as np

ROOT = Path(__file__).parents[1]
TUTORIAL = ROOT / "docs" / "getting-started.md"


def python_blocks(page: Path) -> list[str]:
    """The ```python fenced code blocks of a Markdown page, in order."""
    return re.findall(r"^```python\n(.*?)^```$", page.read_text(), flags=re.M | re.S)


def test_the_tutorial_runs_at_the_tiny_sizes_and_ends_in_a_statement(tmp_path, monkeypatch):
    blocks = python_blocks(TUTORIAL)
    assert len(blocks) >= 5
    assert 'get_preset("tiny")' in blocks[0]  # the page says it runs at tiny's sizes
    monkeypatch.chdir(tmp_path)  # the tutorial saves a checkpoint in its folder
    namespace: dict = {"__name__": "tutorial"}
    for i, block in enumerate(blocks):
        exec(compile(block, f"{TUTORIAL.name}, block {i + 1}", "exec"), namespace)
    import competency as cp

    fc, p, real = namespace["fc"], namespace["p"], namespace["real"]
    sizes = namespace["sizes"]
    assert fc.obs.shape == (sizes.n_instances, sizes.n_samples, 61, 3)
    assert p.shape == (sizes.n_instances,) and np.all((0 <= p) & (p <= 1))
    text = str(cp.statements(fc, namespace["upright"])[0])
    assert re.match(
        r"\d+% confidence \(95% interval \d+-\d+%, 8 forecasts\) that the pendulum", text
    )
    assert 0 <= cp.brier_score(p, cp.met(namespace["upright"], real)) <= 1
    assert namespace["s0"].shape == (3, 3)
    assert (tmp_path / "pendulum-rvae.pt").exists()


def test_the_readme_is_a_front_door():
    readme = (ROOT / "README.md").read_text()
    lines = readme.splitlines()
    assert len(lines) <= 200
    first_block = readme.split("```bash\n")[1].split("```")[0]
    assert first_block.startswith("make demo") and "\nmake test" in first_block


def test_no_docstring_cites_a_readme_section():
    cited = [
        f"{path.relative_to(ROOT)}:{n}"
        for path in sorted((ROOT / "src").rglob("*"))
        if path.suffix in (".py", ".cpp")
        for n, line in enumerate(path.read_text().splitlines(), 1)
        if "README" in line
    ]
    assert cited == []


def test_the_cli_reference_is_what_the_command_line_says():
    spec = importlib.util.spec_from_file_location(
        "cli_reference", ROOT / "scripts" / "cli_reference.py"
    )
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    page = script.PAGE.read_text()
    assert page.endswith(script.section()), "run python scripts/cli_reference.py"
    assert "### `competency evaluate`" in page and "| `--data` |" in page
