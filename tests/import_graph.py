"""The import graph of a package, read from the source (no module is imported), and its cycles.

Used by ``tests/test_architecture.py``; any package of the repository can be checked the same
way (``import_graph(SRC / "cuspidal")``).

What counts as an import: every ``import a.b`` and ``from a import b`` statement anywhere in a
module, at its top level or inside a function, a class or a ``try``/``if`` block -- a lazy
import that dodges a cycle at import time is still a dependency -- except those under
``if TYPE_CHECKING:`` (annotations only; its ``else:`` branch does run). ``from p import n``
depends on the module ``p.n`` when ``n`` is a module of the package, else on ``p`` itself.
The parent packages Python runs before a module (``omniform.io.__init__`` before
``omniform.io.replay``) are not counted: they are one node with the module in the package-level
graph. Imports through ``importlib.import_module`` with a computed name are not seen.
"""

from __future__ import annotations

import ast
from collections import defaultdict, deque
from dataclasses import dataclass
from pathlib import Path

__all__ = ["Import", "package_modules", "module_imports", "import_graph", "package_node",
           "cycles", "describe_cycles"]


@dataclass(frozen=True)
class Import:
    """One import statement's dependency of ``source`` on ``target`` (dotted module names)."""

    source: str
    target: str
    path: Path
    line: int
    top_level: bool  # run when ``source`` is imported (not inside a function)

    def where(self) -> str:
        return f"{self.source}:{self.line} imports {self.target}"


def package_modules(root: Path) -> dict[str, Path]:
    """Every module of the package in directory ``root`` by dotted name (``root.name`` is the
    package; ``__init__.py`` is the package's own module)."""
    root = Path(root)
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _within(name: str, modules: dict[str, Path]) -> str | None:
    """The deepest module of ``modules`` that ``name`` lies in (``a.b.f`` -> ``a.b``), or None."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def module_imports(module: str, path: Path, modules: dict[str, Path]) -> list[Import]:
    """The imports of ``module`` (source file ``path``) of modules in ``modules``."""
    is_package = Path(path).name == "__init__.py"
    tree = ast.parse(Path(path).read_text(encoding="utf-8"), filename=str(path))
    out: list[Import] = []

    def add(name: str | None, line: int, top: bool) -> None:
        target = _within(name or "", modules)
        if target is not None and target != module:
            out.append(Import(module, target, Path(path), line, top))

    def visit(block: list, top: bool) -> None:
        # only statements hold import statements: walk the blocks of statements, not expressions
        for node in block:
            if isinstance(node, ast.Import):
                for alias in node.names:
                    add(alias.name, node.lineno, top)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = module.split(".")
                    if not is_package:
                        base = base[:-1]
                    base = base[: len(base) - (node.level - 1)]
                    origin = ".".join(base + ([node.module] if node.module else []))
                else:
                    origin = node.module or ""
                for alias in node.names:
                    sub = f"{origin}.{alias.name}"
                    add(sub if sub in modules else origin, node.lineno, top)
            elif isinstance(node, ast.If) and _is_type_checking(node.test):
                visit(node.orelse, top)  # the annotations-only branch makes no dependency
            elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                visit(node.body, False)
            else:  # a class body runs at import; so do if/for/while/with/try/match blocks
                for name in ("body", "orelse", "finalbody"):
                    visit(getattr(node, name, None) or [], top)
                for part in getattr(node, "handlers", None) or []:
                    visit(part.body, top)
                for part in getattr(node, "cases", None) or []:
                    visit(part.body, top)

    visit(tree.body, True)
    return out


def import_graph(root: Path) -> list[Import]:
    """Every import among the modules of the package in directory ``root``."""
    modules = package_modules(root)
    return [imp for name, path in modules.items() for imp in module_imports(name, path, modules)]


def package_node(module: str) -> str:
    """The node of ``module`` in the package-level graph: its subpackage or top-level module
    (``omniform.io.cli`` -> ``omniform.io``, ``omniform.compiled`` -> itself); the package's
    own ``__init__`` is the package's name."""
    return ".".join(module.split(".")[:2])


def _strongly_connected(edges: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components (iterative), each sorted."""
    nodes = sorted(set(edges) | {b for bs in edges.values() for b in bs})
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = 0
    for start in nodes:
        if start in index:
            continue
        work = [(start, iter(sorted(edges.get(start, ()))))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            v, children = work[-1]
            for w in children:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(edges.get(w, ())))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    found.append(sorted(comp))
    return found


def _shortest_cycle(start: str, edges: dict[str, set[str]], within: set[str]) -> list[str]:
    """A shortest path ``start -> ... -> start`` inside ``within`` (breadth first)."""
    came: dict[str, str] = {}
    queue = deque([start])
    while queue:
        v = queue.popleft()
        for w in sorted(edges.get(v, ())):
            if w not in within:
                continue
            if w == start:
                path = [v]
                while path[-1] != start:
                    path.append(came[path[-1]])
                return path[::-1] + [start]
            if w not in came:
                came[w] = v
                queue.append(w)
    raise AssertionError(f"{start} is on no cycle")  # pragma: no cover - start is in an SCC


def cycles(imports, node=lambda m: m) -> list[tuple[list[str], list[str], list[Import]]]:
    """The cycles of the graph whose nodes are ``node(module)``: one per strongly connected
    component of more than one node, as ``(component, cycle, imports)``: its nodes, a shortest
    cycle through its first node and one import statement for each edge of that cycle (the
    first in file order)."""
    edges: dict[str, set[str]] = defaultdict(set)
    witness: dict[tuple[str, str], Import] = {}
    for imp in sorted(imports, key=lambda i: (str(i.path), i.line)):
        a, b = node(imp.source), node(imp.target)
        if a != b:
            edges[a].add(b)
            witness.setdefault((a, b), imp)
    out = []
    for comp in _strongly_connected(edges):
        if len(comp) > 1:
            path = _shortest_cycle(comp[0], edges, set(comp))
            out.append((comp, path, [witness[a, b] for a, b in zip(path, path[1:])]))
    return out


def describe_cycles(found) -> str:
    """One paragraph per cycle: the cycle, the import that makes each of its edges, and the
    other nodes of its component (each on a cycle of its own through the same nodes)."""
    text = []
    for comp, path, why in found:
        rest = [n for n in comp if n not in path]
        text.append(" -> ".join(path) + "\n" + "".join(f"    {imp.where()}\n" for imp in why)
                    + (f"    (its component also holds {', '.join(rest)})\n" if rest else ""))
    return "\n".join(text)
