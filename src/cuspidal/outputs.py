"""Where cuspidal commands write: one owned output directory per run.

Every command that writes (``range``, ``transition``, ``plot``, ``animate``, ``classify``) goes
through :class:`RunDir`, a thin layer over :class:`omniform.files.OutputDir`:

* the directory is owned through omniform's manifest and lock: ``--overwrite`` replaces only
  what an earlier run wrote there, a directory holding anything else is refused without it, and
  a run that stops early (an error, Ctrl-C) is marked ``"complete": false``;
* a file is never written over one the run did not write (a user's ``range.json`` beside an
  earlier run's files is refused, not replaced);
* every file is written atomically (a hidden temporary name in the directory, then a rename),
  so a file is either whole or absent; a temporary left by a killed run is the run's own and
  the next ``--overwrite`` removes it;
* names are plain file names chosen by the command; a name from data (a design's ``name``)
  only enters the default directory through :func:`safe_component`, never as a path;
* ``--out ''`` is refused (it would be the current directory).
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import os
import re
from pathlib import Path

from omniform.files import LOCK, MANIFEST, FileError, OutputDir, describe_os_error, dumps_json, write_json

__all__ = ["RunDir", "safe_component", "default_out", "check_out_text"]


def safe_component(name: str, fallback: str = "design") -> str:
    """A design name reduced to one safe path component (letters, digits, ``._+-``; at most
    64 characters; never ``.`` or ``..``)."""
    safe = re.sub(r"[^A-Za-z0-9._+-]+", "_", str(name))[:64].strip("._-")
    return safe or fallback


def default_out(design_name: str, what: str) -> Path:
    """``runs/cuspidal/<design>/<what>-<timestamp>`` (``-2``, ``-3``, ... if taken), inside
    ``runs/`` whatever the design is called."""
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path("runs") / "cuspidal" / safe_component(design_name) / f"{safe_component(what, 'run')}-{stamp}"
    path, k = base, 1
    while os.path.lexists(path):
        k += 1
        path = base.with_name(f"{base.name}-{k}")
    return path


def check_out_text(text: str | None) -> None:
    """Refuse an ``--out`` that is empty, holds NUL or over-long components (:class:`FileError`)."""
    if text is None:
        return
    if not str(text).strip():
        raise FileError("--out: an empty name would write into the current directory; give a directory name")
    if "\x00" in str(text):
        raise FileError("--out: a path cannot contain NUL characters")
    if len(str(text).encode(errors="replace")) > 4096 or any(
            len(p.encode(errors="replace")) > 255 for p in Path(str(text)).parts):
        raise FileError(f"--out {str(text)[:60]!r}...: the name is too long for a path")


#: The run's record of the files it is about to write (written before any of them).
CLAIMS = ".cuspidal-run.json"


def _plain_name(name: str) -> bool:
    return bool(name) and "/" not in name and "\\" not in name and "\x00" not in name \
        and name not in (".", "..") and len(name.encode(errors="replace")) <= 255


def _temporaries(name: str) -> tuple[str, str]:
    """The hidden names a file is written through (:meth:`RunDir.writing`, the figures' and
    animations' writers)."""
    stem, suffix = os.path.splitext(name)
    return f".{name}.partial", f".{stem}.partial{suffix}"


class RunDir:
    """An output directory owned by one cuspidal run (see the module docstring).

    On entry the run records, in :data:`CLAIMS`, the files it is about to write (before writing
    any of them). An earlier cuspidal run here that did not complete (an error, Ctrl-C, a killed
    process) is then replaced from that record — its claimed files and their temporaries — so a
    file someone added to the directory after it stopped is kept (omniform's manifest alone would
    count everything that appeared after the run started as the run's own).

    Parameters
    ----------
    out : str or Path or None
        ``--out`` as given; ``None`` for the default directory ``default``.
    default : Path
        The directory used when ``out`` is ``None`` (a fresh, timestamped one).
    overwrite : bool
        Replace an earlier cuspidal/omniform run in ``out`` (only its own files).
    command : str
        Recorded in the manifest.
    """

    def __init__(self, out, default: Path, overwrite: bool = False, command: str = "cuspidal"):
        check_out_text(None if out is None else str(out))
        self.path = Path(out) if out is not None else Path(default)
        self.overwrite = overwrite
        self.place = OutputDir(self.path, overwrite=overwrite, command=command,
                               hint="pass --overwrite (only files an earlier run wrote are replaced) "
                                    "or choose another --out")
        self.written: list[str] = []
        self._entered = False

    # -- what an earlier run here wrote
    def _earlier(self) -> tuple[dict | None, set[str]]:
        """The earlier run's manifest and the files that are its own (empty without overwrite)."""
        if not (self.overwrite and self.path.is_dir()):
            return None, set()
        m = self.place.manifest()
        if m is None:
            return None, set()
        own = set(m.get("files", []))
        if not m.get("complete", False):
            claims = self._read_claims()
            if str(m.get("command", "")).startswith("cuspidal"):
                own |= claims | {t for n in claims for t in _temporaries(n)} | {CLAIMS}
            else:  # an omniform run: its manifest's rule (all that appeared after it started)
                own |= set(os.listdir(self.path)) - set(m.get("foreign", []))
        return m, own - {MANIFEST, LOCK}

    def _read_claims(self) -> set[str]:
        try:
            data = json.loads((self.path / CLAIMS).read_text())
            return {str(n) for n in data.get("files", []) if isinstance(n, str) and _plain_name(n)}
        except (OSError, ValueError, AttributeError):
            return set()

    def check(self, names=()) -> None:
        """Refuse an unusable place, or a planned file in the way that is not an earlier run's,
        before any work is done (:class:`FileError`); creates and removes nothing."""
        self.place.check()
        _, own = self._earlier()
        for n in names:
            self._name(n)
            if (self.path / n).exists() and n not in own:
                raise FileError(f"{self.path / n} exists and was not written by a cuspidal run; "
                                "it is left alone: move it or choose another --out")

    def __enter__(self) -> "RunDir":
        m, own = self._earlier()
        if m is not None and not m.get("complete", False) and str(m.get("command", "")).startswith("cuspidal"):
            # replace the incomplete cuspidal run from its record, then tell omniform's manifest
            # that nothing else is to be removed
            for n in sorted(own):
                f = self.path / n
                try:
                    if f.is_file() or f.is_symlink():
                        f.unlink()
                except OSError as exc:
                    raise FileError(f"cannot remove {f} of the earlier run: {describe_os_error(exc)}") from None
            write_json(self.path / MANIFEST, {**m, "complete": True, "files": []})
        self.place.__enter__()
        self._entered = True
        return self

    def __exit__(self, exc_type, exc, tb):
        self._entered = False
        return self.place.__exit__(exc_type, exc, tb)

    def _foreign(self) -> set[str]:
        m = self.place.manifest() or {}
        return set(m.get("foreign", []))

    # -- names
    def _name(self, name: str) -> None:
        if not _plain_name(name):
            raise FileError(f"internal: {name!r} is not a plain file name")

    def claim(self, names) -> None:
        """Record ``names`` as the files this run will write (:data:`CLAIMS`, atomically), after
        checking that none is someone else's."""
        for n in names:
            self.file(n)
        write_json(self.path / CLAIMS, {"files": list(self.written)})

    def file(self, name: str) -> Path:
        """``path / name`` for a file this run may write: a plain name, not someone else's file.

        The name is recorded; :meth:`saved` lists the recorded names whose files exist."""
        self._name(name)
        if name in self._foreign():
            raise FileError(f"{self.path / name} exists and was not written by a cuspidal run; "
                            "it is left alone: move it or choose another --out")
        if name not in self.written:
            self.written.append(name)
            if self._entered and (self.path / CLAIMS).exists():
                write_json(self.path / CLAIMS, {"files": list(self.written)})
        return self.path / name

    def _tmp(self, name: str) -> Path:
        return self.path / _temporaries(name)[0]

    @contextlib.contextmanager
    def writing(self, name: str, suffix_tmp: bool = False):
        """Yield a temporary path to write ``name`` through; renamed onto ``name`` when the block
        ends without an exception, removed otherwise. ``suffix_tmp`` keeps the file's suffix on
        the temporary (for writers that pick the format from it)."""
        target = self.file(name)
        tmp = self._tmp(name)
        if suffix_tmp:
            tmp = self.path / _temporaries(name)[1]
        try:
            yield tmp
            os.replace(tmp, target)
        except BaseException:
            with contextlib.suppress(OSError):
                tmp.unlink()
            raise

    def write_text(self, name: str, text: str) -> Path:
        try:
            with self.writing(name) as tmp:
                tmp.write_text(text)
        except OSError as exc:
            raise FileError(f"cannot write {self.path / name}: {describe_os_error(exc)}") from None
        return self.path / name

    def write_json(self, name: str, obj) -> Path:
        """Strictly valid JSON (non-finite numbers as ``null``), atomically."""
        return self.write_text(name, dumps_json(obj, indent=1) + "\n")

    def saved(self) -> list[str]:
        """The files this run has written so far (complete files only)."""
        return [n for n in self.written if (self.path / n).exists()]
