"""The package's import graph: no module-level import circle, and no import inside a function that
only hides one (moving it to the top of its module must not close a circle)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: where each part of the installed package lives in the checkout (pyproject's package-dir)
SOURCES = {"s2r_lightning": ROOT / "src" / "s2r_lightning", "s2r_lightning.callbacks": ROOT / "callbacks"}


def _modules() -> dict[str, Path]:
    mods: dict[str, Path] = {}
    for prefix, base in SOURCES.items():
        for path in sorted(base.rglob("*.py")):
            parts = path.relative_to(base).with_suffix("").parts
            name = ".".join((prefix, *parts[:-1], *(() if parts[-1] == "__init__" else parts[-1:])))
            mods[name] = path
    return mods


def _targets(node: ast.Import | ast.ImportFrom, importer: str, mods: dict[str, Path]) -> set[str]:
    """The package modules an import statement runs: the module itself and the packages above it
    (those not above the importer: its own packages are already being imported)."""
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        base = node.module or ""
        if node.level:  # relative: from the importer's package
            pkg = importer if mods[importer].name == "__init__.py" else importer.rpartition(".")[0]
            pkg = ".".join(pkg.split(".")[: len(pkg.split(".")) - node.level + 1])
            base = f"{pkg}.{base}" if base else pkg
        names = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
    out = set()
    for name in names:
        parts = name.split(".")
        for i in range(1, len(parts) + 1):
            prefix = ".".join(parts[:i])
            if prefix in mods and not (importer == prefix or importer.startswith(prefix + ".")):
                out.add(prefix)
    return out


def _is_type_checking(node: ast.If) -> bool:
    return isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING"


def _imports(mods: dict[str, Path]) -> tuple[dict[str, set[str]], list[tuple[str, int, str]]]:
    """(module-level edges, [(importer, line, imported)] of the imports inside functions)."""
    top: dict[str, set[str]] = {m: set() for m in mods}
    inner: list[tuple[str, int, str]] = []

    def visit(node: ast.AST, name: str, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                continue  # annotations only: never run
            if isinstance(child, ast.Import | ast.ImportFrom):
                for target in _targets(child, name, mods):
                    if in_function:
                        inner.append((name, child.lineno, target))
                    else:
                        top[name].add(target)
            visit(child, name, in_function or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda))

    for name, path in mods.items():
        visit(ast.parse(path.read_text()), name, False)
    return top, inner


def _path(edges: dict[str, set[str]], start: str, goal: str) -> list[str] | None:
    """A chain of module-level imports from start to goal (depth first), or None."""
    stack, seen = [(start, [start])], {start}
    while stack:
        node, chain = stack.pop()
        if node == goal:
            return chain
        for nxt in sorted(edges[node] - seen):
            seen.add(nxt)
            stack.append((nxt, [*chain, nxt]))
    return None


def test_no_module_level_import_circle() -> None:
    mods = _modules()
    top, _ = _imports(mods)
    assert len(mods) > 30 and sum(map(len, top.values())) > 30  # the package was found and parsed
    circles = []
    for a in mods:
        for b in top[a]:
            back = _path(top, b, a)
            if back is not None:
                circles.append(" -> ".join([a, *back]))
    assert not circles, circles


def test_no_import_inside_a_function_hides_a_circle() -> None:
    mods = _modules()
    top, inner = _imports(mods)
    hidden = []
    for importer, line, target in inner:
        back = _path(top, target, importer)
        if back is not None:
            hidden.append(f"{mods[importer].relative_to(ROOT)}:{line}: {' -> '.join([importer, *back])}")
    assert not hidden, hidden
