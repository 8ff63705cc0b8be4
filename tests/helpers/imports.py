"""The import graph of a package, drawn from its source with ``ast``: every import, lazy ones (inside functions)
included, relative ones resolved, and ``importlib.import_module("...")`` / ``__import__("...")`` with a literal.

Used by tests/test_layers.py on ``src/overproj_pipeline`` and, to show that the checks can fail, on fake packages.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Import:
    source: str  # the importing module, e.g. ``pkg.core.runs``
    target: str  # the imported module as written, made absolute: ``pkg.core.training.stacked``, ``mlflow.entities``
    path: Path
    line: int
    lazy: bool  # not run at import time: inside a function (a lazy import), or under ``if TYPE_CHECKING:``

    def where(self, root: Path | None = None) -> str:
        path = self.path.relative_to(root) if root else self.path
        return f"{path}:{self.line}{' (lazy)' if self.lazy else ''}"


def modules_of(src: Path, package: str) -> dict[str, Path]:
    """Every module of ``package`` (the folder ``src/package``): dotted name -> file (``__init__.py`` for a package)."""
    modules = {}
    for path in sorted((src / package).rglob("*.py")):
        parts = list(path.relative_to(src).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        modules[".".join(parts)] = path
    return modules


def _absolute(module: str, is_package: bool, level: int, name: str | None) -> str:
    """``from <level dots><name> import ...`` in ``module``, made absolute."""
    if level == 0:
        return name or ""
    base = module.split(".")
    if not is_package:
        base = base[:-1]  # a module's relative imports start at its package
    if level - 1 >= len(base):
        raise ValueError(f"{module}: relative import beyond the top-level package (level {level})")
    base = base[: len(base) - (level - 1)]
    return ".".join(base + ([name] if name else []))


def _literal_import(node: ast.Call) -> str | None:
    """The module named by ``importlib.import_module("x")``, ``import_module("x")`` or ``__import__("x")``."""
    func = node.func
    name = func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else None
    if (
        name in ("import_module", "__import__")
        and node.args
        and isinstance(node.args[0], ast.Constant)
        and isinstance(node.args[0].value, str)
    ):
        return node.args[0].value
    return None


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def imports_of(path: Path, module: str, modules: Iterable[str] = ()) -> list[Import]:
    """Every import in the file ``path`` of ``module``; ``from x import y`` names the module ``x.y`` where
    ``modules`` has it (a submodule), else ``x``."""
    known = set(modules)
    is_package = path.name == "__init__.py"
    found: list[Import] = []

    def visit(node: ast.AST, lazy: bool) -> None:
        if isinstance(node, ast.Import):
            for alias in node.names:
                found.append(Import(module, alias.name, path, node.lineno, lazy))
        elif isinstance(node, ast.ImportFrom):
            base = _absolute(module, is_package, node.level, node.module)
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                found.append(Import(module, sub if sub in known else base, path, node.lineno, lazy))
        elif isinstance(node, ast.Call) and (target := _literal_import(node)):
            found.append(Import(module, target, path, node.lineno, lazy))
        inner = (
            lazy
            or isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            or (isinstance(node, ast.If) and _is_type_checking(node.test))
        )
        for child in ast.iter_child_nodes(node):
            visit(child, inner)

    visit(ast.parse(path.read_text(), filename=str(path)), False)
    return found


def package_imports(src: Path, package: str) -> list[Import]:
    """Every import of every module of ``package``."""
    modules = modules_of(src, package)
    return [imp for module, path in modules.items() for imp in imports_of(path, module, modules)]


def resolve(target: str, modules: Iterable[str]) -> str | None:
    """The module of the package that an import of ``target`` runs last: ``target`` itself, or the longest prefix of
    it that is a module (``pkg.mod.name`` -> ``pkg.mod``); ``None`` outside the package."""
    known = set(modules)
    parts = target.split(".")
    for end in range(len(parts), 0, -1):
        if ".".join(parts[:end]) in known:
            return ".".join(parts[:end])
    return None


def internal_edges(imports: Iterable[Import], modules: Iterable[str]) -> dict[tuple[str, str], list[Import]]:
    """(importer, imported) between modules of the package, each with the import statements behind it."""
    known = set(modules)
    edges: dict[tuple[str, str], list[Import]] = {}
    for imp in imports:
        target = resolve(imp.target, known)
        if target is not None and target != imp.source:
            edges.setdefault((imp.source, target), []).append(imp)
    return edges


def cycles(edges: Iterable[tuple[str, str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted, sorted by first module."""
    graph: dict[str, list[str]] = {}
    for a, b in edges:
        graph.setdefault(a, []).append(b)
        graph.setdefault(b, [])
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                connect(w)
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
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    return sorted(found)


def layer_of(module: str, package: str, layers: Sequence[str], entry_points: Mapping[str, str]) -> str | None:
    """The layer of ``module``: its first folder under ``package`` where that is a layer, else the layer that
    ``entry_points`` gives the module (Kedro's fixed files); ``None``: in no layer."""
    if module in entry_points:
        return entry_points[module]
    parts = module.split(".")
    if parts[0] == package and len(parts) > 1 and parts[1] in layers:
        return parts[1]
    return None


# --- the checks: each returns its findings, one line each (an empty list: the check passes) -----------------------


def cycle_findings(src: Path, package: str, allowed: Iterable[tuple[str, str]] = ()) -> list[str]:
    """One line per import statement inside an import cycle (edges in ``allowed`` left out of the graph)."""
    modules = modules_of(src, package)
    edges = internal_edges(package_imports(src, package), modules)
    for edge in allowed:
        edges.pop(tuple(edge), None)
    lines = []
    for component in cycles(edges):
        members = set(component)
        lines.append(f"cycle of {len(component)} modules: {', '.join(component)}")
        for (a, b), statements in sorted(edges.items()):
            if a in members and b in members:
                lines.append(f"    {a} -> {b}  ({', '.join(s.where(src) for s in statements)})")
    return lines


def layer_findings(
    src: Path,
    package: str,
    layers: Sequence[str],
    entry_points: Mapping[str, str],
    allowed: Iterable[tuple[str, str]] = (),
) -> list[str]:
    """One line per upward import (a module importing one of a higher layer) and per module in no layer."""
    rank = {layer: i for i, layer in enumerate(layers)}
    modules = modules_of(src, package)
    lines = [
        f"{m} ({modules[m].relative_to(src)}) is in no layer"
        for m in modules
        if layer_of(m, package, layers, entry_points) is None
    ]
    allowed = {tuple(edge) for edge in allowed}
    for (a, b), statements in sorted(internal_edges(package_imports(src, package), modules).items()):
        la, lb = layer_of(a, package, layers, entry_points), layer_of(b, package, layers, entry_points)
        if la and lb and rank[lb] > rank[la] and (a, b) not in allowed:
            lines.append(f"{a} [{la}] -> {b} [{lb}]  ({', '.join(s.where(src) for s in statements)})")
    return lines


def forbidden_findings(src: Path, package: str, layer: str, forbidden: Iterable[str]) -> list[str]:
    """One line per import, in any file of ``package.layer``, of a top-level module in ``forbidden`` or of a module
    of ``package`` outside ``package.layer``."""
    forbidden = set(forbidden)
    inside = f"{package}.{layer}"
    modules = modules_of(src, package)
    lines = []
    for module, path in modules.items():
        if module != inside and not module.startswith(inside + "."):
            continue
        for imp in imports_of(path, module, modules):
            top = imp.target.split(".")[0]
            outside = top == package and imp.target != inside and not imp.target.startswith(inside + ".")
            if top in forbidden or outside:
                lines.append(f"{module} imports {imp.target}  ({imp.where(src)})")
    return lines


def allowed_edges_missing(src: Path, package: str, allowed: Iterable[tuple[str, str]]) -> list[str]:
    """The entries of an allow-list that are no longer imports of the package (the list must stay current)."""
    edges = internal_edges(package_imports(src, package), modules_of(src, package))
    return [f"{a} -> {b}" for a, b in allowed if (a, b) not in edges]
