"""Run the omniform command line, holding the process still once its run has saved a given
amount of work, for the tests that kill or interrupt a run.

    python held_cli.py MODULE:FUNCTION HOLD_AFTER FLAG_FILE  omniform-arguments...

``MODULE:FUNCTION`` is the run the command calls with a ``progress(done, total)`` callback
(``omniform.campaigns.engine:run_campaign``, ``omniform.campaigns.sweep:run_sweep``). Once
``done >= HOLD_AFTER`` -- that work saved, since both save before they report progress -- the
callback creates ``FLAG_FILE`` and sleeps. A test waits for the flag and then signals a
process whose saved files it knows, at a moment it chooses, instead of racing a run that may
finish (or be in the middle of a write) first on a loaded machine. Everything else is the real
command: its files, its signal handling, its exit code.
"""

import importlib
import sys
import time
from pathlib import Path


def start(argv):
    target, hold_after, flag = argv[0], int(argv[1]), Path(argv[2])
    mod_name, fn_name = target.split(":")
    mod = importlib.import_module(mod_name)
    run = getattr(mod, fn_name)

    def held(*args, progress=None, **kw):
        def step(done, total):
            if progress is not None:
                progress(done, total)
            if done >= hold_after and not flag.exists():
                flag.touch()
                time.sleep(600)

        return run(*args, progress=step, **kw)

    setattr(mod, fn_name, held)
    from omniform.cli import main

    sys.argv = ["omniform", *argv[3:]]
    main()


def _sigint_default():
    """In the child before it starts: Ctrl-C as a terminal delivers it. A process started in
    the background by a shell without job control inherits SIGINT *ignored*, and Python then
    installs no ``KeyboardInterrupt`` handler: an interruption test would wait in vain."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


def held_process(target, hold_after, args, flag, timeout=600, **popen):
    """Start the command ``args`` held after ``hold_after`` units and wait until it holds
    (``timeout`` s: a first run may compile the kernel); returns the ``Popen``."""
    import subprocess

    proc = subprocess.Popen([sys.executable, __file__, target, str(hold_after), str(flag), *args],
                            preexec_fn=_sigint_default, **popen)
    deadline = time.time() + timeout
    while time.time() < deadline and not Path(flag).exists() and proc.poll() is None:
        time.sleep(0.05)
    if not Path(flag).exists() or proc.poll() is not None:
        proc.kill()
        out = proc.communicate()
        raise AssertionError(f"the run did not reach its hold point: {out}")
    return proc


if __name__ == "__main__":
    start(sys.argv[1:])
