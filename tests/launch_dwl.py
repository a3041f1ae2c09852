"""Test-only launcher: ``dwl`` with a crash-test observer on the store's transactions.

    python tests/launch_dwl.py [--pause STAGE:N:MARKER [--hold]] [--slow SECONDS] [--trace FILE] -- DWL-ARGS...

installs an observer as :data:`dwl_cli.store.writer.on_stage` (production never sets it) and then
runs ``dwl DWL-ARGS...`` exactly as ``python -m dwl_cli`` does (:func:`dwl_cli.cli.main`):

* ``--pause STAGE:N:MARKER``: the N-th transaction of this process that reaches STAGE (one of
  :data:`dwl_cli.store.TRANSACTION_STAGES`) creates the file MARKER (holding "<pid> <stage>") and
  sleeps for 60 s, so that a test can kill it exactly there (a first Ctrl-C ends the sleep and
  the transaction goes on, as a commit does under :mod:`dwl_cli.cancel`; with ``--hold`` it does not:
  the file MARKER.interrupted says the Ctrl-C was seen, and a second one raises in the sleep);
* ``--slow SECONDS``: every transaction sleeps that long at ``written``, so that timed kills land in
  a process still at work;
* ``--trace FILE``: every stage reached is appended to FILE as a line (written before the commit goes
  on, so a test that kills the process knows the last stage it reached).

The dwl_cli next to this tests directory is imported, whatever is installed.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dwl_cli import cancel
from dwl_cli.cli import main
from dwl_cli.store import TRANSACTION_STAGES, writer


def observer(pause: str | None, slow: float | None, hold: bool = False, trace: str | None = None):
    """The stage observer the flags ask for."""
    reached: dict[str, int] = {}
    trace_fd = os.open(trace, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644) if trace else None
    want, n, marker = pause.split(":", 2) if pause else (None, 0, "")
    if want is not None and want not in TRANSACTION_STAGES:
        raise SystemExit(f"launch_dwl: --pause: unknown stage {want!r}; expected one of {', '.join(TRANSACTION_STAGES)}")

    def on_stage(stage: str) -> None:
        if trace_fd is not None:
            os.write(trace_fd, f"{stage}\n".encode())
        if slow and stage == "written":  # every commit takes this long
            time.sleep(slow)
        if stage != want:
            return
        reached[stage] = reached.get(stage, 0) + 1
        if reached[stage] == int(n):
            Path(marker).write_text(f"{os.getpid()} {stage}\n")
            deadline, told = time.monotonic() + 60, False
            while time.monotonic() < deadline:
                if cancel.requested() and not told:
                    if not hold:
                        break  # the first Ctrl-C ends the pause, as it would the work the pause stands for
                    Path(marker + ".interrupted").write_text("1\n")  # held: a stuck commit, for a second Ctrl-C
                    told = True
                time.sleep(0.01)

    return on_stage


def launch(argv: list[str]) -> None:
    if "--" not in argv:
        raise SystemExit("launch_dwl: usage: launch_dwl.py [--pause STAGE:N:MARKER [--hold]] [--slow SECONDS] [--trace FILE] "
                         "-- DWL-ARGS...")
    split = argv.index("--")
    parser = argparse.ArgumentParser(prog="launch_dwl.py")
    parser.add_argument("--pause", metavar="STAGE:N:MARKER")
    parser.add_argument("--slow", type=float, metavar="SECONDS")
    parser.add_argument("--hold", action="store_true")
    parser.add_argument("--trace", metavar="FILE")
    flags = parser.parse_args(argv[:split])
    writer.on_stage = observer(flags.pause, flags.slow, flags.hold, flags.trace)
    sys.argv = ["dwl", *argv[split + 1:]]
    main()


if __name__ == "__main__":
    launch(sys.argv[1:])
