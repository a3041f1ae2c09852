"""The `dwl` script's entry point: a Ctrl-C during start-up is one line on stderr and exit 130, not a traceback."""

from __future__ import annotations

import gc
import sys

from dwl_cli.cancel import BEFORE_WORK


def main() -> None:
    try:
        from dwl_cli.cli import main as run  # lazy: start-up time (a Ctrl-C may land while importing it)

        run()
    except KeyboardInterrupt:
        print(BEFORE_WORK, file=sys.stderr)
        sys.exit(130)
    finally:  # the command's objects (numba's among them) need no collection at exit: the process ends
        gc.freeze()
