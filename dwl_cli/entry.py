"""The `dwl` script's entry point: a Ctrl-C during start-up is one line on stderr and exit 130, not a traceback.

Start-up (the imports, numba's compiled-code target) makes some 10^5 objects that live as long as the process;
Python's cyclic garbage collector would scan them again and again (a third of a short command's time).  So the
collector is off for the first :data:`SETTLE` seconds, then every object made so far is frozen (``gc.freeze``:
never scanned again, still freed by reference counting) and the collector is back on; the objects left at
exit are frozen too, so the interpreter's last collection does not scan them either.
"""

from __future__ import annotations

import gc
import sys
import threading

from dwl_cli.cancel import BEFORE_WORK

SETTLE = 1.0
"""Seconds of start-up without cyclic garbage collection (what garbage forms meanwhile waits until exit)."""


def settle() -> None:
    """Freeze every object made so far and turn the cyclic garbage collector back on."""
    gc.freeze()
    gc.enable()


def main() -> None:
    gc.disable()
    timer = threading.Timer(SETTLE, settle)
    timer.daemon = True
    timer.start()
    try:
        from dwl_cli.cli import main as run  # lazy: start-up time (a Ctrl-C may land while importing it)

        run()
    except KeyboardInterrupt:
        print(BEFORE_WORK, file=sys.stderr)
        sys.exit(130)
    finally:  # the command's objects (numba's among them) need no collection at exit: the process ends
        timer.cancel()
        gc.freeze()
