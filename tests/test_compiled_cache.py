"""The on-disk cache of compiled code notices edits across files, and the compile note says when
a call compiles (:mod:`omniform.jit`).

The cross-file test runs a minimal package (a copy of :mod:`omniform.jit`, a helper file and a
caller file) in fresh interpreters with their own ``NUMBA_CACHE_DIR``: numba alone keeps the
caller's stale machine code after the helper's file changes (checked too, so that the test can
fail), the locator recompiles it.
"""

from __future__ import annotations

import ast
import importlib
import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import omniform
from omniform import jit

ROOT = Path(omniform.__file__).resolve().parent

HELPER = """
import numba as nb

from . import jit as _jit  # noqa: F401


@nb.njit(cache=True, inline="always")
def shift_inlined(x):
    return x + {shift}


@nb.njit(cache=True)
def shift_called(x):
    return x + {shift}
"""

CALLER = """
import numba as nb

from . import jit as _jit  # noqa: F401
from .helper import shift_called, shift_inlined


@nb.njit(cache=True)
def host_inlined(x):
    return 2.0 * shift_inlined(x)


@nb.njit(cache=True)
def host_called(x):
    return 2.0 * shift_called(x)
"""

RUN = """
import json, sys
sys.path.insert(0, {root!r})
import mini.jit as j
if {disable!r}:
    j._impl_class()._locator_classes.remove(j.LibraryStampLocator)
from mini.caller import host_called, host_inlined
out = {{"inlined": host_inlined(1.0), "called": host_called(1.0),
        "hits": host_inlined.stats.cache_hits.get(host_inlined.signatures[0], 0)
                + host_called.stats.cache_hits.get(host_called.signatures[0], 0)}}
print(json.dumps(out))
"""


def _env(cache_dir, **extra):
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env.pop("OMNIFORM_QUIET_COMPILE", None)
    env["NUMBA_CACHE_DIR"] = str(cache_dir)
    env["PYTHONDONTWRITEBYTECODE"] = "1"  # an edit within a second must not meet a stale .pyc
    env.update(extra)
    return env


def _mini(tmp_path, shift=1.0) -> Path:
    pkg = tmp_path / "pkg" / "mini"
    pkg.mkdir(parents=True, exist_ok=True)
    (pkg / "__init__.py").write_text("")
    shutil.copy(ROOT / "jit.py", pkg / "jit.py")
    (pkg / "helper.py").write_text(HELPER.format(shift=shift))
    (pkg / "caller.py").write_text(CALLER)
    return pkg.parent


def _run(code, env):
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    return done


@pytest.mark.parametrize("locator", [True, False], ids=["locator", "numba-alone"])
def test_a_caller_notices_an_edit_of_a_helper_in_another_file(tmp_path, locator):
    root = _mini(tmp_path)
    env = _env(tmp_path / "cache")
    code = RUN.format(root=str(root), disable=not locator)
    first = json.loads(_run(code, env).stdout)
    assert (first["inlined"], first["called"], first["hits"]) == (4.0, 4.0, 0)
    again = json.loads(_run(code, env).stdout)
    assert (again["inlined"], again["called"]) == (4.0, 4.0)
    assert again["hits"] == 2  # the cache works: both hosts were loaded, not compiled

    _mini(tmp_path, shift=2.25)  # only the helper's file changes
    edited = json.loads(_run(code, env).stdout)
    if locator:
        assert (edited["inlined"], edited["called"], edited["hits"]) == (6.5, 6.5, 0)
    else:  # numba alone loads the callers' old machine code: the hazard the locator closes
        assert (edited["inlined"], edited["called"], edited["hits"]) == (4.0, 4.0, 2)


def _numba_imports(path: Path) -> bool:
    """Whether the module imports numba (its syntax tree, independent of jit's line scan)."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import) and any(a.name.split(".")[0] == "numba" for a in node.names):
            return True
        if isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").split(".")[0] == "numba":
            return True
    return False


def _jit_import_line(tree) -> int | None:
    """Line of the module-level import of :mod:`omniform.jit`, if any."""
    for node in tree.body:
        if isinstance(node, ast.ImportFrom):
            if node.level > 0 and node.module in (None,) and any(a.name == "jit" for a in node.names):
                return node.lineno
            if node.level > 0 and node.module == "jit":
                return node.lineno
            if node.level == 0 and node.module == "omniform" and any(a.name == "jit" for a in node.names):
                return node.lineno
        if isinstance(node, ast.Import) and any(a.name == "omniform.jit" for a in node.names):
            return node.lineno
    return None


def _first_decorator_line(tree) -> int | None:
    """Line of the module's first numba decorator (``njit``, ``jit``, ``intrinsic``, ...)."""
    words = ("jit", "intrinsic", "vectorize", "overload", "generated_jit", "cfunc", "stencil")
    lines = [d.lineno for node in ast.walk(tree) if isinstance(node, (ast.FunctionDef, ast.ClassDef))
             for d in node.decorator_list if any(w in ast.unparse(d) for w in words)]
    return min(lines) if lines else None


def test_every_module_with_compiled_code_is_stamped_and_installs_the_locator_first():
    sources = set(jit.jitted_sources())
    numba_modules = {p for p in ROOT.rglob("*.py") if "__pycache__" not in p.parts and _numba_imports(p)}
    assert numba_modules, "the package has compiled code"
    assert numba_modules <= sources  # every module with compiled code is in the digest
    assert ROOT / "jit.py" in sources
    for p in numba_modules - {ROOT / "jit.py"}:
        tree = ast.parse(p.read_text())
        line = _jit_import_line(tree)
        assert line is not None, f"{p.relative_to(ROOT)} does not import omniform.jit"
        first = _first_decorator_line(tree)
        assert first is None or line < first, (
            f"{p.relative_to(ROOT)} imports omniform.jit (line {line}) after its first decorator (line {first})")


def test_every_cached_function_of_omniform_carries_the_library_digest():
    from numba.core.caching import Cache
    from numba.core.dispatcher import Dispatcher

    count = 0
    for p in jit.jitted_sources():
        name = "omniform." + ".".join(p.relative_to(ROOT).with_suffix("").parts)
        module = importlib.import_module(name)
        for value in vars(module).values():
            if isinstance(value, Dispatcher) and value.py_func.__module__ == name:
                cache = value._cache
                assert isinstance(cache, Cache), f"{name}.{value.__name__} is not cached"
                locator = cache._impl.locator
                assert isinstance(locator, jit.LibraryStampLocator), f"{name}.{value.__name__}"
                # the stamp taken at import is that of the sources as they are
                assert locator.get_source_stamp()[1] == jit.library_digest()
                count += 1
    assert count > 50  # the library's functions were found


def test_a_function_numba_cannot_cache_is_warned_about_not_an_error():
    """numba refuses to cache code that holds dynamic globals (large constant arrays, ctypes
    pointers) with a warning naming the function's file, which it reads from the locator: the
    stamping locator answers with its inner locator's file."""
    import warnings
    from types import SimpleNamespace

    from numba.core.errors import NumbaWarning

    from omniform.compiled import wrap

    impl = wrap._cache._impl
    assert isinstance(impl.locator, jit.LibraryStampLocator)
    assert impl.locator._py_file == impl.locator.inner._py_file
    cres = SimpleNamespace(lifted=(), library=SimpleNamespace(has_dynamic_globals=True),
                           fndesc=SimpleNamespace(qualname="wrap"))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert impl.check_cachable(cres) is False
    assert any(issubclass(w.category, NumbaWarning) and "Cannot cache" in str(w.message)
               and w.filename == impl.locator.inner._py_file for w in caught)


def _import_source(path: Path, node: ast.ImportFrom, name: str) -> Path | None:
    """The file of omniform that ``from ... import name`` in ``path`` takes ``name`` from."""
    if node.level:
        base = path.parent
        for _ in range(node.level - 1):
            base = base.parent
    elif (node.module or "").split(".")[0] == "omniform":
        base = ROOT.parent
    else:
        return None
    mod = base.joinpath(*(node.module or "").split(".")) if node.module else base
    sub = mod / f"{name}.py"
    if sub.is_file():  # ``from . import rng``: the submodule itself
        return sub.resolve()
    for cand in (mod.with_suffix(".py"), mod / "__init__.py"):
        if cand.is_file():
            return cand.resolve()
    return None


def test_compiled_functions_read_names_from_stamped_modules_only():
    """numba freezes a global's value into the machine code: every name a compiled function
    of omniform imports from elsewhere in the package must come from a module the stamp
    covers, or an edit of it would not recompile the function."""
    stamped = {p.resolve() for p in jit.jitted_sources()}
    words = ("jit", "intrinsic")
    bad = []
    for path in sorted(stamped):
        tree = ast.parse(path.read_text())
        imported = {}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                for a in node.names:
                    src = _import_source(path, node, a.name)
                    if src is not None:
                        imported[a.asname or a.name] = src
        for fn in ast.walk(tree):
            if isinstance(fn, ast.FunctionDef) and any(w in ast.unparse(d) for d in fn.decorator_list
                                                        for w in words):
                for n in {n.id for n in ast.walk(fn) if isinstance(n, ast.Name)}:
                    if n in imported and imported[n] not in stamped:
                        bad.append(f"{path.relative_to(ROOT)}: {fn.name} reads {n} from "
                                   f"{imported[n].relative_to(ROOT)}")
    assert not bad, bad


def test_the_digest_follows_the_jitted_sources_only(tmp_path):
    pkg = tmp_path / "mini"
    pkg.mkdir()
    (pkg / "a.py").write_text("import numba as nb\n")
    (pkg / "b.py").write_text("from . import jit as _jit\n")
    (pkg / "c.py").write_text("x = 1  # no compiled code\n")
    (pkg / "sub").mkdir()
    (pkg / "sub" / "d.py").write_text("from ..jit import compile_note\n")
    (pkg / "sub" / "e.py").write_text('"""numba is named here only."""\nfrom . import jitter\n')
    (pkg / "sub" / "f.py").write_text("from numba import njit\n")
    found = {p.relative_to(pkg).as_posix() for p in jit.jitted_sources(str(pkg))}
    # the modules that import numba: one that only imports the locator module (or its
    # compile note) holds no compiled code
    assert found == {"a.py", "sub/f.py"}
    d0 = jit.library_digest(str(pkg))
    (pkg / "c.py").write_text("x = 2\n")
    (pkg / "sub" / "d.py").write_text("from ..jit import compile_note  # edited\n")
    assert jit.library_digest(str(pkg)) == d0  # files without compiled code
    (pkg / "sub" / "f.py").write_text("from numba import njit  # edited\n")
    assert jit.library_digest(str(pkg)) != d0


NOTE = """
import json, sys
sys.path.insert(0, {root!r})
from mini.jit import compile_note, needs_compiling
from mini.caller import host_called
out = {{"before": needs_compiling(host_called, (1.0,)), "any": needs_compiling(host_called),
        "int": needs_compiling(host_called, (1,))}}
out["noted"] = compile_note("the test host", "a moment", host_called, (1.0,))
out["twice"] = compile_note("the test host", "a moment", host_called, (1.0,))
host_called(1.0)
out["after"] = needs_compiling(host_called, (1.0,))
print(json.dumps(out))
"""


def test_compile_note_is_said_once_when_the_cache_is_cold_and_never_when_warm(tmp_path):
    root = _mini(tmp_path)
    code = NOTE.format(root=str(root))
    env = _env(tmp_path / "cache")
    cold = _run(code, env)
    out = json.loads(cold.stdout)
    assert out == {"before": True, "any": True, "int": True, "noted": True, "twice": False, "after": False}
    assert cold.stderr.count("compiling the test host") == 1
    assert "usually a moment" in cold.stderr
    assert "compiling" not in cold.stdout

    warm = _run(code, env)
    out = json.loads(warm.stdout)
    # machine code for float arguments is cached; for integers it is not (its own compile)
    assert out == {"before": False, "any": False, "int": True, "noted": False, "twice": False, "after": False}
    assert "compiling" not in warm.stderr

    quiet = _run(code, _env(tmp_path / "cache-quiet", OMNIFORM_QUIET_COMPILE="1"))
    out = json.loads(quiet.stdout)
    assert out["before"] is True and out["noted"] is False
    assert "compiling" not in quiet.stderr


OWN = """
import json
import numpy as np
from omniform.jit import needs_compiling
from omniform.campaigns.soa import _heading_recursion
args = (0.5, np.full(4, 0.1))
before = needs_compiling(_heading_recursion, args)
th = _heading_recursion(*args)
print(json.dumps({"before": before, "last": float(th[-1])}))
"""


def test_a_function_of_omniform_is_cached_under_the_library_stamp(tmp_path):
    env = _env(tmp_path / "cache")
    cold = json.loads(_run(OWN, env).stdout)
    warm = json.loads(_run(OWN, env).stdout)
    assert cold["before"] is True and warm["before"] is False
    assert cold["last"] == pytest.approx(0.9) and warm["last"] == cold["last"]
    index = list((tmp_path / "cache").rglob("soa._heading_recursion-*.nbi"))
    assert len(index) == 1


def test_compile_note_text_goes_to_the_given_stream_and_not_twice(monkeypatch):
    import io

    monkeypatch.delenv("OMNIFORM_QUIET_COMPILE", raising=False)
    buf = io.StringIO()
    what = "the stream test " + textwrap.shorten(str(id(buf)), 20)
    assert jit.compile_note(what, "about 1 s", stream=buf)
    assert not jit.compile_note(what, "about 1 s", stream=buf)
    assert buf.getvalue().count("compiling " + what) == 1
    monkeypatch.setenv("OMNIFORM_QUIET_COMPILE", "1")
    assert not jit.compile_note(what + " quiet", "about 1 s", stream=buf)
    with pytest.raises(ValueError):
        jit.compile_note(what + " two", "about 1 s", (jit.compile_note, jit.compile_note), args=(1,))


def _omniform(args, env):
    code = "import sys; from omniform.cli import main; sys.argv = ['omniform'] + sys.argv[1:]; main()"
    return subprocess.run([sys.executable, "-c", code, *args], env=env, capture_output=True, text=True,
                          timeout=600)


@pytest.mark.slow
def test_a_command_says_it_compiles_on_stderr_only_on_a_cold_cache(tmp_path):
    """``omniform simulate --json`` with the particle filter (a compiled path with a short
    compile): the note on the cold run's stderr, the JSON on stdout alone, nothing when warm,
    nothing with ``-q``."""
    env = _env(tmp_path / "cache")
    args = ["simulate", "--trials", "1", "--set", "duration=0.5", "--set", "estimator.kind=pf",
            "--set", "estimator.pf.particles=64", "--no-figures", "--no-log", "--keep", "summaries",
            "--json", "--overwrite"]
    cold = _omniform(args + ["--out", str(tmp_path / "a")], env)
    assert cold.returncode == 0, cold.stderr
    assert cold.stderr.count("compiling the particle filter") == 1
    json.loads(cold.stdout)  # stdout is the summary alone
    warm = _omniform(args + ["--out", str(tmp_path / "b")], env)
    assert warm.returncode == 0, warm.stderr
    assert "compiling" not in warm.stderr
    json.loads(warm.stdout)
    quiet = _omniform(args + ["--out", str(tmp_path / "c"), "-q"], _env(tmp_path / "cache-q"))
    assert quiet.returncode == 0, quiet.stderr
    assert "compiling" not in quiet.stderr


SWEEP_NOTE = """
from omniform.campaigns.engine import kernel_compile_note
from omniform.scenarios import load_scenario
sc = load_scenario("paper-sim")
print(kernel_compile_note(sc, "auto", "counter", " on each worker"),
      kernel_compile_note(sc, "scalar", "exact"))
"""


def test_the_sweep_note_names_the_kernel_of_its_scenario(tmp_path):
    """Before its workers start, a sweep says which kernel compiles (cold cache: both the
    vectorised and the scalar kernel have no machine code)."""
    done = _run(SWEEP_NOTE, _env(tmp_path / "cache"))
    assert done.stdout.split() == ["True", "True"]
    assert "compiling the vectorised campaign kernel on each worker" in done.stderr
    assert "compiling the scalar campaign kernel (" in done.stderr


# ---------------------------------------------------------------- floating-point licence

#: The modules of the lane kernel and of the blocks it shares with the scalar hosts.
LICENSED = ("vmath", "blocks", "estimation.blocks", "control.blocks", "campaigns.rng", "campaigns.soa")
#: Their functions stated unfused: bit for bit numpy's wrap_angle and unicycle recursion.
UNFUSED = {"vmath.vwrap", "vmath.wrap", "vmath._rint", "campaigns.soa._heading_recursion"}


def test_every_compiled_function_states_its_floating_point_licence():
    """numba gives a function that states no ``fastmath`` the flags of the caller it is first
    compiled for, and keeps that code for the signature: every compiled function of omniform
    states one. The lane kernel and its blocks the licence (``vmath.FASTMATH``) but for the
    functions that must stay numpy's bit for bit, the scalar hosts none."""
    from numba.core.dispatcher import Dispatcher

    from omniform.vmath import FASTMATH

    seen = {}
    for p in jit.jitted_sources():
        short = ".".join(p.relative_to(ROOT).with_suffix("").parts)
        module = importlib.import_module("omniform." + short)
        for value in vars(module).values():
            if isinstance(value, Dispatcher) and value.py_func.__module__ == "omniform." + short:
                key = f"{short}.{value.__name__}"
                assert "fastmath" in value.targetoptions, f"{key} states no fastmath"
                seen[key] = value.targetoptions["fastmath"]
    for key, flags in seen.items():
        licensed = key.rsplit(".", 1)[0] in LICENSED and key not in UNFUSED
        assert flags == (FASTMATH if licensed else False), key
    assert UNFUSED <= set(seen)
    assert sum(f == FASTMATH for f in seen.values()) > 60 and sum(f is False for f in seen.values()) > 40


FIRST_FROM_A_FUSED_CALLER = """
import json
import numba as nb
import numpy as np
from omniform.geometry import wrap_angle
from omniform.vmath import vwrap

@nb.njit(fastmath={{"contract"}})
def fused_caller(x, out):  # compiles vwrap first, inside a caller with the licence
    for i in range(x.size):
        out[i] = 3.0 * vwrap(x[i]) + 1.0

@nb.njit(fastmath={fastmath})
def plain(x, out):
    for i in range(x.size):
        out[i] = vwrap(x[i])

x = np.random.default_rng(3).uniform(-1e6, 1e6, 10_000)
out = np.empty_like(x)
fused_caller(x, out)
plain(x, out)
print(json.dumps({{"equal": bool(np.array_equal(out, wrap_angle(x)))}}))
"""


def test_a_function_stated_unfused_stays_unfused_when_a_fused_caller_compiles_it_first(tmp_path):
    """vwrap, compiled first for a caller with the licence, is still numpy's wrap_angle bit for
    bit, also from the disk cache in the next process. A function of the same body that states
    no licence inherits the caller's (checked too, so that the test can fail)."""
    env = _env(tmp_path / "cache")
    code = FIRST_FROM_A_FUSED_CALLER.format(fastmath="False")
    assert json.loads(_run(code, env).stdout)["equal"]
    assert json.loads(_run(code, env).stdout)["equal"]  # from the cache
    # the hazard: the same vwrap written without a stated licence
    mod = tmp_path / "pkg"
    mod.mkdir()
    src = (ROOT / "vmath.py").read_text()
    src = src.replace('_EXACT = dict(cache=True, error_model="numpy", forceinline=True, fastmath=False)',
                      '_EXACT = dict(cache=False, error_model="numpy", forceinline=True)')
    assert "fastmath=False" not in src.split("_EXACT = dict(")[1].split(")")[0]
    src = src.replace("from . import jit as _jit", "from omniform import jit as _jit")
    (mod / "unstated_vmath.py").write_text(src)
    code = FIRST_FROM_A_FUSED_CALLER.format(fastmath="False").replace(
        "from omniform.vmath import vwrap", "import sys; sys.path.insert(0, %r)\nfrom unstated_vmath import vwrap" % str(mod))
    assert not json.loads(_run(code, env).stdout)["equal"]
