"""No private name crosses a module (docs/design.md, "The flow"; STYLE.md 15): what a module
of ``src/`` or ``benchmarks/`` imports from another, or reads off another it imported, is
that module's public API. A private *module* (``competency._io``) is the package's own
helper and may be imported inside the package; a name ``_x`` defined in a module may not."""

import ast
from pathlib import Path

ROOT = Path(__file__).parent.parent
FOLDERS = (ROOT / "src", ROOT / "benchmarks")


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def _is_module(dotted: str) -> bool:
    """Whether ``dotted`` names a module or package of ours (``competency._io``)."""
    parts = dotted.split(".")
    for base in FOLDERS:
        path = base.joinpath(*parts)
        if path.with_suffix(".py").exists() or (path / "__init__.py").exists():
            return True
    return False


def private_imports(source: str, where: str = "<module>") -> list[str]:
    """``file:line name`` of every private name ``source`` imports from another module
    (``from m import _x``) or reads off a module it imported (``m._x``)."""
    tree = ast.parse(source)
    found, modules = [], set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            modules |= {(a.asname or a.name).split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module != "__future__":
            for a in node.names:
                dotted = f"{node.module}.{a.name}" if node.module else a.name
                if _private(a.name) and not (node.level == 0 and _is_module(dotted)):
                    found.append(f"{where}:{node.lineno} from {node.module} import {a.name}")
                modules.add(a.asname or a.name)
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Attribute)
            and _private(node.attr)
            and isinstance(node.value, ast.Name)
            and node.value.id in modules
        ):
            dotted = f"{node.value.id}.{node.attr}"
            if not _is_module(f"competency.{node.attr}"):
                found.append(f"{where}:{node.lineno} {dotted}")
    return found


def test_the_scan_finds_a_private_name_imported_or_read_off_a_module():
    source = (
        "from competency.experiment import _chunks, load_truth\n"
        "from competency import experiment as ex\n"
        "import numpy as np\n"
        "x = ex._forecast_chunk\n"
        "y = np._private_thing\n"
        "def _mine(): ...\n"
        "z = _mine()\n"
    )
    assert private_imports(source, "f.py") == [
        "f.py:1 from competency.experiment import _chunks",
        "f.py:4 ex._forecast_chunk",
        "f.py:5 np._private_thing",
    ]


def test_the_scan_lets_a_private_module_of_the_package_be_imported():
    source = "from competency import _io\nfrom competency._io import atomic_write\n"
    assert private_imports(source) == []


def test_no_private_name_crosses_a_module_in_src_or_benchmarks():
    found = [
        hit
        for folder in FOLDERS
        for path in sorted(folder.rglob("*.py"))
        for hit in private_imports(path.read_text(), str(path.relative_to(ROOT)))
    ]
    assert not found, "private names imported across modules:\n" + "\n".join(found)


def long_positional_calls(source: str, most: int = 3) -> list[str]:
    """``line: call`` of every call in ``source`` that passes more than ``most`` arguments
    by position."""
    return [
        f"{node.lineno}: {ast.unparse(node.func)}"
        for node in ast.walk(ast.parse(source))
        if isinstance(node, ast.Call) and len(node.args) > most
    ]


def test_the_experiment_names_the_arguments_of_every_call_of_more_than_three():
    assert long_positional_calls("f(a, b, c)\ng(a, b, c, d)\nh(a, b, c, d=1)\n") == ["2: g"]
    source = (ROOT / "src" / "competency" / "experiment.py").read_text()
    assert long_positional_calls(source) == []
