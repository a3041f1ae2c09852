"""The `dwl` command line: thin typer commands over :mod:`dwl_cli.workflows`.

Data goes to stdout (a table, or JSON Lines with ``--json``); progress and
errors go to stderr.  A :class:`~dwl_cli.errors.DwlError` becomes one line on
stderr and exit code 2 (bad input) or 1 (failed work); Ctrl-C exits 130.
Commands are listed in the order their modules define them.
"""

from __future__ import annotations

import os
import sys

from dwl_cli.cli import data, experiments, interop, maintenance  # noqa: F401  (registers the commands on app)
from dwl_cli.cli.common import app
from dwl_cli.errors import DwlError

__all__ = ["app", "main"]


def main() -> None:
    """Entry point of the `dwl` script."""
    if os.environ.get("DWL_DEBUG"):
        app(prog_name="dwl")
        return
    try:
        app(prog_name="dwl")  # also under `python -m dwl_cli`: usage lines and completion say dwl
    except DwlError as e:  # raised outside a command (e.g. while parsing)
        print(f"dwl: error: {e}", file=sys.stderr)
        sys.exit(e.exit_code)
    except Exception as e:  # noqa: BLE001 - the user sees one line, never a traceback
        print(f"dwl: internal error: {type(e).__name__}: {e} (set DWL_DEBUG=1 for a traceback; please report it)", file=sys.stderr)
        sys.exit(1)
