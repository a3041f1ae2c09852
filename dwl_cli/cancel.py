"""Cooperative cancellation: a Ctrl-C (SIGINT) sets a flag that the long loops check between runs and steps.

Inside :func:`cooperative` (practice, demonstrate, evaluate, relearn-weights and reproduce run their
work there) the first SIGINT raises nothing where it lands: it only sets a flag.  The simulator's step
loop (:func:`dwl_cli.core.sim.simulate`), the commands' run loops and the wait for worker processes
call :func:`check`, which raises :class:`Cancelled` once the flag is set.  So a Ctrl-C is never lost in
a place that swallows exceptions (an h5py weakref callback prints "Exception ignored in ..." and
carries on), and never cuts a store's commit in half: a run being committed is committed, the run
being computed is dropped with its transaction, and the command stops.  A second Ctrl-C raises
:class:`KeyboardInterrupt` at once, as Python does by default, for a loop that does not check in time.

:class:`Cancelled` is a :class:`KeyboardInterrupt`: everything that cleans up after a Ctrl-C (the
store's transaction, the command line's one line and exit code 130) handles it unchanged.  Outside
:func:`cooperative` (the library called from Python, the short commands) a Ctrl-C is Python's own, and a
process that ignores SIGINT (started by ``nohup`` or as a background job of a shell) goes on ignoring it.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType


BEFORE_WORK = "dwl: interrupted before any work was done."
"""What the command line says for a Ctrl-C that lands before a command runs (while starting up or parsing)."""
WORK_KEPT = "dwl: interrupted; finished work was kept."
"""What the command line says for a Ctrl-C during a command (finished runs are in the store)."""


class Cancelled(KeyboardInterrupt):
    """Raised by :func:`check` after a Ctrl-C inside :func:`cooperative`."""


_requested = False


def requested() -> bool:
    """Whether a Ctrl-C has asked the current :func:`cooperative` block to stop."""
    return _requested


def check() -> None:
    """Raise :class:`Cancelled` if a Ctrl-C has asked to stop (cheap: call it every step)."""
    if _requested:
        raise Cancelled


def _on_sigint(signum: int, frame: FrameType | None) -> None:
    global _requested
    if _requested:  # the second Ctrl-C: stop now, whatever the code is doing
        signal.signal(signal.SIGINT, signal.default_int_handler)
        raise KeyboardInterrupt
    _requested = True


def install() -> None:
    """Make Ctrl-C cooperative for the rest of the process (a worker process's start-up), unless it is ignored."""
    global _requested
    _requested = False
    if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
        signal.signal(signal.SIGINT, _on_sigint)


@contextmanager
def cooperative() -> Iterator[None]:
    """Ctrl-C sets the flag instead of raising, for the block (main thread only; a nested block is the outer one's).

    A block that ends normally after a Ctrl-C that no :func:`check` saw raises :class:`Cancelled` at
    its end: the work finished, and the command still reports the interruption (exit 130).
    """
    global _requested
    current = signal.getsignal(signal.SIGINT) if threading.current_thread() is threading.main_thread() else None
    if current in (None, _on_sigint, signal.SIG_IGN):  # not the main thread; nested; or Ctrl-C ignored (nohup, &)
        yield
        return
    before = signal.signal(signal.SIGINT, _on_sigint)
    _requested = False
    try:
        yield
        check()
    finally:
        _requested = False
        signal.signal(signal.SIGINT, before if before is not None else signal.default_int_handler)
