"""The package's architecture, checked from the source: what may import what.

Every module of ``physgen_ros`` and ``msg_adapters`` is parsed with ``ast``; every import
counts, top-level and function-level alike (a lazy import is still a dependency), and importing
a submodule also counts its parent packages (their ``__init__`` runs). The rules (README
"Layout", the design notes' Layout table):

- the live path — ``physgen_ros.nodes``, ``physgen_ros.inference`` and everything they import,
  transitively — imports nothing of the offline world (``data``, ``train``, ``eval``,
  ``bench``);
- no import cycle between subpackages (a top-level module such as ``resources`` counts as one);
- each live-side subpackage imports only the layers below it (:data:`MAY_IMPORT`);
- no import cycle between modules either (:func:`module_cycles`), and no module longer than
  :data:`MAX_LINES` lines;
- every import of the package names a module that exists (a stale path would otherwise be
  served by another checkout's editable install, or fail only when a lazy import runs).

``python test/test_layering.py [ROOT]`` prints the live path's offline reach and the cycles of
the tree at ROOT (default: this checkout).
"""

from __future__ import annotations

import ast
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("physgen_ros", "msg_adapters")
LIVE_ROOTS = ("physgen_ros.nodes", "physgen_ros.inference")
OFFLINE = ("physgen_ros.data", "physgen_ros.train", "physgen_ros.eval", "physgen_ros.bench")

_P = "physgen_ros."
_FOUNDATION = {_P + "resources"}  # a leaf every layer may use
_LIVE = {_P + u for u in ("geometry", "hand", "touch", "models", "inference")} | {"msg_adapters"}
#: unit → the units it may import (the layers below it). The offline units and the CLI are not
#: listed: they may import any layer (the cycle rule keeps them apart from each other).
MAY_IMPORT: dict[str, set[str]] = {
    _P + "resources": set(),
    _P + "models": set(),
    _P + "geometry": {*_FOUNDATION},
    _P + "hand": {_P + "geometry", *_FOUNDATION},
    _P + "touch": {_P + "geometry", _P + "hand", *_FOUNDATION},
    "msg_adapters": {_P + "geometry", _P + "touch"},
    _P + "inference": _LIVE - {_P + "inference"} | _FOUNDATION,
    _P + "nodes": _LIVE | _FOUNDATION,
    _P + "replay": _LIVE | _FOUNDATION | {_P + "eval"},  # eval: metrics against ground truth
}
FREE = {*OFFLINE, _P + "cli"}
#: a module longer than this does more than one thing: split it by responsibility
MAX_LINES = 400


def module_files(root: Path = ROOT) -> dict[str, Path]:
    """Dotted module name → source file, for every module of the checked packages."""
    files = {}
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            files[".".join(parts)] = path
    return files


def _import_nodes(name: str, files: Mapping[str, Path]) -> Iterable[tuple[str, list[str], int]]:
    """``(module, imported names, line)`` of every import in ``name`` (relative ones resolved);
    ``import a.b`` gives ``("a.b", [], line)``."""
    tree = ast.parse(files[name].read_text(), filename=str(files[name]))
    base = name if files[name].name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, [], node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = base.split(".")
                anchor = parts[: len(parts) - (node.level - 1)]
                module = ".".join(anchor + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            yield module, [alias.name for alias in node.names], node.lineno


def imports_of(name: str, files: Mapping[str, Path]) -> set[str]:
    """The checked modules that module ``name`` imports anywhere in its body.

    ``from a.b import c`` names ``a.b.c`` when that is a module, and ``a.b``; every parent
    package of an imported module counts too.
    """
    found = set()
    for module, names, _ in _import_nodes(name, files):
        for target in (module, *(f"{module}.{n}" for n in names)):
            parts = target.split(".")
            prefixes = (".".join(parts[:i]) for i in range(1, len(parts) + 1))
            found.update(p for p in prefixes if p in files)
    found.discard(name)
    return found


def module_imports_of(name: str, files: Mapping[str, Path]) -> set[str]:
    """The checked modules that ``name`` names in its imports, without the parent packages
    :func:`imports_of` adds: ``from a.b import c`` is an edge to ``a.b.c`` when that is a
    module, else to ``a.b``. The module-level cycle check uses this: a package's
    ``__init__`` that re-exports its submodules would otherwise close a loop with each of
    them that no import in the source makes."""
    found = set()
    for module, names, _ in _import_nodes(name, files):
        subs = [f"{module}.{n}" for n in names if f"{module}.{n}" in files]
        if subs:
            found.update(subs)
        if module in files and (not names or len(subs) < len(names)):
            found.add(module)
    found.discard(name)
    return found


def module_cycles(files: Mapping[str, Path] | None = None) -> list[list[str]]:
    """The groups of modules that import each other, directly or around a loop (lazy imports
    count: a cycle broken only by importing inside a function is still a knot)."""
    files = module_files() if files is None else files
    return cycles((a, b) for a in files for b in module_imports_of(a, files))


def long_modules(files: Mapping[str, Path] | None = None, limit: int = MAX_LINES) -> list[str]:
    """``file: lines`` of every checked module longer than ``limit`` lines."""
    files = module_files() if files is None else files
    counts = {name: len(path.read_text().splitlines()) for name, path in files.items()}
    return [f"{files[n]}: {c} lines" for n, c in sorted(counts.items()) if c > limit]


def unresolved_imports(files: Mapping[str, Path]) -> list[str]:
    """``file:line: module`` for every import of a checked package's module that does not exist."""
    bad = []
    for name in files:
        for module, _, line in _import_nodes(name, files):
            if module.split(".")[0] in PACKAGES and module not in files:
                bad.append(f"{files[name]}:{line}: {module}")
    return bad


def import_graph(files: Mapping[str, Path] | None = None) -> dict[str, set[str]]:
    """Module → the checked modules it imports."""
    files = module_files() if files is None else files
    return {name: imports_of(name, files) for name in files}


def _under(name: str, prefixes: Iterable[str]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def live_closure(graph: Mapping[str, set[str]]) -> set[str]:
    """The live path: the live roots and everything they import, transitively."""
    todo = [m for m in graph if _under(m, LIVE_ROOTS)]
    seen = set(todo)
    while todo:
        for dep in graph[todo.pop()]:
            if dep not in seen:
                seen.add(dep)
                todo.append(dep)
    return seen


def offline_reach(graph: Mapping[str, set[str]]) -> dict[str, list[str]]:
    """Offline module on the live path → the modules of the live path that import it."""
    live = live_closure(graph)
    return {
        module: sorted(m for m in live if module in graph[m])
        for module in sorted(live)
        if _under(module, OFFLINE)
    }


def unit_of(module: str) -> str | None:
    """The subpackage (or top-level module) a module belongs to; None for the package root."""
    parts = module.split(".")
    if parts[0] != "physgen_ros":
        return parts[0]  # msg_adapters is one unit
    return None if len(parts) == 1 else ".".join(parts[:2])


def unit_edges(graph: Mapping[str, set[str]]) -> dict[tuple[str, str], list[str]]:
    """(unit, unit it imports) → the module imports that make the edge, ``a -> b``."""
    edges: dict[tuple[str, str], list[str]] = {}
    for module in sorted(graph):
        src = unit_of(module)
        for dep in sorted(graph[module]):
            dst = unit_of(dep)
            if src is not None and dst is not None and dst != src:
                edges.setdefault((src, dst), []).append(f"{module} -> {dep}")
    return edges


def cycles(edges: Iterable[tuple[str, str]]) -> list[list[str]]:
    """The strongly connected groups of more than one unit (Tarjan)."""
    succ: dict[str, set[str]] = {}
    for a, b in edges:
        succ.setdefault(a, set()).add(b)
        succ.setdefault(b, set())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    groups: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(succ[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while not group or group[-1] != v:
                group.append(stack.pop())
            if len(group) > 1:
                groups.append(sorted(group))

    for v in sorted(succ):
        if v not in index:
            visit(v)
    return groups


def describe_cycles(edges: Mapping[tuple[str, str], list[str]]) -> list[str]:
    """Lines naming each cycle and, per edge inside it, up to three of its imports."""
    lines = []
    for group in cycles(edges):
        lines.append("  " + " <-> ".join(group))
        for (a, b), imports in sorted(edges.items()):
            if a in group and b in group:
                more = f" (+{len(imports) - 3} more)" if len(imports) > 3 else ""
                lines.append(f"    {a} -> {b}: {'; '.join(imports[:3])}{more}")
    return lines


def forbidden_edges(edges: Mapping[tuple[str, str], list[str]]) -> list[str]:
    """Imports of a layer :data:`MAY_IMPORT` does not allow (and units it does not know)."""
    bad = []
    for (a, b), imports in sorted(edges.items()):
        if a in FREE:
            continue
        if a not in MAY_IMPORT:
            bad.append(f"{a} is in no layer: add it to MAY_IMPORT (or FREE)")
        elif b not in MAY_IMPORT[a]:
            bad.append(f"{a} may not import {b}: {'; '.join(imports[:3])}")
    return sorted(set(bad))


# ------------------------------------------------------------------------------------ tests


def test_the_checker_sees_lazy_and_relative_imports(tmp_path: Path) -> None:
    pkg = tmp_path / "physgen_ros"
    for folder in ("nodes", "eval"):
        (pkg / folder).mkdir(parents=True)
        (pkg / folder / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "eval" / "metrics.py").write_text("from ..nodes import node\n")
    (pkg / "nodes" / "node.py").write_text("def f():\n    from physgen_ros.eval import metrics\n")
    (pkg / "nodes" / "stale.py").write_text("def g():\n    from physgen_ros.grid import X\n")
    (tmp_path / "msg_adapters").mkdir()
    (tmp_path / "msg_adapters" / "__init__.py").write_text("")
    files = module_files(tmp_path)
    assert unresolved_imports(files) == [f"{pkg / 'nodes' / 'stale.py'}:2: physgen_ros.grid"]
    graph = import_graph(files)
    assert "physgen_ros.eval.metrics" in graph["physgen_ros.nodes.node"]
    assert "physgen_ros.nodes.node" in graph["physgen_ros.eval.metrics"]
    assert list(offline_reach(graph)) == ["physgen_ros.eval", "physgen_ros.eval.metrics"]
    assert cycles(unit_edges(graph)) == [["physgen_ros.eval", "physgen_ros.nodes"]]
    assert "physgen_ros.nodes may not import physgen_ros.eval" in forbidden_edges(
        unit_edges(graph)
    )[0]


def test_live_path_imports_nothing_offline() -> None:
    reach = offline_reach(import_graph())
    assert not reach, "the live path reaches the offline world:\n" + "\n".join(
        f"  {module}  <- {', '.join(users)}" for module, users in reach.items()
    )


def test_no_import_cycles_between_subpackages() -> None:
    lines = describe_cycles(unit_edges(import_graph()))
    assert not lines, "import cycles between subpackages:\n" + "\n".join(lines)


def test_each_layer_imports_only_the_layers_below() -> None:
    bad = forbidden_edges(unit_edges(import_graph()))
    assert not bad, "\n".join(bad)


def test_the_module_checks_see_cycles_and_length(tmp_path: Path) -> None:
    pkg = tmp_path / "physgen_ros" / "train"
    pkg.mkdir(parents=True)
    (tmp_path / "msg_adapters").mkdir()
    for init in (tmp_path / "physgen_ros", pkg, tmp_path / "msg_adapters"):
        (init / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("from . import a, b, c\n")  # re-exports: not a cycle
    (pkg / "a.py").write_text("from physgen_ros.train import b\n")
    (pkg / "b.py").write_text("def f():\n    from .c import g\n")  # lazy still counts
    (pkg / "c.py").write_text("import physgen_ros.train.a\n" + "x = 1\n" * 5)
    files = module_files(tmp_path)
    assert module_cycles(files) == [["physgen_ros.train.a", "physgen_ros.train.b",
                                     "physgen_ros.train.c"]]
    assert long_modules(files, limit=5) == [f"{pkg / 'c.py'}: 6 lines"]
    (pkg / "c.py").write_text("x = 1\n")
    assert module_cycles(files) == []


def test_no_import_cycles_between_modules() -> None:
    groups = module_cycles()
    assert not groups, "modules that import each other:\n" + "\n".join(
        "  " + " <-> ".join(g) for g in groups
    )


def test_no_module_is_longer_than_the_limit() -> None:
    long = long_modules()
    assert not long, f"modules over {MAX_LINES} lines (split them by responsibility):\n" + (
        "\n".join("  " + line for line in long)
    )


def test_every_import_names_an_existing_module() -> None:
    bad = unresolved_imports(module_files())
    assert not bad, "imports of modules that do not exist:\n" + "\n".join(bad)


if __name__ == "__main__":
    root = Path(sys.argv[1]).resolve() if len(sys.argv) > 1 else ROOT
    graph = import_graph(module_files(root))
    reach = offline_reach(graph)
    print(f"{root}: live path {len(live_closure(graph))} modules, {len(reach)} of them offline")
    for module, users in reach.items():
        print(f"  {module}  <- {', '.join(users)}")
    lines = describe_cycles(unit_edges(graph))
    print(f"cycles between subpackages: {len(cycles(unit_edges(graph)))}")
    print("\n".join(lines))
