"""Cooperative cancellation: inside :func:`cooperative`, a first Ctrl-C sets a flag and raises :class:`Cancelled`
(a :class:`KeyboardInterrupt`) at once, unless it lands inside :func:`held` (a commit): then the long loops'
:func:`check` raises it after the block.  A Ctrl-C raised where exceptions are ignored (a weakref callback) leaves
the flag set, so the next check raises it.  A second Ctrl-C raises at once.  Outside :func:`cooperative`, and where
SIGINT is ignored (``nohup``), Ctrl-C is Python's default (docs/design.md, "Design choices").

What a Ctrl-C leaves on disk is said by :func:`interrupted`: the command's :func:`saying` of the number of
commits it made (:func:`committed`, counted inside the commit's :func:`held` block, so the count is never off).
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import FrameType


BEFORE_WORK = "dwl: interrupted before any work was done."
"""What the command line says for a Ctrl-C that lands before a command runs (while starting up or parsing)."""
NOTHING = "nothing was written"
"""What a Ctrl-C leaves when a command has committed nothing yet (every command's default :func:`saying`)."""


class Cancelled(KeyboardInterrupt):
    """Raised by :func:`check` after a Ctrl-C inside :func:`cooperative`."""


_requested = False
_held = 0
_worker = False  # a worker process (install): a first Ctrl-C only sets the flag, its loops check it
_depth = 0
_commits = 0


def _commits_kept(n: int) -> str:
    return NOTHING if n == 0 else f"its {n} commit{'s were' if n != 1 else ' was'} kept"


_say: Callable[[int], str] = _commits_kept


def saying(say: Callable[[int], str]) -> None:
    """Set what a Ctrl-C from now on leaves on disk: ``say(commits made)`` ("the 3 finished runs were kept").
    Ignored inside a nested :func:`cooperative` block: the outer command (`dwl reproduce`) says it."""
    global _say
    if _depth <= 1:
        _say = say


def committed() -> None:
    """Count one commit of the command (call it inside the commit's :func:`held` block, after it is made)."""
    global _commits
    _commits += 1


def started() -> None:
    """A command starts: no commits yet, and the default :func:`saying`."""
    global _commits
    _commits = 0
    saying(_commits_kept)


_told = False


def interrupted(before_work: bool = False) -> str:
    """The command line's one line for a Ctrl-C: :data:`BEFORE_WORK`, or what the command left on disk; noted
    as said (:func:`told`)."""
    global _told
    _told = True
    return BEFORE_WORK if before_work else f"dwl: interrupted; {_say(_commits)}."


def told() -> bool:
    """Whether the command line has said a Ctrl-C's line (else the exit says :data:`BEFORE_WORK`)."""
    return _told


@contextmanager
def held() -> Iterator[None]:
    """In the block (a commit and its count), a first cooperative Ctrl-C waits for the next :func:`check`."""
    global _held
    _held += 1
    try:
        yield
    finally:
        _held -= 1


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
    if not _held and not _worker:
        raise Cancelled


def install() -> None:
    """Make Ctrl-C cooperative for the rest of the process (worker start-up), unless SIGINT is ignored: a first
    one only sets the flag, which the worker's loops check (it never raises while the worker waits for work)."""
    global _requested, _worker
    _requested, _worker = False, True
    if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
        signal.signal(signal.SIGINT, _on_sigint)


@contextmanager
def cooperative() -> Iterator[None]:
    """In the block, Ctrl-C sets the flag (main thread; nesting: no-op); Cancelled at its end if no check saw it."""
    global _requested, _depth
    current = signal.getsignal(signal.SIGINT) if threading.current_thread() is threading.main_thread() else None
    _depth += 1
    try:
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
    finally:
        _depth -= 1
