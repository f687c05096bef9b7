"""What is derived from a design, kept apart from it: one content key, an in-memory cache, a disk cache.

A :class:`~cuspidal.design.Design` is a plain immutable value; nothing is ever written onto it.
This module is the lowest of the package (it imports none of its modules) so that
:mod:`cuspidal.design` itself takes its equality and hash from :func:`design_key`.
Everything derived from it (the compiled section conditions, the DKP polynomial's symbolic
coefficients, the trigonometric system of the elimination, the searches of sections, ...) lives
here, under the design's content key:

* :func:`design_key` -- the one notion of "the same design": a sha256 digest of everything that
  defines the manipulator (leg types, the exact dimensions, the family parameter and its value,
  the float dimensions, the declared input intervals and examples). The labels (``name``,
  ``description``, ``provenance``, ``source``) are not part of it: one geometry read from two
  files is one design. ``scope="family"`` leaves out what the family parameter's value fixes (its
  value and the float dimensions): the key of what members of one family share (the symbolic
  derivations are written in the parameter).
* :func:`derived` -- a bounded least-recently-used map ``(key, what) -> value`` in this process
  (:data:`MAX_DERIVED` entries): equal designs share their derived data, a design changed by
  ``dataclasses.replace`` gets a new key and so derives its own.
* the disk cache of the section conditions' polynomials (:func:`cache_dir`, :func:`cache_key`):
  the family key with the digest of the deriving source, so later processes skip the derivation.
  An entry is data (the terms' exponents and coefficients, :mod:`cuspidal.horner`), never code,
  and is read only if the user alone could have written it (:func:`_private`).
"""

from __future__ import annotations

import hashlib
import json
import os
import stat
import tempfile
import weakref
from collections import OrderedDict
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import sympy as sp

if TYPE_CHECKING:
    from .design import Design

__all__ = ["design_key", "derived", "clear_derived", "MAX_DERIVED", "SCOPES", "cache_dir", "cache_key",
           "source_digest", "CACHE_VERSION", "DERIVING_SOURCES"]

#: ``design_key`` scopes: ``"member"`` (the design itself) and ``"family"`` (what members of one
#: family share: everything but the parameter's value and the dimensions it fixes).
SCOPES = ("member", "family")
#: The labels of a design: not part of its content key.
LABELS = ("name", "description", "provenance", "source")
#: What the family parameter's value fixes: left out of the ``"family"`` key.
MEMBER_FIELDS = ("param_value", "base", "u", "link", "b", "crank")


def _text(value) -> str:
    """A canonical text of one field's value (exact for sympy numbers and float arrays)."""
    if isinstance(value, np.ndarray):
        a = np.ascontiguousarray(value, dtype=float)
        return f"array{a.shape}:{a.tobytes().hex()}"
    if isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool):
        return float(value).hex()  # a number of a design file: 1 and 1.0 are one value
    if isinstance(value, sp.Basic):
        return sp.srepr(value)
    if isinstance(value, dict):
        return "{" + ",".join(f"{k!r}:{_text(value[k])}" for k in sorted(value)) + "}"
    if isinstance(value, (list, tuple)):
        return "(" + ",".join(_text(v) for v in value) + ")"
    return repr(value)


# id -> (weak reference, {scope: key}): the keys of live designs, so a key is computed once per
# instance without writing it onto the instance; an entry goes with its design.
_KEYS: dict = {}


def design_key(design: Design, scope: str = "member") -> str:
    """The content key of ``design`` (a sha256 hex digest); see the module's docstring.

    Parameters
    ----------
    scope : {"member", "family"}
        ``"member"``: every field but the labels. ``"family"``: also without the family
        parameter's value and the float dimensions it fixes (for a design that is not a family,
        the two keys distinguish the same designs).
    """
    if scope not in SCOPES:
        raise ValueError(f"scope must be one of {SCOPES}, got {scope!r}")
    ident = id(design)
    slot = _KEYS.get(ident)
    if slot is None or slot[0]() is not design:
        slot = (weakref.ref(design, lambda _, i=ident: _KEYS.pop(i, None)), {})
        _KEYS[ident] = slot
    keys = slot[1]
    if scope not in keys:
        skip = LABELS + (MEMBER_FIELDS if scope == "family" else ())
        parts = [f"{f}={_text(getattr(design, f))}" for f in design.__dataclass_fields__ if f not in skip]
        keys[scope] = hashlib.sha256(f"{scope}|{'|'.join(parts)}".encode()).hexdigest()
    return keys[scope]


#: Most entries of the in-memory cache of derived data (least recently used dropped first).
MAX_DERIVED = 4096
_DERIVED: OrderedDict = OrderedDict()


def derived(design: Design, what, build, scope: str = "member"):
    """``build(design)``, computed once per content key and kept in this process.

    Parameters
    ----------
    what : hashable
        What is derived (a name, or a tuple of a name and the arguments it depends on).
    build : callable
        ``design -> value``; it must depend on nothing of the design outside the key's
        ``scope`` (a ``"family"`` value is written in the family parameter, not at its value).
    scope : {"member", "family"}
        The key's scope (:func:`design_key`).
    """
    key = (design_key(design, scope), what)
    try:
        value = _DERIVED[key]
    except KeyError:
        value = build(design)
        _DERIVED[key] = value
        while len(_DERIVED) > MAX_DERIVED:
            _DERIVED.popitem(last=False)
        return value
    _DERIVED.move_to_end(key)
    return value


def clear_derived(what=None) -> None:
    """Forget the derived values of this process (the disk cache is kept): all of them, or those of
    one kind ``what`` (a name as given to :func:`derived`, or the first item of its tuple)."""
    if what is None:
        _DERIVED.clear()
        return
    for key in [k for k in _DERIVED if (k[1][0] if isinstance(k[1], tuple) else k[1]) == what]:
        del _DERIVED[key]


# ---------------------------------------------------------------------------------------------
# the disk cache of the compiled section conditions

#: Version of the cache's layout; part of the key with the digest of the deriving source.
CACHE_VERSION = 3
#: The modules whose source derives the compiled conditions: a change in any of them invalidates
#: every cached entry.
DERIVING_SOURCES = ("derive.py", "torus.py", "design.py", "cache.py", "horner.py")


def cache_dir():
    """Where the compiled conditions are cached: ``$CUSPIDAL_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/cuspidal``, else ``~/.cache/cuspidal``; ``None`` (no disk cache) when
    ``CUSPIDAL_CACHE_DIR`` is ``off`` or empty."""
    env = os.environ.get("CUSPIDAL_CACHE_DIR")
    if env is not None:
        return None if env.strip() in ("", "off", "0") else Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "cuspidal"


_SOURCE_DIGEST: list = []


def source_digest() -> str:
    """sha256 of the deriving source (:data:`DERIVING_SOURCES`), sympy's version and the layout."""
    if not _SOURCE_DIGEST:
        h = hashlib.sha256(f"{CACHE_VERSION} sympy {sp.__version__}\n".encode())
        here = Path(__file__).resolve().parent
        for name in DERIVING_SOURCES:
            h.update(name.encode() + b"\0" + (here / name).read_bytes())
        _SOURCE_DIGEST.append(h.hexdigest())
    return _SOURCE_DIGEST[0]


def cache_key(design: Design) -> str:
    """The disk cache key of a design's compiled conditions: the deriving source's digest and the
    design's family content key (:func:`design_key` with ``scope="family"``: the conditions are
    written in the family parameter, so members of a family share one entry)."""
    return hashlib.sha256(f"{source_digest()}|{design_key(design, 'family')}".encode()).hexdigest()


FUNCTIONS = ("system", "jac", "S", "C", "rows")


def _private(path, directory: bool) -> bool:
    """Whether ``path`` can hold cache entries this package may trust: owned by this process's
    user, writable by no one else (no group or other write bit) and, for an entry, a regular file
    and not a symbolic link -- so only the user (or the superuser) can have written the terms
    read."""
    try:
        st = os.stat(path) if directory else os.lstat(path)
    except OSError:
        return False
    kind = stat.S_ISDIR if directory else stat.S_ISREG
    return kind(st.st_mode) and st.st_uid == os.geteuid() and not st.st_mode & 0o022


def load_cached(path):
    """The functions' data of the entry ``path`` (``{function: JSON value}``, as given to
    :func:`store`), or ``None`` when it is missing, unreadable, for another key or in a place
    others could have written. An entry is data only (:mod:`cuspidal.torus` stores the terms of
    polynomials and checks them when it reads them): nothing read from it is executed."""
    if not (_private(path.parent, True) and _private(path, False)):
        return None  # missing, or a place others could have written: derived again
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        if data.get("key") != path.stem or set(data.get("functions", {})) != set(FUNCTIONS):
            return None
        return data["functions"]
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None  # unreadable or stale: derived again and rewritten


def store(path, key: str, functions: dict) -> None:
    """Write the JSON-able data of the ``functions`` (``{name: value}``) as the entry ``path``
    (atomically, only into the user's own directory; a cache that cannot be written is not an
    error)."""
    try:
        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        if not _private(path.parent, True):
            return  # not the user's own directory: nothing is cached there
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".json")
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump({"key": key, "functions": functions}, f)
        os.replace(tmp, path)
    except OSError:
        pass  # a cache that cannot be written only costs the derivation next time
