"""No import cycle inside ``rmfcli/``: a static import graph of the package, its strongly
connected components, and a failure that lists every cycle.

What counts as an import of module B by module A (an edge A → B):

* every ``import B`` and ``from B import x`` anywhere in A — at the top, and inside functions,
  methods and other blocks too. An import inside a function still makes A need B (it only
  delays when), and a cycle through one is a real cycle: it works until someone moves the
  import to the top, or until B is imported first, and meanwhile each side must be read
  knowing the other (``replay.py`` ↔ ``dataset/`` and ``sim/mesh.py`` ↔ ``sim/world.py`` were
  cycles through function-level imports);
* ``from P import x`` where ``P.x`` is a module is an import of ``P.x``; where ``x`` is a name
  defined in ``P`` it is an import of ``P`` (its ``__init__.py`` for a package);
* relative imports are resolved against A's package.

What does not count:

* imports under ``if TYPE_CHECKING:`` (or ``typing.TYPE_CHECKING``): they never run, and they
  are how two modules name each other's types without needing each other;
* the parent packages that Python runs first when it imports ``P.x`` (``P/__init__.py``):
  that is not a use of anything in ``P``, and counting it would make a cycle of every package
  whose ``__init__`` imports its own submodules;
* imports of anything outside ``rmfcli``.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

PACKAGE_ROOT = Path(__file__).resolve().parents[1] / "rmfcli"


@dataclass(frozen=True)
class Import:
    """One import statement's edge: where it is and whether it runs only when called."""

    target: str
    line: int
    in_function: bool


def module_names(root: Path, package: str) -> dict[str, Path]:
    """Every module of the package at ``root`` (a folder with ``__init__.py``), by its dotted
    name: ``P/__init__.py`` is ``P``, ``P/a/b.py`` is ``P.a.b``."""
    names: dict[str, Path] = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        names[".".join([package, *parts])] = path
    return names


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


class _Imports(ast.NodeVisitor):
    """The import statements of one module, with whether each is inside a function."""

    def __init__(self) -> None:
        self.found: list[tuple[ast.Import | ast.ImportFrom, bool]] = []
        self._depth = 0

    def visit_If(self, node: ast.If) -> None:
        if _is_type_checking(node.test):
            for child in node.orelse:  # `else:` of TYPE_CHECKING runs
                self.visit(child)
            return
        self.generic_visit(node)

    def _function(self, node: ast.AST) -> None:
        self._depth += 1
        self.generic_visit(node)
        self._depth -= 1

    def visit_FunctionDef(self, node: ast.FunctionDef) -> None:
        self._function(node)

    def visit_AsyncFunctionDef(self, node: ast.AsyncFunctionDef) -> None:
        self._function(node)

    def visit_Lambda(self, node: ast.Lambda) -> None:
        self._function(node)

    def visit_Import(self, node: ast.Import) -> None:
        self.found.append((node, self._depth > 0))

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        self.found.append((node, self._depth > 0))


def _resolve_from(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    """The absolute name ``from …`` refers to (``node.module`` with its leading dots)."""
    if node.level == 0:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    if node.level > 1:
        base = base[: -(node.level - 1)]
    return ".".join([*base, *([node.module] if node.module else [])])


def _owning_module(name: str, modules: dict[str, Path]) -> str | None:
    """``name`` if it is a module, else the longest dotted prefix of it that is one."""
    parts = name.split(".")
    while parts:
        candidate = ".".join(parts)
        if candidate in modules:
            return candidate
        parts.pop()
    return None


def import_graph(root: Path, package: str) -> dict[str, dict[str, list[Import]]]:
    """``graph[A][B]``: the statements by which module A imports module B (both in the package)."""
    modules = module_names(root, package)
    graph: dict[str, dict[str, list[Import]]] = {name: {} for name in modules}
    for name, path in modules.items():
        visitor = _Imports()
        visitor.visit(ast.parse(path.read_text(encoding="utf-8"), filename=str(path)))
        for node, in_function in visitor.found:
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            else:
                base = _resolve_from(name, path.name == "__init__.py", node)
                targets = [
                    f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base
                    for alias in node.names
                ]
            owners = {_owning_module(target, modules) for target in targets}
            for owner in sorted(o for o in owners if o is not None):
                graph[name].setdefault(owner, []).append(Import(owner, node.lineno, in_function))
    return graph


def strongly_connected(graph: dict[str, dict[str, list[Import]]]) -> list[list[str]]:
    """Tarjan's strongly connected components that are cycles: two modules or more, or one
    that imports itself; each sorted, the list sorted by its first module."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for succ in graph.get(node, {}):
            if succ not in index:
                visit(succ)
                low[node] = min(low[node], low[succ])
            elif succ in on_stack:
                low[node] = min(low[node], index[succ])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1 or node in graph.get(node, {}):
                components.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return sorted(components)


def describe(component: list[str], graph: dict[str, dict[str, list[Import]]]) -> str:
    """One cycle: its modules, then each import between them, with its line and whether it is
    inside a function."""
    members = set(component)
    lines = [" ↔ ".join(component)]
    for source in component:
        for target, imports in sorted(graph[source].items()):
            if target in members:
                where = ", ".join(
                    f"line {i.line}{' (in a function)' if i.in_function else ''}" for i in imports
                )
                lines.append(f"    {source} imports {target}: {where}")
    return "\n".join(lines)


# -- the cycle finder itself ------------------------------------------------------------------


def _graph(edges: dict[str, list[str]]) -> dict[str, dict[str, list[Import]]]:
    nodes = set(edges) | {t for ts in edges.values() for t in ts}
    return {n: {t: [Import(t, 1, False)] for t in edges.get(n, [])} for n in sorted(nodes)}


def test_the_cycle_finder_finds_every_cycle_and_nothing_else() -> None:
    graph = _graph(
        {
            "a": ["b"],
            "b": ["c"],
            "c": ["a", "d"],  # a → b → c → a
            "d": ["e"],
            "e": [],  # a chain out of the cycle is no cycle
            "f": ["f"],  # imports itself
            "g": ["h"],
            "h": ["g", "i"],  # g ↔ h
            "i": ["d"],
        }
    )
    assert strongly_connected(graph) == [["a", "b", "c"], ["f"], ["g", "h"]]
    assert strongly_connected(_graph({"x": ["y"], "y": ["z"], "z": []})) == []


def test_the_graph_counts_function_level_and_relative_imports_not_type_checking_ones(
    tmp_path: Path,
) -> None:
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("from pkg.sub import b  # a submodule: an edge to it\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text(
        "from typing import TYPE_CHECKING\n"
        "import os\n"
        "if TYPE_CHECKING:\n"
        "    from pkg.sub.b import Thing  # never runs\n"
        "else:\n"
        "    from pkg import c  # runs\n"
    )
    (pkg / "sub" / "b.py").write_text(
        "def later():\n    from ..a import x  # relative, and in a function: it counts\n"
    )
    (pkg / "c.py").write_text("import pkg.sub.b\nfrom pkg import VERSION\n")
    graph = import_graph(pkg, "pkg")
    assert set(graph) == {"pkg", "pkg.sub", "pkg.a", "pkg.sub.b", "pkg.c"}
    assert set(graph["pkg"]) == {"pkg.sub.b"}
    assert set(graph["pkg.a"]) == {"pkg.c"}
    assert graph["pkg.sub.b"]["pkg.a"] == [Import("pkg.a", 2, True)]
    assert set(graph["pkg.c"]) == {"pkg.sub.b", "pkg"}
    # a → c → b → a through the function-level import; pkg → b → a → c → pkg too.
    cycles = strongly_connected(graph)
    assert cycles == [["pkg", "pkg.a", "pkg.c", "pkg.sub.b"]]
    assert "pkg.sub.b imports pkg.a: line 2 (in a function)" in describe(cycles[0], graph)


# -- the package ------------------------------------------------------------------------------


def test_rmfcli_has_no_import_cycle() -> None:
    graph = import_graph(PACKAGE_ROOT, "rmfcli")
    assert "rmfcli.cli" in graph and "rmfcli.filtering" in graph
    cycles = strongly_connected(graph)
    if cycles:
        pytest.fail(
            f"{len(cycles)} import cycle(s) inside rmfcli/ (function-level imports count; "
            "`if TYPE_CHECKING:` ones do not — see this file's docstring):\n"
            + "\n".join(describe(c, graph) for c in cycles),
            pytrace=False,
        )
