"""The import graph of the ``sbgrasp`` package, at module and at sub-package level.

Every ``import`` / ``from ... import`` in every ``.py`` file under ``sbgrasp/`` is read
with :mod:`ast`, at any depth (module level, inside functions and classes, under
``if TYPE_CHECKING:``). Relative imports are resolved against the importing module's
package; ``from pkg import name`` is an edge to ``pkg.name`` when that is a module, else
to ``pkg``. Dynamic imports count too: a string constant that names a module of the
package (``"sbgrasp.trials.commands"``, an entry point ``"sbgrasp.envs.grasp_env:Env"``,
the argument of ``importlib.import_module``) is an edge to that module.

The root package is special: its ``__init__`` runs before any module of the package,
whoever imports what, so ``from sbgrasp import __version__`` depends on where the root
binds that name (``sbgrasp._version``), not on everything the root imports; a bare
``import sbgrasp`` is an edge to the root itself.

Sub-package of a module: its second dotted component (``sbgrasp.sim.camera`` -> ``sim``,
``sbgrasp.cli`` -> ``cli``); the package's own ``__init__`` is ``sbgrasp``.

Run it to list the cycles (and where each edge of a cycle is imported)::

    python scripts/import_graph.py            # cycles, modules and sub-packages
    python scripts/import_graph.py --edges    # also every sub-package edge

``tests/test_layering.py`` uses the same functions.
"""

from __future__ import annotations

import argparse
import ast
import sys
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ROOT_PACKAGE = "sbgrasp"


@dataclass(frozen=True)
class ImportSite:
    """One import statement: ``source`` imports ``target`` at ``path:line``."""

    source: str
    target: str
    path: str
    line: int
    in_function: bool


def module_names(package_dir: Path) -> dict[str, Path]:
    """Dotted module name -> file, for every ``.py`` under ``package_dir``."""
    out = {}
    base = package_dir.parent
    for path in sorted(package_dir.rglob("*.py")):
        if "__pycache__" in path.parts:
            continue
        parts = list(path.relative_to(base).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _resolve(name: str, modules: dict[str, Path]) -> str | None:
    """The longest prefix of ``name`` that is a known module (None when outside the package)."""
    parts = name.split(".")
    while parts:
        cand = ".".join(parts)
        if cand in modules:
            return cand
        parts.pop()
    return None


def _root_reexports(modules: dict[str, Path]) -> dict[str, str]:
    """Names the root ``__init__`` binds with ``from sbgrasp.x import name`` -> ``sbgrasp.x``."""
    out: dict[str, str] = {}
    root = modules.get(ROOT_PACKAGE)
    if root is None:
        return out
    for node in ast.parse(root.read_text(encoding="utf-8")).body:
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            target = _resolve(node.module, modules)
            if target is not None and target != ROOT_PACKAGE:
                for alias in node.names:
                    out[alias.asname or alias.name] = target
    return out


def _string_target(value: str, modules: dict[str, Path]) -> str | None:
    """The module a string constant names exactly (``"pkg.mod"`` or ``"pkg.mod:attr"``), if any."""
    name = value.split(":", 1)[0] if value.count(":") == 1 else value
    return name if name in modules and name.startswith(ROOT_PACKAGE + ".") else None


def _imports_of(module: str, path: Path, modules: dict[str, Path],
                reexports: dict[str, str]) -> list[ImportSite]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    is_pkg = path.name == "__init__.py"
    package = module if is_pkg else module.rpartition(".")[0]
    rel = str(path.relative_to(REPO)) if path.is_relative_to(REPO) else str(path)
    sites: list[ImportSite] = []

    def add(target: str | None, node: ast.AST, in_function: bool) -> None:
        if target is not None and target != module:
            site = ImportSite(module, target, rel, node.lineno, in_function)
            if not sites or sites[-1] != site:  # ``from x import a, b``: one site
                sites.append(site)

    def visit(node: ast.AST, in_function: bool) -> None:
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(_resolve(alias.name, modules), node, in_function)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = package.split(".")
                if node.level > 1:
                    anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            for alias in node.names:
                full = f"{base}.{alias.name}"
                if full in modules:
                    add(full, node, in_function)
                elif base == ROOT_PACKAGE and alias.name in reexports:
                    add(reexports[alias.name], node, in_function)
                else:
                    add(_resolve(base, modules), node, in_function)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            add(_string_target(node.value, modules), node, in_function)
        inner = in_function or isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
        for child in ast.iter_child_nodes(node):
            visit(child, inner)

    visit(tree, False)
    return sites


def import_sites(package_dir: Path | None = None) -> list[ImportSite]:
    """Every import of a module of the package by a module of the package."""
    package_dir = package_dir or REPO / ROOT_PACKAGE
    modules = module_names(package_dir)
    reexports = _root_reexports(modules)
    return [s for m, p in modules.items() for s in _imports_of(m, p, modules, reexports)]


def subpackage(module: str) -> str:
    """``sbgrasp.sim.camera`` -> ``sim``; ``sbgrasp.cli`` -> ``cli``; ``sbgrasp`` -> ``sbgrasp``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def graph(sites: list[ImportSite], level: str = "module") -> dict[str, dict[str, list[ImportSite]]]:
    """source -> target -> the import sites of that edge, at ``module`` or ``package`` level."""
    key = (lambda m: m) if level == "module" else subpackage
    out: dict[str, dict[str, list[ImportSite]]] = defaultdict(lambda: defaultdict(list))
    for s in sites:
        a, b = key(s.source), key(s.target)
        if a != b:
            out[a][b].append(s)
    return out


def strongly_connected(g: dict[str, dict[str, list]]) -> list[list[str]]:
    """The strongly connected components with more than one node (Tarjan), sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    comps: list[list[str]] = []
    nodes = sorted(set(g) | {t for targets in g.values() for t in targets})
    counter = [0]

    def strong(v: str) -> None:  # recursion depth is bounded by the module count (~100)
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(g.get(v, {})):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(sorted(comp))

    for v in nodes:
        if v not in index:
            strong(v)
    return sorted(comps)


def shortest_cycle(g: dict[str, dict[str, list]], component: list[str]) -> list[str]:
    """A shortest cycle through the first node of ``component`` (a -> ... -> a)."""
    start, members = component[0], set(component)
    prev: dict[str, str] = {}
    frontier = [start]
    seen = {start}
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(g.get(v, {})):
                if w not in members:
                    continue
                if w == start:
                    path = [v]
                    while path[-1] != start:
                        path.append(prev[path[-1]])
                    return [start] + path[::-1][1:] + [start] if len(path) > 1 else [start, v, start]
                if w not in seen:
                    seen.add(w)
                    prev[w] = v
                    nxt.append(w)
        frontier = nxt
    return component + [component[0]]


def describe_cycle(g: dict[str, dict[str, list[ImportSite]]], cycle: list[str]) -> str:
    """``a -> b -> a`` and, per edge, the first place it is imported."""
    lines = [" -> ".join(cycle)]
    for a, b in zip(cycle, cycle[1:]):
        s = g[a][b][0]
        where = "in a function" if s.in_function else "module level"
        more = f" (+{len(g[a][b]) - 1} more)" if len(g[a][b]) > 1 else ""
        lines.append(f"    {a} -> {b}: {s.path}:{s.line} {s.source} imports {s.target} ({where}){more}")
    return "\n".join(lines)


def cycle_report(sites: list[ImportSite], level: str) -> list[str]:
    """One description per cyclic component of the ``level`` graph (empty when acyclic)."""
    g = graph(sites, level)
    return [describe_cycle(g, shortest_cycle(g, comp)) + ("\n    component: " + ", ".join(comp)
                                                          if len(comp) > 2 else "")
            for comp in strongly_connected(g)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--edges", action="store_true", help="print every sub-package edge too")
    args = ap.parse_args(argv)
    sites = import_sites()
    print(f"{len(sites)} imports of sbgrasp modules, "
          f"{sum(s.in_function for s in sites)} of them inside functions")
    if args.edges:
        pg = graph(sites, "package")
        for a in sorted(pg):
            print(f"{a:12s} -> {', '.join(sorted(pg[a]))}")
    found = 0
    for level in ("package", "module"):
        cycles = cycle_report(sites, level)
        found += len(cycles)
        print(f"\n{level} cycles: {len(cycles)}")
        for c in cycles:
            print(c)
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
