"""The package's import graph: no circles, and the layers import only downwards.

Every ``import`` and ``from ... import`` in ``swooper_rt/`` is read from the source (ast),
at module level and inside functions alike (a deferred import is still a dependency), and
resolved to the package's modules: ``from swooper_rt.x import y`` depends on the module
``swooper_rt.x.y`` when that is a module, else on ``swooper_rt.x``; importing a submodule
also runs its packages' ``__init__``. A circle is a strongly connected component of more
than one module (or a module importing itself).
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "swooper_rt"


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _type_checking_only(tree: ast.Module) -> set[int]:
    """Ids of the import nodes inside ``if TYPE_CHECKING:`` blocks (no runtime dependency)."""
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip.update(id(n) for part in node.body for n in ast.walk(part))
    return skip


def imported_names(path: Path, name: str, known: dict[str, Path] | None = None) -> Iterator[str]:
    """Every module an import statement in ``path`` loads at run time (absolute names):
    ``from a import b`` names ``a.b`` when that is a module of ``known``, else ``a``."""
    known = modules() if known is None else known
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    tree = ast.parse(path.read_text(), str(path))
    skip = _type_checking_only(tree)
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[: len(anchor) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                yield sub if sub in known else base


def import_graph() -> dict[str, set[str]]:
    """Module -> the package modules it loads at run time: each imported module and the
    packages above it whose ``__init__`` runs first (not the importer's own packages: a
    package that imports its submodules is no circle with them)."""
    known = modules()
    graph: dict[str, set[str]] = {}
    for name, path in known.items():
        own = {".".join(name.split(".")[:i]) for i in range(1, name.count(".") + 1)}
        deps: set[str] = set()
        for target in imported_names(path, name, known):
            parts = target.split(".")
            for i in range(1, len(parts) + 1):
                prefix = ".".join(parts[:i])
                explicit = i == len(parts)
                if prefix in known and prefix != name and (explicit or prefix not in own):
                    deps.add(prefix)
        graph[name] = deps
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    found: list[list[str]] = []
    counter = 0
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def test_the_package_has_no_import_circles() -> None:
    found = circles(import_graph())
    assert not found, "import circles:\n" + "\n".join(" <-> ".join(c) for c in found)


def test_the_circle_finder_finds_circles_at_any_depth() -> None:
    """The finder itself: a two-module circle, a longer one through a function-level import
    and a clean graph."""
    assert circles({"a": {"b"}, "b": {"a"}}) == [["a", "b"]]
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set()}) == [["a", "b", "c"]]
    assert circles({"a": {"b"}, "b": {"c"}, "c": set()}) == []


def test_function_level_imports_are_read_and_type_checking_ones_are_not(tmp_path: Path) -> None:
    source = tmp_path / "x.py"
    source.write_text(
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from swooper_rt.loop import ControlLoop\n"
        "def f():\n    from swooper_rt.cli import main\n    import swooper_rt.app\n"
        "    from swooper_rt.betaflight import msp\n"
    )
    names = set(imported_names(source, "swooper_rt.x"))
    assert names == {"typing", "swooper_rt.cli", "swooper_rt.app", "swooper_rt.betaflight.msp"}


LAYERS = {
    "swooper_rt.drivers": ("swooper_rt.control", "swooper_rt.estimation"),
    "swooper_rt.betaflight": ("swooper_rt.control", "swooper_rt.estimation", "swooper_rt.hil"),
}
"""A package -> the packages none of its modules may import: the drivers feed the core and
know nothing of it (docs/architecture.md)."""


@pytest.mark.parametrize("package", sorted(LAYERS))
def test_drivers_import_nothing_from_the_core(package: str) -> None:
    graph = import_graph()
    bad = sorted(
        f"{m} -> {d}"
        for m, deps in graph.items()
        if m == package or m.startswith(package + ".")
        for d in deps
        if any(d == f or d.startswith(f + ".") for f in LAYERS[package])
    )
    assert not bad, "\n".join(bad)
