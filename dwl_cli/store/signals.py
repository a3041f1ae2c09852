"""Holding Ctrl-C (SIGINT) for a block of a transaction, so that it cannot fall between two steps
that must happen together (making the temp file and naming it for the cleanup)."""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def sigint_deferred() -> Iterator[None]:
    """Hold Ctrl-C (SIGINT) for the block and deliver it when the block ends (main thread only).

    A handler swap, not a signal mask: a SIGINT that the interpreter has already caught but not
    yet acted on is then held too.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    before = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, before if before is not None else signal.SIG_DFL)
        if caught and callable(before):
            before(signal.SIGINT, None)  # the default handler raises KeyboardInterrupt here
