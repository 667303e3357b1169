"""The package's structure, read from its source: the import graph has no circle, the inference
side never imports the training package, no private name crosses a module boundary, no module
grows past 1,000 lines. Every import counts, those inside functions too (a lazy import is still
a dependency)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "ltnet"
MAX_LINES = 1000
# What a user runs to predict (and adapt one pair): none of it may need ltnet.train.
INFERENCE_SIDE = ("ltnet.inference", "ltnet.predict", "ltnet.adapt", "ltnet.export", "ltnet.confidence")
INFERENCE_LAYERS = ("ltnet.ops", "ltnet.model", "ltnet.io", "ltnet.losses")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(path): path for path in sorted(PACKAGE.rglob("*.py"))}


def _imports(name: str, path: Path, modules: dict[str, Path]) -> list[tuple[str, str | None]]:
    """(imported module, imported name or None) for every ltnet import in the file."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "ltnet":
                continue
            for alias in node.names:
                submodule = f"{target}.{alias.name}"
                found.append((submodule, None) if submodule in modules else (target, alias.name))
        elif isinstance(node, ast.Import):
            found += [(alias.name, None) for alias in node.names if alias.name.split(".")[0] == "ltnet"]
    return found


def _graph() -> dict[str, set[str]]:
    """module -> the modules it imports. A package's ``__init__`` is left out as a target: the
    ltnet packages only list names to import on first use (``ltnet._lazy``), and importing a
    submodule runs its parents' ``__init__`` anyway."""
    modules = _modules()
    packages = {name for name, path in modules.items() if path.name == "__init__.py"}
    graph = {}
    for name, path in modules.items():
        targets = {target for target, _ in _imports(name, path, modules)}
        graph[name] = {t for t in targets if t in modules and t not in packages and t != name}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on_stack, components = {}, {}, [], set(), []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                components.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return components


def _reachable(graph: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        for w in graph[todo.pop()] - seen:
            seen.add(w)
            todo.append(w)
    return seen


def test_the_graph_is_read_right():
    """The reader sees a known edge and a known lazy (in-function) edge."""
    graph = _graph()
    assert "ltnet.model.ltnet" in graph["ltnet.model.loading"]
    assert "ltnet.adapt" in graph["ltnet.inference"]  # imported inside StereoMatcher.compute


def test_no_import_circle():
    assert _cycles(_graph()) == []


@pytest.mark.parametrize("start", INFERENCE_SIDE + INFERENCE_LAYERS)
def test_inference_never_imports_the_training_package(start):
    graph = _graph()
    starts = [name for name in graph if name == start or name.startswith(start + ".")]
    assert starts, f"no module {start}"
    for name in starts:
        training = sorted(m for m in _reachable(graph, name) | {name} if m.startswith("ltnet.train"))
        assert training == [], f"{name} reaches {training}"


def test_no_private_name_crosses_a_module():
    modules = _modules()
    crossing = []
    for name, path in modules.items():
        for target, imported in _imports(name, path, modules):
            if imported and imported.startswith("_") and not imported.startswith("__"):
                if f"{target}.{imported}" not in modules and not (target == "ltnet" and imported == "_C"):
                    crossing.append(f"{name} imports {imported} from {target}")
    assert crossing == []


def test_no_module_over_the_limit():
    long = {name: n for name, path in _modules().items() if (n := len(path.read_text().splitlines())) > MAX_LINES}
    assert long == {}
