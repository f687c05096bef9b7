"""cuspidal's layout: no import cycle between its modules, no dependency between cuspidal and
omniform beyond the declared shared modules, and designs that stay plain values (derived data in
:mod:`cuspidal.cache` under one content key, nothing written onto a design)."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import numpy as np
import pytest

import cuspidal
from cuspidal import cache
from cuspidal.design import Design, load_design

SRC = Path(cuspidal.__file__).resolve().parent.parent

#: What cuspidal may import from omniform: the file-safety layer (bounded, regular-file reads, YAML
#: without aliases, output directories) and the restricted expression grammar of dimensions. Both
#: are generic; moving them to a package below both would remove this last link.
SHARED_FROM_OMNIFORM = {"omniform.files", "omniform.scenarios.expr"}


# --------------------------------------------------------------------------------------------
# the import graph, from the source (every import, in functions too; not the ones under
# ``if TYPE_CHECKING:``, which never run)

def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or \
        (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(tree: ast.AST, module: str, is_package: bool):
    """``(module, names, line)`` for each import of ``module`` (a dotted name): ``names`` are
    those of ``from module import names`` (empty for ``import module``)."""
    out = []

    def visit(node):
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            out.extend((a.name, (), node.lineno) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = module.split(".")
                base = parts if is_package else parts[:-1]
                base = base[: len(base) - (node.level - 1)]
                prefix = ".".join(base + ([node.module] if node.module else []))
            else:
                prefix = node.module
            out.append((prefix, tuple(a.name for a in node.names), node.lineno))
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return out


def _modules(root: Path, package: str) -> dict:
    """``{dotted name: (path, is_package)}`` of the package's modules."""
    files = {}
    for path in sorted((root / package).rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        files[".".join(parts[:-1] if is_package else parts)] = (path, is_package)
    return files


def _targets(target: str, names: tuple, files: dict) -> list:
    """The modules an import needs: ``from p import m`` needs the module ``p.m`` when there is
    one (and only then not ``p`` itself, whose ``__init__`` runs first anyway), else ``p``."""
    out = [f"{target}.{n}" for n in names if f"{target}.{n}" in files]
    if len(out) < len(names) or not names:
        while target and target not in files:
            target = target.rpartition(".")[0]
        if target:
            out.append(target)
    return out


def import_graph(root: Path, package: str) -> dict:
    """``{module: {module of the package it imports: line}}`` for the package ``root / package``."""
    files = _modules(root, package)
    graph = {}
    for name, (path, is_package) in files.items():
        edges = {}
        for target, names, line in _imports(ast.parse(path.read_text(encoding="utf-8"), str(path)), name,
                                            is_package):
            for t in _targets(target, names, files):
                if t != name:
                    edges.setdefault(t, line)
        graph[name] = edges
    return graph


def external_imports(root: Path, package: str, other: str) -> dict:
    """``{module of package: {module of other it imports}}``."""
    out = {}
    for name, (path, is_package) in _modules(root, package).items():
        hits = {t for t, _, _ in _imports(ast.parse(path.read_text(encoding="utf-8")), name, is_package)
                if t == other or t.startswith(other + ".")}
        if hits:
            out[name] = hits
    return out


def find_cycle(graph: dict):
    """One cycle of the graph as a list of modules ``[a, b, ..., a]``, or ``None``."""
    state, stack = {}, []

    def dfs(v):
        state[v] = "open"
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            if state.get(w) == "open":
                return stack[stack.index(w):] + [w]
            if w not in state:
                found = dfs(w)
                if found:
                    return found
        stack.pop()
        state[v] = "done"
        return None

    for v in sorted(graph):
        if v not in state:
            found = dfs(v)
            if found:
                return found
    return None


def _describe(graph: dict, cycle: list) -> str:
    return " -> ".join(f"{a} (line {graph[a][b]})" for a, b in zip(cycle, cycle[1:])) + f" -> {cycle[-1]}"


def test_cuspidal_has_no_import_cycle():
    graph = import_graph(SRC, "cuspidal")
    assert {"cuspidal.section", "cuspidal.torus", "cuspidal.elimination", "cuspidal.cache"} <= set(graph)
    assert "cuspidal.torus" in graph["cuspidal.section"]  # the graph sees the package's imports at all
    cycle = find_cycle(graph)
    assert cycle is None, f"import cycle in cuspidal: {_describe(graph, cycle)}"


def test_the_graph_builder_finds_a_cycle_in_a_small_package(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("from .a import f\n")
    (pkg / "a.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from . import c\n"
                              "def f():\n    from .b import g\n    return g()\n")
    (pkg / "b.py").write_text("import os\nimport pkg.sub.d\n")
    (pkg / "c.py").write_text("from .a import f\nfrom pkg import f as g\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "d.py").write_text("from .. import a\n")
    graph = import_graph(tmp_path, "pkg")
    assert graph["pkg"] == {"pkg.a": 1}
    assert graph["pkg.a"] == {"pkg.b": 5}  # the import in a function counts, the TYPE_CHECKING one does not
    assert graph["pkg.b"] == {"pkg.sub.d": 2} and graph["pkg.sub.d"] == {"pkg.a": 1}
    assert find_cycle(graph) == ["pkg.a", "pkg.b", "pkg.sub.d", "pkg.a"]
    assert "pkg.a (line 5) -> pkg.b (line 2) -> pkg.sub.d (line 1) -> pkg.a" == _describe(graph, find_cycle(graph))
    (pkg / "sub" / "d.py").write_text("import os\n")
    graph = import_graph(tmp_path, "pkg")
    assert find_cycle(graph) is None  # c -> a only: no cycle, as a's import of c is for type checking
    assert graph["pkg.c"] == {"pkg.a": 1, "pkg": 2}  # `from pkg import f`: the package's __init__


def test_omniform_does_not_import_cuspidal():
    assert external_imports(SRC, "omniform", "cuspidal") == {}


def test_cuspidal_imports_only_the_shared_modules_of_omniform():
    used = set().union(*external_imports(SRC, "cuspidal", "omniform").values())
    assert used <= SHARED_FROM_OMNIFORM, f"cuspidal imports {sorted(used - SHARED_FROM_OMNIFORM)} of omniform"


# --------------------------------------------------------------------------------------------
# designs are values; derived data are kept apart under the content key

FIELDS = {f.name for f in dataclasses.fields(Design)}


def _analyse(d: Design) -> None:
    """Everything cuspidal derives from a design: cusps (certified, and the grid), the DKP and its
    structure, four-mode points, the conditions as expressions, a transition around a cusp."""
    from cuspidal.analytic import dkp_structure, four_mode_points
    from cuspidal.dkp import dkp_polynomial, solve_dkp
    from cuspidal.section import search_cusps, section_conditions
    from cuspidal.transition import plan_transition

    found = search_cusps(d, 17.0)
    assert found.certified and len(found.cusps) > 0
    search_cusps(d, 17.0, method="grid", grid=121)
    solve_dkp(d, np.array([17.0, 15.0, 16.0]))
    dkp_polynomial(d).exprs
    dkp_structure(d)
    four_mode_points(d, 17.0)
    assert section_conditions(d).S is not None
    plan_transition(d, 17.0, 0, cusps=found.cusps)


def test_a_design_carries_nothing_but_its_fields_after_a_full_analysis():
    cache.clear_derived()
    d = load_design("ipc-3rpr")
    before = dict(vars(d))
    _analyse(d)
    assert set(vars(d)) == FIELDS, f"written onto the design: {sorted(set(vars(d)) - FIELDS)}"
    assert all(vars(d)[k] is v for k, v in before.items())
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.name = "other"


def test_no_module_writes_onto_a_design():
    """No ``object.__setattr__`` and no ``__dict__`` of another object anywhere in cuspidal (the
    mechanism the derived data used to be stored on the frozen design with)."""
    hits = []
    for path in sorted((SRC / "cuspidal").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Attribute) and node.attr in ("__setattr__", "__dict__"):
                hits.append(f"{path.name}:{node.lineno}: {ast.unparse(node)}")
    assert hits == []


def test_equal_designs_have_equal_keys_and_share_derived_data():
    from cuspidal.torus import section_conditions

    a, b = load_design("ipc-3rpr"), load_design("ipc-3rpr")
    assert a is not b and a == b and hash(a) == hash(b)
    assert cache.design_key(a) == cache.design_key(b) == a.key
    assert section_conditions(a) is section_conditions(b)
    calls = []
    for d in (a, b, dataclasses.replace(a)):
        assert cache.derived(d, "test: shared", lambda x: calls.append(x) or len(calls)) == 1
    assert len(calls) == 1
    # the labels are not the design: one geometry under two names shares its derived data
    renamed = dataclasses.replace(a, name="renamed", description="the same manipulator", source="elsewhere.yaml")
    assert renamed.key == a.key and renamed != a
    assert section_conditions(renamed) is section_conditions(a)


def _changed(value):
    """A different value of the same kind."""
    if isinstance(value, np.ndarray):
        out = value.copy()
        out.flat[-1] += 0.5
        return out
    if isinstance(value, dict):  # the exact dimensions
        out = {k: [list(r) if isinstance(r, (list, tuple)) else r for r in v] for k, v in value.items()}
        out["b"][2][0] = out["b"][2][0] + 1
        return out
    if isinstance(value, bool) or value is None:
        return (1.0, 2.0, 3.0)
    if isinstance(value, (int, float)):
        return value + 0.25
    if isinstance(value, str):
        return value + "x"
    if isinstance(value, tuple) and all(isinstance(v, str) for v in value):
        return ("PRR",) + value[1:] if value[0] != "PRR" else ("RPR",) + value[1:]
    if isinstance(value, tuple):
        return tuple(v + 0.5 for v in value)
    raise AssertionError(f"no change written for {value!r}")


@pytest.mark.parametrize("name", sorted(FIELDS))
def test_a_changed_field_changes_the_key(name):
    d = load_design("rpr2prr-family")  # a family: every field is set
    changed = dataclasses.replace(d, **{name: _changed(getattr(d, name))})
    if name in cache.LABELS:
        assert changed.key == d.key and changed != d
        return
    assert changed.key != d.key and changed != d
    family = name not in cache.MEMBER_FIELDS  # the parameter's value and what it fixes: one family
    assert (cache.design_key(changed, "family") != cache.design_key(d, "family")) == family


def test_members_of_a_family_share_the_symbolic_derivations_only():
    from cuspidal.torus import section_conditions

    d = load_design("rpr2prr-family")
    lo, hi = d.param_range
    m1, m2 = d.with_parameter(lo + 0.25 * (hi - lo)), d.with_parameter(lo + 0.75 * (hi - lo))
    assert m1.key != m2.key and m1 != m2
    assert cache.design_key(m1, "family") == cache.design_key(m2, "family") == cache.design_key(d, "family")
    assert section_conditions(m1) is section_conditions(m2)  # written in the parameter
    assert cache.cache_key(m1) == cache.cache_key(m2)  # one disk entry for the family
    assert m1 == d.with_parameter(m1.param_value)


def test_the_derived_cache_is_bounded_and_least_recently_used(monkeypatch):
    monkeypatch.setattr(cache, "MAX_DERIVED", 3)
    monkeypatch.setattr(cache, "_DERIVED", type(cache._DERIVED)())
    d = load_design("ipc-3rpr")
    builds = []
    get = lambda what: cache.derived(d, what, lambda _: builds.append(what) or what)  # noqa: E731
    for w in ("a", "b", "c", "a", "d"):  # "b" is the least recently used when "d" comes
        get(w)
    assert builds == ["a", "b", "c", "d"] and len(cache._DERIVED) == 3
    get("b")
    get("a")
    assert builds == ["a", "b", "c", "d", "b"]
    cache.clear_derived("b")
    assert len(cache._DERIVED) == 2
    with pytest.raises(ValueError, match="scope"):
        cache.design_key(d, "everything")


def test_a_design_pickles_without_its_derived_data():
    import pickle

    d = load_design("ipc-3rpr")
    from cuspidal.torus import section_conditions

    section_conditions(d)
    back = pickle.loads(pickle.dumps(d))
    assert back == d and back.key == d.key and set(vars(back)) == FIELDS
