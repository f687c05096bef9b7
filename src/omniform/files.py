"""Reading and writing files safely: one place for decoding, YAML, strict JSON and output places.

* :func:`read_text` reads a text file a user gave (scenario, model, log, result) or refuses it
  with a :class:`FileError` naming the file and what is wrong: missing, a directory, a FIFO or
  device (never opened, so nothing hangs), too large, binary, not UTF-8 (UTF-16/32 are named),
  or unreadable. A UTF-8 byte-order mark is accepted and dropped.
* :func:`load_yaml` parses YAML with a loader that refuses aliases (``*name``: a
  "billion laughs" file is refused at its first alias, in bounded time and memory), nesting
  deeper than :data:`MAX_YAML_DEPTH` and duplicate keys.
* :func:`dumps_json` / :func:`write_json` write strictly valid JSON (RFC 8259): a non-finite
  number becomes ``null``, never ``NaN`` or ``Infinity``.
* :func:`load_npz` opens a saved ``.npz`` (no pickles) or raises :class:`FileError`;
  :func:`write_npz` writes one atomically, Ctrl-C held until it is whole.
* :class:`OutputDir` owns a run's output directory through a manifest
  (``.omniform-manifest.json``): ``overwrite`` removes only the files omniform wrote there
  (those the manifest lists), a lock keeps two runs out of one directory, and the manifest says
  whether the run completed.
"""

from __future__ import annotations

import codecs
import contextlib
import errno
import json
import math
import os
import signal
import stat
import threading
import zipfile
import time
from pathlib import Path

import numpy as np
import yaml

__all__ = [
    "FileError", "check_file", "read_text", "read_bytes", "load_yaml", "parse_yaml", "read_json", "load_npz",
    "finite_or_none", "dumps_json", "write_json", "write_text", "write_npz", "interrupts_deferred", "OutputDir", "MANIFEST", "LOCK",
    "MAX_TEXT_BYTES", "MAX_YAML_DEPTH", "describe_os_error",
]

#: Largest text file read (scenario, model, CSV log, JSON), bytes.
MAX_TEXT_BYTES = 256 * 2**20
#: Deepest nesting of YAML collections accepted.
MAX_YAML_DEPTH = 32
#: Name of the manifest of an output directory, and of its lock.
MANIFEST, LOCK = ".omniform-manifest.json", ".omniform-lock"


class FileError(ValueError):
    """A file or directory cannot be used; the message names it and says what is wrong."""


def describe_os_error(exc: OSError) -> str:
    """A short human reason for an ``OSError`` (full disk, read-only, name too long, ...)."""
    reasons = {
        errno.ENOSPC: "no space left on the device",
        errno.EDQUOT: "disk quota exceeded",
        errno.EROFS: "the file system is read-only",
        errno.EACCES: "permission denied",
        errno.EPERM: "operation not permitted",
        errno.ENAMETOOLONG: "the name is too long",
        errno.ENOTDIR: "a part of the path is not a directory",
        errno.EISDIR: "it is a directory",
        errno.ENOENT: "no such file or directory",
        errno.EEXIST: "it exists",
        errno.ELOOP: "too many symbolic links",
    }
    return reasons.get(exc.errno, exc.strerror or type(exc).__name__)


# ---------------------------------------------------------------------- reading
def check_file(path, what: str = "file", max_bytes: int | None = None) -> Path:
    """``path`` if it is a regular file (of at most ``max_bytes``), else :class:`FileError`.

    Directories, FIFOs, sockets and devices are refused without opening them (opening a FIFO
    would block until a writer appears).
    """
    path = Path(path)
    try:
        st = os.stat(path)
    except OSError as exc:
        raise FileError(f"{what} {path}: {describe_os_error(exc)}") from None
    except ValueError:  # embedded NUL
        raise FileError(f"{what} {str(path)!r}: not a valid path") from None
    if stat.S_ISDIR(st.st_mode):
        raise FileError(f"{what} {path}: is a directory, not a file")
    if not stat.S_ISREG(st.st_mode):
        raise FileError(f"{what} {path}: not a regular file (a FIFO, socket or device)")
    if max_bytes is not None and st.st_size > max_bytes:
        raise FileError(f"{what} {path}: {st.st_size / 2**20:.0f} MiB is too large "
                        f"(at most {max_bytes / 2**20:.0f} MiB)")
    return path


def read_bytes(path, what: str = "file", max_bytes: int = MAX_TEXT_BYTES) -> bytes:
    """The bytes of a regular file (see :func:`check_file`), or :class:`FileError` naming it."""
    path = check_file(path, what, max_bytes)
    try:
        with open(path, "rb") as fh:
            return fh.read(max_bytes + 1)
    except OSError as exc:
        raise FileError(f"{what} {path}: cannot be read ({describe_os_error(exc)})") from None


_BOMS = ((codecs.BOM_UTF32_LE, "UTF-32"), (codecs.BOM_UTF32_BE, "UTF-32"),
         (codecs.BOM_UTF16_LE, "UTF-16"), (codecs.BOM_UTF16_BE, "UTF-16"))


def decode_text(data: bytes, where: str) -> str:
    """UTF-8 text of ``data`` (a leading UTF-8 BOM dropped), or :class:`FileError`."""
    for bom, name in _BOMS:
        if data.startswith(bom):
            raise FileError(f"{where}: is {name} encoded; save it as UTF-8")
    if data.startswith(codecs.BOM_UTF8):
        data = data[len(codecs.BOM_UTF8):]
    if b"\x00" in data:
        raise FileError(f"{where}: is binary (contains NUL bytes), not a text file")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise FileError(f"{where}: is not UTF-8 text (byte 0x{data[exc.start]:02x} on line {line}); "
                        "save it as UTF-8") from None


def read_text(path, what: str = "file", max_bytes: int = MAX_TEXT_BYTES) -> str:
    """The UTF-8 text of a regular file, or :class:`FileError` naming ``path`` and the reason."""
    return decode_text(read_bytes(path, what, max_bytes), f"{what} {path}")


class _SafeLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` without aliases, with bounded depth and no duplicate keys."""

    _depth = 0

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(
                None, None, f"aliases (*{event.anchor}) are not allowed", event.start_mark)
        event = self.peek_event()
        if getattr(event, "anchor", None) is not None:
            raise yaml.composer.ComposerError(
                None, None, f"anchors (&{event.anchor}) are not allowed", event.start_mark)
        nested = self.check_event(yaml.SequenceStartEvent) or self.check_event(yaml.MappingStartEvent)
        if nested:
            self._depth += 1
            if self._depth > MAX_YAML_DEPTH:
                raise yaml.composer.ComposerError(
                    None, None, f"nesting deeper than {MAX_YAML_DEPTH} levels", event.start_mark)
        try:
            return super().compose_node(parent, index)
        finally:
            if nested:
                self._depth -= 1

    def construct_yaml_int(self, node):
        try:
            return super().construct_yaml_int(node)
        except ValueError:  # more digits than Python converts
            raise yaml.constructor.ConstructorError(
                None, None, f"an integer of {len(node.value)} digits is too long",
                node.start_mark) from None

    def construct_mapping(self, node, deep=False):
        seen = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            try:
                hash(key)
            except TypeError:
                raise yaml.constructor.ConstructorError(
                    None, None, "a mapping key must be a plain value", key_node.start_mark) from None
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r} (first on line {seen[key] + 1})",
                    key_node.start_mark)
            seen[key] = key_node.start_mark.line
        return super().construct_mapping(node, deep=deep)


_SafeLoader.add_constructor("tag:yaml.org,2002:int", _SafeLoader.construct_yaml_int)


def _yaml_reason(exc: yaml.YAMLError) -> str:
    """A one-line reason with its position, never the (possibly huge) input echoed."""
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None) or type(exc).__name__
    where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
    return f"{problem}{where}"[:300]


def parse_yaml(text: str, where: str):
    """Parse YAML ``text`` with the safe loader; :class:`FileError` says ``where`` and why."""
    try:
        return yaml.load(text, Loader=_SafeLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        raise FileError(f"{where}: not valid YAML: {_yaml_reason(exc)}") from None
    except (RecursionError, MemoryError):
        raise FileError(f"{where}: YAML too deeply nested or too large") from None
    except (ValueError, OverflowError) as exc:  # e.g. an integer of more digits than allowed
        raise FileError(f"{where}: not valid YAML: {exc}"[:300]) from None


def load_yaml(path, what: str = "file"):
    """Read and parse a YAML file (see :func:`parse_yaml`)."""
    return parse_yaml(read_text(path, what), f"{what} {path}")


def read_json(path, what: str = "file"):
    """Read and parse a JSON file, or :class:`FileError` naming it."""
    text = read_text(path, what)
    try:
        return json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise FileError(f"{what} {path}: not valid JSON ({exc})"[:300]) from None


def load_npz(path, what: str = "file") -> dict:
    """All arrays of an ``.npz`` file (pickles refused), or :class:`FileError` naming it."""
    path = Path(path)
    check_file(path, what)
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except Exception as exc:  # BadZipFile, EOFError, ValueError (pickle), OSError, zlib.error
        raise FileError(f"{what} {path}: not a readable .npz file ({type(exc).__name__}: {exc})"[:300]) from None


# ---------------------------------------------------------------------- writing
def finite_or_none(obj):
    """``obj`` with every non-finite float (NaN, ±inf) replaced by ``None``; numpy made plain."""
    if isinstance(obj, dict):
        return {k if isinstance(k, str) else str(k): finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_or_none(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return finite_or_none(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        return x if math.isfinite(x) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def dumps_json(obj, indent: int | None = None) -> str:
    """Strictly valid JSON (RFC 8259): NaN and ±inf are written as ``null``, never ``NaN``."""
    return json.dumps(finite_or_none(obj), indent=indent, allow_nan=False)


def _discard(tmp: Path) -> None:
    """Remove a temporary file if it is there (its directory may itself be what failed)."""
    with contextlib.suppress(OSError):
        tmp.unlink()


def write_text(path, text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary name and a rename (no half files)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text)
        tmp.replace(path)
    except OSError as exc:
        _discard(tmp)
        raise FileError(f"cannot write {path}: {describe_os_error(exc)}") from None
    return path


def write_json(path, obj, indent: int | None = 2) -> Path:
    """Write ``obj`` as strictly valid JSON (see :func:`dumps_json`), atomically."""
    return write_text(path, dumps_json(obj, indent=indent) + "\n")


@contextlib.contextmanager
def interrupts_deferred():
    """Hold Ctrl-C (SIGINT) while the block runs, and raise it as ``KeyboardInterrupt`` when
    the block ends.

    For writes that must not be cut in half: a ``KeyboardInterrupt`` raised inside
    ``zipfile`` can leave the archive's cleanup to fail with a ``ValueError`` ("Can't close
    the ZIP file while there is an open writing handle") that replaces the interrupt, so an
    interrupted run would end as if its input were bad. Outside the main thread (where Python
    delivers signals) the block runs unchanged.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: held.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if held:
            signal.raise_signal(signal.SIGINT)


def write_npz(path, data: dict, compressed: bool = False, level: int | None = None) -> Path:
    """Write the arrays ``data`` as an ``.npz`` through ``<name>.tmp`` and a rename, with
    Ctrl-C held until the file is complete (:func:`interrupts_deferred`): the file is either
    absent or whole, and an interrupt surfaces as ``KeyboardInterrupt`` once it is written.

    Parameters
    ----------
    path : path-like
        The file to write.
    data : dict of str to array_like
        The arrays, by name (no pickled objects).
    compressed : bool
        Deflate the members (as ``np.savez_compressed``).
    level : int, optional
        Deflate level 1-9 when ``compressed`` (``None``: zlib's default, as
        ``np.savez_compressed``). Level 1 suits float data, which gains little from higher
        levels at several times the cost.
    """
    if level is not None and not (compressed and 1 <= int(level) <= 9):
        raise ValueError(f"level must be 1-9 and needs compressed=True, got {level!r}")
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with interrupts_deferred():
        try:
            if compressed:
                _write_deflated(tmp, data, level)
            else:
                with open(tmp, "wb") as fh:
                    np.savez(fh, **data)
            tmp.replace(path)
        except OSError as exc:  # as write_text: no half file left, the reason named
            _discard(tmp)
            raise FileError(f"cannot write {path}: {describe_os_error(exc)}") from None
    return path


def _write_deflated(path: Path, data: dict, level: int | None) -> None:
    """The members of ``data`` deflated at ``level`` into the archive ``path``; a function of
    its own so that the archive and its handles are finalised when it returns (inside the
    caller's deferral), not later."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=level) as zf:
        for name, value in data.items():
            with zf.open(name + ".npy", "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(value), allow_pickle=False)


# ---------------------------------------------------------------------- output directories
def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _listing(root: Path) -> set[str]:
    """Relative paths of the files under ``root`` (manifest and lock excluded)."""
    out = set()
    for dirpath, _, files in os.walk(root):
        for f in files:
            rel = os.path.relpath(os.path.join(dirpath, f), root)
            if rel not in (MANIFEST, LOCK):
                out.add(rel)
    return out


class OutputDir:
    """A run's output directory, owned through a manifest and a lock.

    ``with OutputDir(path, overwrite=..., resume=...) as out:`` checks that ``path`` is usable
    (not a file, writable, a valid name), takes the lock (another live run writing there is
    refused), and, with ``overwrite``, removes what an earlier omniform run wrote there (the
    files its manifest lists) and nothing else. On leaving, the manifest lists every file the
    run wrote and ``"complete": true`` if the block ended without an exception; an interrupted
    run leaves ``"complete": false``.

    Without ``overwrite`` (or ``resume``) a directory holding anything is refused.

    Parameters
    ----------
    path : path
    overwrite : bool
        Replace an earlier omniform run in ``path``.
    resume : bool
        Continue the (interrupted) run in ``path``: nothing is removed.
    command : str
        What writes here (recorded in the manifest).
    hint : str
        What to do about a non-empty directory, appended to that refusal.
    """

    def __init__(self, path, overwrite: bool = False, resume: bool = False, command: str = "run",
                 hint: str = "pass --overwrite or choose another --out"):
        self.path = Path(path)
        self.hint = hint
        self.overwrite, self.resume, self.command = overwrite, resume, command
        self._lock_fd = None
        self._foreign: set[str] = set()
        self._started = None

    # -- checks that remove nothing
    def check(self) -> None:
        """Refuse an unusable ``path`` (:class:`FileError`) without touching anything."""
        p = self.path
        if "\x00" in str(p):
            raise FileError(f"output directory {str(p)!r}: a path cannot contain NUL characters")
        for part in p.parts:
            if len(part.encode()) > 255:
                raise FileError(f"output directory {str(p)[:80]}...: a path component is longer "
                                "than 255 bytes")
        if p.exists() and not p.is_dir():
            raise FileError(f"output directory {p}: exists and is not a directory")
        if p.is_dir():
            if not os.access(p, os.W_OK | os.X_OK):
                raise FileError(f"output directory {p}: not writable (permission denied)")
            if self._occupied() and not (self.overwrite or self.resume):
                raise FileError(f"output directory {p} exists and is not empty; {self.hint}")
        else:
            parent = next((a for a in p.absolute().parents if a.exists()), None)
            if parent is not None and (not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK)):
                raise FileError(f"output directory {p}: cannot be created in {parent} "
                                "(not a writable directory)")

    def _occupied(self) -> bool:
        return any(n not in (LOCK,) for n in os.listdir(self.path))

    def manifest(self) -> dict | None:
        """The manifest of the directory, or ``None``."""
        m = self.path / MANIFEST
        if not m.is_file():
            return None
        try:
            data = json.loads(m.read_text())
        except (OSError, ValueError):
            return None
        return data if isinstance(data, dict) else None

    # -- the context
    def __enter__(self) -> "OutputDir":
        self.check()
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise FileError(f"output directory {self.path}: cannot be created "
                            f"({describe_os_error(exc)})") from None
        self._lock()
        try:
            old = self.manifest()
            if self.overwrite and not self.resume:
                self._remove_ours(old)
            self._foreign = _listing(self.path)
            if old and self.resume:
                self._foreign -= set(old.get("files", []))
            self._started = time.time()
            self._write_manifest(complete=False, files=sorted(set(old.get("files", [])) if old and self.resume else []))
        except BaseException:
            self._unlock()
            raise
        return self

    def __exit__(self, exc_type, exc, tb):
        try:
            files = sorted(_listing(self.path) - self._foreign)
            self._write_manifest(complete=exc_type is None, files=files)
        except (OSError, FileError):
            pass
        finally:
            self._unlock()
        return False

    def _write_manifest(self, complete: bool, files: list[str]) -> None:
        write_json(self.path / MANIFEST, {
            "written_by": "omniform", "command": self.command, "complete": complete,
            "started": self._started, "foreign": sorted(self._foreign), "files": files,
        })

    def _remove_ours(self, old: dict | None) -> None:
        if old is None:  # no earlier omniform run here: every file is someone else's, kept
            return
        files = set(old.get("files", []))
        if not old.get("complete", False):
            # an interrupted run may have written files it could not list: everything that was
            # not there before it started is its own
            files |= _listing(self.path) - set(old.get("foreign", []))
        root = self.path.resolve()
        dirs = set()
        for rel in sorted(files):
            f = (self.path / rel)
            try:
                if root not in f.resolve().parents or f.is_dir():
                    continue
                f.unlink(missing_ok=True)
                dirs.update(a for a in f.parents if a != self.path and root in a.resolve().parents)
            except OSError as exc:
                raise FileError(f"cannot remove {f} of the earlier run: {describe_os_error(exc)}") from None
        for d in sorted(dirs, key=lambda d: len(d.parts), reverse=True):
            try:
                d.rmdir()  # only if empty
            except OSError:
                pass

    def _lock(self) -> None:
        lock = self.path / LOCK
        for _ in range(2):
            try:
                fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                try:
                    pid = int(lock.read_text().strip() or 0)
                except (OSError, ValueError):
                    pid = 0
                if pid and pid != os.getpid() and _pid_alive(pid):
                    raise FileError(f"output directory {self.path} is in use by another omniform "
                                    f"run (process {pid}); wait for it or choose another --out") from None
                lock.unlink(missing_ok=True)  # left by a run that no longer exists
                continue
            except OSError as exc:
                raise FileError(f"output directory {self.path}: cannot be written "
                                f"({describe_os_error(exc)})") from None
            os.write(fd, str(os.getpid()).encode())
            os.close(fd)
            self._lock_fd = True
            return
        raise FileError(f"output directory {self.path}: cannot take its lock")

    def _unlock(self) -> None:
        if self._lock_fd:
            (self.path / LOCK).unlink(missing_ok=True)
            self._lock_fd = None
