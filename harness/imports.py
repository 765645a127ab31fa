"""The repository's import graph, read from the source (``ast``): what the architecture tests measure.

An edge ``a -> b`` is an import statement in module ``a`` naming module ``b`` of the source packages
(``from pkg import mod`` names ``pkg.mod`` when that is a module).  *Module-level* imports are the ones
executed, or seen by a type checker, when the module is imported: every import outside a function body,
``if TYPE_CHECKING:`` blocks included.  Imports inside functions are lazy and counted only by ``depth="any"``.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable
from pathlib import Path

from harness.paths import ROOT
from traffic.waitfor import strong_components

#: The source packages, top of the layers first.
SOURCE_PACKAGES = ("refcart", "clients", "service", "tracker", "robots", "offline", "traffic", "session",
                   "process", "wire", "planner", "control")


def modules(root: Path = ROOT, packages: Iterable[str] = SOURCE_PACKAGES) -> dict[str, Path]:
    """``dotted module name -> file`` of every module of ``packages`` (a package is its ``__init__``)."""
    out: dict[str, Path] = {}
    for pkg in packages:
        for path in sorted((root / pkg).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def _imports(tree: ast.AST, depth: str) -> Iterable[ast.Import | ast.ImportFrom]:
    """Import statements of ``tree``: all of them (``depth="any"``) or those outside function bodies."""
    stack: list[ast.AST] = [tree]
    while stack:
        node = stack.pop()
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.Import | ast.ImportFrom):
                yield child
            elif depth == "any" or not isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
                stack.append(child)


def _package_of(mod: str, path: Path) -> str:
    return mod if path.name == "__init__.py" else mod.rpartition(".")[0]


def graph(root: Path = ROOT, packages: Iterable[str] = SOURCE_PACKAGES,
          depth: str = "module") -> dict[str, set[str]]:
    """``module -> {source modules it imports}``; ``depth`` is ``"module"`` (module level) or ``"any"``.

    Parameters
    ----------
    root : Path
        The repository.
    packages : iterable of str
        Top-level packages whose modules are nodes.
    depth : {"module", "any"}
        Which import statements count (see the module docstring).
    """
    mods = modules(root, packages)
    out: dict[str, set[str]] = {}
    for mod, path in mods.items():
        deps = out.setdefault(mod, set())
        for node in _imports(ast.parse(path.read_text()), depth):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = node.module or ""
                if node.level:
                    pkg = _package_of(mod, path).split(".")
                    base = ".".join(pkg[: len(pkg) - node.level + 1] + ([base] if base else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
            for t in targets:
                while t and t not in mods:  # ``import a.b.c`` of a name inside a module: its module
                    t = t.rpartition(".")[0]
                if t and t != mod:
                    deps.add(t)
    return out


def package_of(mod: str) -> str:
    """The top-level package of a dotted module name."""
    return mod.partition(".")[0]


def package_graph(g: dict[str, set[str]]) -> dict[str, set[str]]:
    """``top-level package -> {other top-level packages it imports}`` of a module graph."""
    out: dict[str, set[str]] = {}
    for a, deps in g.items():
        pa = package_of(a)
        out.setdefault(pa, set()).update(package_of(b) for b in deps if package_of(b) != pa)
    return out


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """The import cycles of ``g``: its strongly connected components of more than one module, each sorted
    (:func:`traffic.waitfor.strong_components`)."""
    return strong_components(g)
