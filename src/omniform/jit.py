"""How the compiled functions of omniform are cached and announced (numba).

Cache correctness across files
------------------------------
numba caches a function's machine code on disk (``cache=True``) under a *source stamp* of the
file that defines it, and reuses the code as long as that file is unchanged. A compiled
function that calls a compiled function of another file (a block of
:mod:`omniform.compiled` inlined into the campaign kernel, a lane function of
:mod:`omniform.vmath` into :mod:`omniform.campaigns.soa`) carries the callee's
machine code in its own cache entry, so with numba alone an edit of the callee's file would
leave the caller's stale code in use.

:class:`LibraryStampLocator` closes that hole: it is numba's own cache locator for every
function defined in this package, with the source stamp extended by :func:`library_digest`, a
SHA-256 over the contents of every *jitted source* of the package (:func:`jitted_sources`: the
modules that import numba or this module, found by reading the package's files, so a new
module joins the set by importing numba). Editing any of them recompiles every cached function
of the package on its next use; editing any other file recompiles nothing. The locator is put
first among numba's locators when this module is imported, and every module of omniform with
compiled code imports it before its first decorator (``tests/test_compiled_cache.py`` checks
both, and that a caller notices an edit of a callee in another file).

Compiled code may read module-level constants of the jitted sources only (numba freezes a
global's value into the machine code); a constant defined in a module without compiled code
and read by compiled code would not be covered. Setting numba's
``NUMBA_CACHE_LOCATOR_CLASSES`` replaces the locators, this one included.

Compile notes
-------------
The first call of a large compiled function (the campaign kernels, the particle filter, the
formation filter of recordings) compiles it, which takes from seconds to minutes. Before such a
call, :func:`compile_note` prints once per process on stderr what is being compiled and how long
that usually takes (:data:`COMPILE_TIMES`, measured by ``benchmarks/bench_compile.py``), when
numba's cache index holds no machine code for the call (:func:`needs_compiling`); with a warm
cache it prints nothing. ``OMNIFORM_QUIET_COMPILE`` (any value but ``""`` or ``"0"``; the
commands' ``--quiet`` sets it) silences the notes.
"""

from __future__ import annotations

import hashlib
import os
import sys
from functools import lru_cache
from pathlib import Path

from numba.core import caching

__all__ = ["ROOT", "jitted_sources", "library_digest", "library_stamp", "LibraryStampLocator",
           "install_cache_locator", "needs_compiling", "compile_note", "COMPILE_TIMES"]

#: The package whose compiled functions the locator stamps (the directory of this module).
ROOT = Path(__file__).resolve().parent

#: How long the first call of each compiled host usually takes with an empty cache: the CPU
#: time of its compilation (the cold command's less the warm one's; compiling is single-threaded,
#: so this is the wall time on an idle machine), measured on a 2-core machine by
#: ``benchmarks/bench_compile.py``. A busy machine takes longer.
COMPILE_TIMES = {
    "campaign-soa": "about 15 s",
    "campaign-scalar": "about 20 s",
    "particle-filter": "a few seconds",
    "formation-filter": "about 20 s",
    "on-robot-step": "about 10 s",
}


def _imports_jit(text: bytes) -> bool:
    """Whether ``text`` imports numba (``import numba``, ``import numba.x``, ``from numba
    import``, ``from numba.x import``): the modules that define compiled functions. A module
    that only imports this one (for :func:`compile_note`) holds no compiled code, and its
    edits do not touch the cache."""
    for line in text.splitlines():
        s = line.strip()
        if not (s.startswith(b"import ") or s.startswith(b"from ")):
            continue
        words = s.replace(b",", b" ").replace(b"(", b" ").split()
        if len(words) < 2:
            continue
        mod = words[1]
        if mod == b"numba" or mod.startswith(b"numba."):
            return True
    return False


def jitted_sources(root: str | None = None) -> tuple[Path, ...]:
    """The ``.py`` files of the package under ``root`` (default: this package) that hold
    compiled code: those that import numba, sorted."""
    base = Path(root) if root is not None else ROOT
    found = []
    for p in sorted(base.rglob("*.py")):
        if "__pycache__" in p.parts:
            continue
        text = p.read_bytes()
        if b"numba" in text and _imports_jit(text):
            found.append(p)
    return tuple(found)


def library_digest(root: str | None = None) -> str:
    """SHA-256 over the package-relative paths and contents of :func:`jitted_sources`, as
    the files are now (the locator keeps the value of its first call in a process:
    :func:`library_stamp`)."""
    base = Path(root) if root is not None else ROOT
    h = hashlib.sha256()
    for p in jitted_sources(str(base)):
        h.update(p.relative_to(base).as_posix().encode())
        h.update(b"\0")
        h.update(p.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


@lru_cache(maxsize=None)
def library_stamp(root: str) -> str:
    """:func:`library_digest` of ``root``, computed once per process (numba reads a function's
    stamp when the function is decorated, as its module is imported)."""
    return library_digest(root)


def _impl_class():
    """numba's cache implementation base class (``CacheImpl``; ``_CacheImpl`` before 0.60)."""
    return getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl")


class LibraryStampLocator(caching._CacheLocator):
    """numba's own locator for a function defined under :data:`ROOT`, its source stamp
    extended by :func:`library_digest` (the other files whose compiled functions it may
    call or inline)."""

    #: The package this locator stamps (copies of this module for other packages have theirs).
    root = ROOT
    #: Marks a stamping locator, which never serves as another's inner locator.
    stamps_library = True

    def __init__(self, inner):
        self._inner = inner

    @property
    def inner(self):
        """The numba locator that says where the cache lives."""
        return self._inner

    def ensure_cache_path(self):
        self._inner.ensure_cache_path()

    def get_cache_path(self):
        return self._inner.get_cache_path()

    def get_source_stamp(self):
        return (self._inner.get_source_stamp(), library_stamp(str(self.root)))

    def get_disambiguator(self):
        return self._inner.get_disambiguator()

    def __getattr__(self, name):
        # what numba reads of a locator beyond its interface (the source file its warnings
        # name, e.g. "cannot cache ... as it uses dynamic globals") is the inner locator's
        if name == "_inner":
            raise AttributeError(name)
        return getattr(self._inner, name)

    @classmethod
    def from_function(cls, py_func, py_file):
        try:
            Path(py_file).resolve().relative_to(cls.root)
        except (ValueError, OSError):
            return None
        for other in _impl_class()._locator_classes:
            if getattr(other, "stamps_library", False):
                continue  # a stamping locator (this one or another package's copy)
            inner = other.from_function(py_func, py_file)
            if inner is not None:
                return cls(inner)
        return None


def install_cache_locator() -> None:
    """Put :class:`LibraryStampLocator` first among numba's cache locators (idempotent).

    Must run before the first cached function of the package is decorated: importing this
    module does it, and every module with compiled code imports this one first."""
    classes = _impl_class()._locator_classes
    if LibraryStampLocator not in classes:
        classes.insert(0, LibraryStampLocator)


install_cache_locator()


# ---------------------------------------------------------------------------- compile notes

#: What this process already announced (one note per host and process).
_ANNOUNCED: set = set()


def _quiet() -> bool:
    return os.environ.get("OMNIFORM_QUIET_COMPILE", "") not in ("", "0")


def needs_compiling(dispatcher, args=None) -> bool:
    """Whether calling ``dispatcher(*args)`` will compile: no machine code for the types of
    ``args`` loaded in this process nor valid in numba's cache index (the index's entry for
    the types, this machine and the function's code, under the current source stamp).

    Without ``args``: whether there is no machine code for *any* types. On any doubt (numba's
    internals moved, caching off), ``True``."""
    try:
        cache = dispatcher._cache
        codegen = dispatcher.targetctx.codegen()
        if args is not None:
            sig = tuple(dispatcher.typeof_pyval(a) for a in args)
            if sig in dispatcher.overloads:
                return False
        elif dispatcher.overloads:
            return False
        if not isinstance(cache, caching.Cache):
            return True  # caching off: every process compiles
        index = cache._cache_file._load_index()
        if args is not None:
            return cache._index_key(sig, codegen) not in index
        tail = cache._index_key(None, codegen)[1:]
        return not any(tuple(k[1:]) == tail for k in index)
    except Exception:  # pragma: no cover - numba's internals moved: assume a compile
        return True


def compile_note(what: str, seconds: str, dispatchers=(), args=None, stream=None) -> bool:
    """Print, once per process, on stderr (or ``stream``) that ``what`` is being compiled and
    how long that usually takes (``seconds``, e.g. ``"about 2 min"``), if the call about to
    be made compiles.

    Parameters
    ----------
    what : str
        What is compiled, for the reader (``"the campaign kernel"``).
    seconds : str
        How long it usually takes (an entry of :data:`COMPILE_TIMES`).
    dispatchers : numba dispatcher or sequence of them
        The compiled functions about to be called; the note is printed if any of them
        :func:`needs_compiling`. Empty: always (the caller decided).
    args : tuple, optional
        The arguments of the call of a single dispatcher (the types decide which machine
        code it needs); ``None``: any cached machine code of each dispatcher counts.

    Returns whether a note was printed. Nothing is printed under ``OMNIFORM_QUIET_COMPILE``,
    nor twice for the same ``what`` in one process.
    """
    if not isinstance(dispatchers, (list, tuple)):
        dispatchers = (dispatchers,)
    if args is not None and len(dispatchers) != 1:
        raise ValueError("args describe the call of a single dispatcher")
    if _quiet() or what in _ANNOUNCED:
        return False
    if dispatchers and not any(needs_compiling(d, args) for d in dispatchers):
        return False
    out = stream if stream is not None else sys.stderr
    if out is None:  # no stderr (a windowed interpreter): nowhere to say it
        return False
    _ANNOUNCED.add(what)
    print(f"compiling {what} (first use with these components; usually {seconds}, then "
          "cached for later runs)", file=out, flush=True)
    return True
