"""Cooperative cancellation: inside :func:`cooperative`, a first Ctrl-C only sets a flag, and the long loops'
:func:`check` raises :class:`Cancelled` (a :class:`KeyboardInterrupt`) between steps; a second one raises at once.
Outside it, and where SIGINT is ignored (``nohup``), Ctrl-C is Python's default (docs/design.md, "Design choices").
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
    """Make Ctrl-C cooperative for the rest of the process (worker start-up), unless SIGINT is ignored."""
    global _requested
    _requested = False
    if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
        signal.signal(signal.SIGINT, _on_sigint)


@contextmanager
def cooperative() -> Iterator[None]:
    """In the block, Ctrl-C sets the flag (main thread; nesting: no-op); Cancelled at its end if no check saw it."""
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
