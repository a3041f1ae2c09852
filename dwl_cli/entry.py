"""The `dwl` script's entry point: a Ctrl-C during start-up is one line on stderr and exit 130, not a traceback.

Start-up (the imports, numba's compiled-code target) makes some 10^5 objects that live as long as the process;
Python's cyclic garbage collector would scan them again and again (a third of a short command's time).  So the
collector is off for the first :data:`SETTLE` seconds, then every object made so far is frozen (``gc.freeze``:
never scanned again, still freed by reference counting) and the collector is back on; the objects left at
exit are frozen too, so the interpreter's last collection does not scan them either.
"""

from __future__ import annotations

import sys

TYPE_CHECKING = False  # typing's own flag, without importing typing before main's try (start-up time)
if TYPE_CHECKING:
    from collections.abc import Callable
    from types import ModuleType

SETTLE = 1.0
"""Seconds of start-up without cyclic garbage collection (what garbage forms meanwhile waits until exit)."""


def settle() -> None:
    """Freeze every object made so far and turn the cyclic garbage collector back on."""
    import gc  # lazy: start-up time (main imported it)

    gc.freeze()
    gc.enable()


def main() -> None:
    """Run the command line; a Ctrl-C ends the process at once after its one line (:func:`_interrupted`)."""
    timer = None
    try:  # everything inside: a Ctrl-C while this module's own imports run is answered too
        import gc  # lazy: start-up time (a Ctrl-C may land while importing)
        import threading  # lazy: start-up time

        gc.disable()
        timer = threading.Timer(SETTLE, settle)
        timer.daemon = True
        timer.start()
        from dwl_cli.cli import main as run  # lazy: start-up time (a Ctrl-C may land while importing it)

        run()
    except KeyboardInterrupt:
        _interrupted(lambda cancel: cancel.interrupted(before_work=True))
    except SystemExit as e:
        if e.code == 130:  # a Ctrl-C: the command said what it left on disk, or typer exited without a word
            _interrupted(lambda cancel: None if cancel.told() else cancel.interrupted())
        raise
    finally:  # the command's objects (numba's among them) need no collection at exit: the process ends
        _ended(timer)


def _interrupted(line: Callable[[ModuleType], str | None]) -> None:
    """Exit 130 now, after ``line(dwl_cli.cancel)`` unless None: the store is safe (its commits are whole or not
    made), and the interpreter's teardown (numba's, the pools') would delay the answer on a loaded machine."""
    import os  # lazy: start-up time (imported already by Python's start-up)

    try:
        from dwl_cli import cancel  # lazy: start-up time (imported already unless the Ctrl-C landed there)

        said = line(cancel)
        if said is not None:
            print(said, file=sys.stderr)
        for stream in (sys.stdout, sys.stderr):
            stream.flush()
    except BaseException:  # noqa: BLE001 - a closed stream or a second Ctrl-C: exit all the same
        pass
    os._exit(130)


def _ended(timer: object) -> None:
    """The command has ended (its output written): a Ctrl-C no longer interrupts the exit."""
    import gc  # lazy: start-up time (imported already)
    import signal  # lazy: start-up time (imported already)

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if timer is not None:
        timer.cancel()  # type: ignore[attr-defined]
    gc.freeze()
