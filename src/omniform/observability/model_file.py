"""A user's model file (``omniform observability --model FILE``) run in a child process under a
time limit, so that a file which loops, sleeps, exits or crashes ends with a message naming it.

Model files are Python and run as Python: nothing in them is sandboxed, so run only files you
trust. :func:`omniform.observability.model.load_user_model` runs one in this process.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["load_model_file", "ModelFileError", "MODEL_TIMEOUT"]


#: Seconds a model file may take to run (``--model-timeout``).
MODEL_TIMEOUT = 30.0


class ModelFileError(ValueError):
    """A model file that failed to run or defined a bad model (its own message, plain text)."""


def _child(path, conn):
    """Run the model file in this (forked) process and send back the model or the error."""
    import os
    import traceback

    os.dup2(2, 1)  # what the file prints must not mix with the command's --json output
    try:
        from .model import load_user_model as load

        got = load(path, with_setup=True)
        conn.send(("ok", got))
    except SystemExit as exc:
        conn.send(("error", f"{path}: the model file called sys.exit({exc.code!r})"))
    except BaseException as exc:  # noqa: BLE001 - every failure of user code is reported
        where = ""
        for frame in traceback.extract_tb(exc.__traceback__):
            if frame.filename == str(path):
                where = f" (line {frame.lineno})"
        msg = str(exc) if isinstance(exc, ValueError) and str(exc).startswith(str(path)) \
            else f"{path}{where}: {type(exc).__name__}: {exc}"
        try:
            conn.send(("error", msg))
        except Exception:  # noqa: BLE001 - an unpicklable message
            conn.send(("error", f"{path}{where}: {type(exc).__name__}"))
    finally:
        conn.close()


def load_model_file(path, timeout: float | None = MODEL_TIMEOUT, with_setup: bool = False):
    """The user's model file as a model and its cases (:func:`~.model.load_user_model`), run
    in a child process under a time limit.

    Model files are Python and run as Python: nothing in them is sandboxed, so run only files
    you trust. Their failures -- an exception, ``sys.exit``, an import of a missing module, a
    value that is not a sympy object, a duplicate symbol, a state that is also an input, a file
    that loops or sleeps past ``timeout`` seconds -- come back as a :class:`ModelFileError`
    with the model's own message (the command exits with code 3).
    """
    import multiprocessing as mp

    from ..files import read_text

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"model file {path} not found")
    read_text(path, "model file")  # a regular UTF-8 text file, or a FileError naming it
    try:
        ctx = mp.get_context("fork")
    except ValueError:  # pragma: no cover - platforms without fork
        from .model import load_user_model as load

        got = load(path, with_setup=True)
        return got if with_setup else got[:2]
    recv, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(str(path), send), daemon=True)
    proc.start()
    send.close()
    try:
        ready = recv.poll(timeout)
        if not ready:
            raise ModelFileError(f"{path}: the model file did not finish within {timeout:g} s "
                                 "(--model-timeout); does it loop or sleep?")
        try:
            status, payload = recv.recv()
        except EOFError:
            proc.join(5)
            raise ModelFileError(f"{path}: the model file ended its process (exit code "
                                 f"{proc.exitcode}) before defining a model") from None
    finally:
        if proc.is_alive():
            proc.kill()
        proc.join(5)
        recv.close()
    if status != "ok":
        raise ModelFileError(payload)
    return payload if with_setup else payload[:2]
