"""The package's modules import one another one way only: no cycle, lazy imports included.

A cycle that works today only because one side imports inside a function still ties the two
modules together (neither can be read, tested or changed alone) and breaks the day someone
hoists the import. The graph is built from the source with ``ast``, so it sees the imports
inside functions too, without importing anything.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: source folder -> the dotted package it installs as (pyproject's package-dir)
PACKAGES = {"core": "actionbench.core", "plugins": "actionbench.plugins", "tasks": "actionbench.tasks", "schemas": "actionbench.schemas"}


def package_modules() -> dict[str, Path]:
    """Every module of the package: dotted name -> file."""
    mods = {}
    for folder, pkg in PACKAGES.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = list(path.relative_to(ROOT / folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join([pkg, *parts])] = path
    return mods


def _resolve(name: str, mods: dict[str, Path]) -> str | None:
    """The package module that ``import name`` loads: the longest known prefix of it."""
    parts = name.split(".")
    for n in range(len(parts), 0, -1):
        candidate = ".".join(parts[:n])
        if candidate in mods:
            return candidate
    return None


def import_graph(mods: dict[str, Path] | None = None) -> dict[str, set[str]]:
    """module -> the package modules it imports (module level and inside functions alike).

    ``from X import Y`` points at the module X.Y where Y is a submodule, else at X. Parent
    packages that Python loads on the way are not edges: a submodule that is imported by its
    package's ``__init__`` and itself names nothing from that ``__init__`` forms no cycle.
    """
    mods = mods if mods is not None else package_modules()
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for mod, path in mods.items():
        is_pkg = path.name == "__init__.py"
        here = mod if is_pkg else mod.rsplit(".", 1)[0]  # the package relative imports start from
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base_parts = here.split(".")[: len(here.split(".")) - (node.level - 1)]
                    base = ".".join(base_parts + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in mods else base for alias in node.names]
            for target in targets:
                dep = _resolve(target, mods)
                if dep is not None and dep != mod:
                    graph[mod].add(dep)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of the graph as [a, b, ..., a], or None (iterative depth-first search)."""
    WHITE, GREY, BLACK = 0, 1, 2
    colour = dict.fromkeys(graph, WHITE)
    for start in sorted(graph):
        if colour[start] != WHITE:
            continue
        stack = [(start, iter(sorted(graph[start])))]
        path = [start]
        colour[start] = GREY
        while stack:
            node, children = stack[-1]
            child = next(children, None)
            if child is None:
                colour[node] = BLACK
                stack.pop()
                path.pop()
            elif colour[child] == GREY:
                return path[path.index(child):] + [child]
            elif colour[child] == WHITE:
                colour[child] = GREY
                stack.append((child, iter(sorted(graph[child]))))
                path.append(child)
    return None


def test_the_package_import_graph_has_no_cycle():
    graph = import_graph()
    assert len(graph) > 50 and sum(map(len, graph.values())) > 100  # the walk found the package
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_the_graph_sees_function_level_and_relative_imports(tmp_path):
    """The checker itself: a cycle closed by a lazy relative import is found."""
    (tmp_path / "a.py").write_text("from . import b\n")
    (tmp_path / "b.py").write_text("def f():\n    from .a import g\n")
    (tmp_path / "c.py").write_text("import actionbench.x.a\n")
    mods = {"actionbench.x.a": tmp_path / "a.py", "actionbench.x.b": tmp_path / "b.py", "actionbench.x.c": tmp_path / "c.py"}
    graph = import_graph(mods)
    assert graph == {"actionbench.x.a": {"actionbench.x.b"}, "actionbench.x.b": {"actionbench.x.a"}, "actionbench.x.c": {"actionbench.x.a"}}
    assert find_cycle(graph) in (["actionbench.x.a", "actionbench.x.b", "actionbench.x.a"], ["actionbench.x.b", "actionbench.x.a", "actionbench.x.b"])
    assert find_cycle({"p": {"q"}, "q": set()}) is None
