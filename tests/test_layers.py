"""The package's floors: no module imports one that imports it back, not even lazily
(docs/design.md, "The flow")."""

import ast
from pathlib import Path

import competency

ROOT = Path(competency.__file__).parent


def _module(path: Path) -> str:
    parts = ["competency", *path.relative_to(ROOT).with_suffix("").parts]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, modules: set[str]) -> set[str]:
    """The package's modules that ``path`` imports anywhere (a function's body included)."""
    name = _module(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*up, base] if base else up)
            # ``from a import b``: the module a.b where there is one, else a's name b
            targets = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in modules]
            targets += [base] if len(targets) < len(node.names) else []
        else:
            continue
        found |= set(targets) & modules
    # importing a.b.c from outside a.b runs a.b's __init__ first (the top package's is
    # left out: it gathers the public API)
    outside = {p for t in found for p in _parents(t) if not name.startswith(p + ".")}
    found |= outside & modules
    return found - {name}


def _parents(module: str) -> list[str]:
    """The packages Python imports before ``module``, the top package left out."""
    parts = module.split(".")
    return [".".join(parts[:i]) for i in range(2, len(parts))]


def _graph() -> dict[str, set[str]]:
    paths = {_module(p): p for p in ROOT.rglob("*.py")}
    return {m: _imports(p, set(paths)) for m, p in paths.items()}


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                return stack[stack.index(n) :] + [n]
            if n not in state and (found := visit(n)):
                return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return None


def test_a_subpackages_init_runs_before_its_module():
    assert _parents("competency.models.ensemble") == ["competency.models"]
    assert _parents("competency.trust") == []


def test_the_graph_finds_a_lazy_circle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}
    assert _cycle(graph) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_circle_in_the_package_lazy_imports_included():
    graph = _graph()
    assert "competency.experiment" in graph["competency.report"]  # the walk sees imports
    # the modules named and the subpackages Python runs first, not the top package: its
    # __init__ gathers the public API, and a module naming ``competency`` itself would
    # close a circle through it
    cycle = _cycle(graph)
    assert cycle is None, " -> ".join(cycle)


def _reachable(graph: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        for n in graph[todo.pop()] - seen:
            seen.add(n)
            todo.append(n)
    return seen


def test_a_task_pulls_in_no_configuration_layer():
    """A user's task imports `competency.tasks`: that must not bring the presets (and with
    them every model's config) along, not even through a module it imports."""
    graph = _graph()
    assert "competency.presets" in _reachable(graph, "competency.experiment")  # it can fail
    assert "competency.presets" not in _reachable(graph, "competency.tasks")
