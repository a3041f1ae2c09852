"""The `dwl` command line: one typer module per command, over the library calls of :mod:`dwl_cli.app`.

:data:`COMMANDS` registers every command, in the order `dwl --help` lists them: a new command is one
module here (defining ``command``, a typer function) and one line in :data:`COMMANDS`.  Data goes to
stdout (a table, or JSON Lines with ``--json``); progress and errors go to stderr.  A
:class:`~dwl_cli.errors.DwlError` becomes one line on stderr and exit code 2 (bad input) or 1 (failed
work); Ctrl-C exits 130.  The command modules import their app module inside ``command``, so that
`dwl --help` imports neither the core nor the store (start-up time).
"""

from __future__ import annotations

import importlib
import os
import sys

from dwl_cli.cli.common import Command, app
from dwl_cli.errors import DwlError

__all__ = ["COMMANDS", "app", "main"]

COMMANDS: tuple[tuple[str, str], ...] = (
    # (command, module of dwl_cli.cli defining it)
    ("demonstrate", "demonstrate"),
    ("info", "info"),
    ("practice", "practice"),
    ("advise", "advise"),
    ("evaluate", "evaluate"),
    ("relearn-weights", "relearn"),
    ("weigh", "weigh"),
    ("reproduce", "reproduce"),
    ("merge", "merge"),
    ("plot", "plot"),
    ("export", "export"),
    ("check", "check"),
)

for _name, _module in COMMANDS:
    app.command(_name, cls=Command)(importlib.import_module(f"{__name__}.{_module}").command)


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
