"""omniform's import structure: no cycle between its packages, none among the modules of one
package, and no domain module that imports the command line (``omniform.cli``); and the map of
the tests (tests/README.md) lists every test file.

The graph is read from the source (``tests/import_graph.py``): every import statement counts,
also one inside a function (a lazy import that dodges a cycle at import time is still a cycle),
except under ``if TYPE_CHECKING:``. A node of the package-level graph is a subpackage
(``omniform.io``) or a top-level module (``omniform.compiled``, ``omniform.geometry``).
"""

from __future__ import annotations

import textwrap
from functools import lru_cache
from pathlib import Path

from import_graph import cycles, describe_cycles, import_graph, package_node

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = SRC / "omniform"


@lru_cache(maxsize=1)
def omniform_imports():
    return tuple(import_graph(PACKAGE))


def domain_imports_of_cli(imports, package: str):
    """Imports of ``package.cli`` (or anything in it) by modules outside it."""
    cli = f"{package}.cli"
    inside = lambda m: m == cli or m.startswith(cli + ".")  # noqa: E731
    return [i for i in imports if inside(i.target) and not inside(i.source)]


def test_no_import_cycle_between_packages():
    found = cycles(omniform_imports(), package_node)
    assert not found, "import cycles between omniform's packages:\n" + describe_cycles(found)


def test_no_import_cycle_among_the_modules_of_a_package():
    """Within one package (top-level and lazy imports alike), and through top-level imports
    anywhere in omniform."""
    imports = omniform_imports()
    within = [i for i in imports if package_node(i.source) == package_node(i.target)]
    found = cycles(within)
    assert not found, "import cycles among the modules of a package:\n" + describe_cycles(found)
    found = cycles([i for i in imports if i.top_level])
    assert not found, "import cycles through top-level imports:\n" + describe_cycles(found)


def test_no_domain_module_imports_the_command_line():
    imports = omniform_imports()
    bad = domain_imports_of_cli(imports, "omniform")
    assert not bad, "domain modules importing omniform.cli:\n" + "\n".join(f"    {i.where()}" for i in bad)
    # and the commands are where a reader looks for them
    assert not [p for p in PACKAGE.rglob("cli.py")], "a command module outside omniform/cli/"
    commands = {i.source for i in imports if i.target == "omniform.cli.common"}
    assert {"omniform.cli.simulate", "omniform.cli.campaign", "omniform.cli.io",
            "omniform.cli.observability", "omniform.cli.compare", "omniform.cli.scenarios",
            "omniform.cli.animate"} <= commands


def _write(root: Path, files: dict[str, str]) -> None:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text))


def test_graph_builder_finds_the_cycles_of_a_synthetic_package(tmp_path):
    """The checks above can fail: a package with a lazy cycle between two subpackages, a
    top-level cycle between two modules of one subpackage, an import under TYPE_CHECKING (not
    a cycle), and a domain module importing the CLI."""
    _write(tmp_path, {
        "pkg/__init__.py": "",
        "pkg/low/__init__.py": "from .a import f\n",
        "pkg/low/a.py": """
            from typing import TYPE_CHECKING

            from . import b

            if TYPE_CHECKING:
                from ..typed import T


            def f():
                from ..high.user import g  # lazy: still a cycle

                return g
            """,
        "pkg/low/b.py": "from .a import f\n",
        "pkg/high/__init__.py": "",
        "pkg/high/user.py": """
            from ..low import a


            def g():
                from pkg.cli.common import fail

                return a, fail
            """,
        "pkg/typed.py": "from .low.a import f\n",
        "pkg/cli/__init__.py": "from .common import fail\n",
        "pkg/cli/common.py": "def fail():\n    pass\n",
    })
    imports = import_graph(tmp_path / "pkg")
    between = cycles(imports, package_node)
    assert [(comp, path) for comp, path, _ in between] == [
        (["pkg.high", "pkg.low"], ["pkg.high", "pkg.low", "pkg.high"])]
    text = describe_cycles(between)
    assert "pkg.high.user:2 imports pkg.low.a" in text
    assert "pkg.low.a:11 imports pkg.high.user" in text
    assert "pkg.typed" not in text  # the TYPE_CHECKING import makes no edge pkg.low -> pkg.typed
    within = cycles([i for i in imports if package_node(i.source) == package_node(i.target)])
    assert [path for _, path, _ in within] == [["pkg.low.a", "pkg.low.b", "pkg.low.a"]]
    top = cycles([i for i in imports if i.top_level])
    assert [path for _, path, _ in top] == [["pkg.low.a", "pkg.low.b", "pkg.low.a"]]
    bad = domain_imports_of_cli(imports, "pkg")
    assert [(i.source, i.target, i.line, i.top_level) for i in bad] == [
        ("pkg.high.user", "pkg.cli.common", 6, False)]


def test_every_test_file_says_what_it_covers_in_the_readme():
    """tests/README.md has one row per test file, and no row for a file that is gone."""
    import re

    here = Path(__file__).resolve().parent
    rows = set(re.findall(r"^\| `([\w.]+\.py)` \|", (here / "README.md").read_text(), re.M))
    files = {p.name for p in here.glob("*.py")}
    assert files - rows == set(), "test files without a row in tests/README.md"
    assert rows - files == set(), "rows of tests/README.md naming no file"
