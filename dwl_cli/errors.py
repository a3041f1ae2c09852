"""One error base for everything a user can get wrong or that can fail.

Every message names the file (or option), the field, what was expected and
what to do next.  The CLI prints ``str(err)`` as one line on stderr and exits
with ``err.exit_code``: 2 for bad input or usage, 1 for work that failed.
"""

from __future__ import annotations


class DwlError(Exception):
    """Base of all dwl errors; ``exit_code`` is what the CLI exits with."""

    exit_code: int = 1

    def __init__(self, message: str) -> None:
        super().__init__(" ".join(str(message).split()))

    @property
    def message(self) -> str:
        return str(self)


class InputError(DwlError):
    """Bad input: a malformed or unknown file, option or value (exit 2)."""

    exit_code = 2


class StoreError(InputError):
    """The store is missing, not a dwl store, of another version or another experiment (exit 2)."""


class LockTimeout(DwlError):
    """Other writers kept committing first for longer than the timeout, so nothing was written (exit 1)."""

    exit_code = 1


class WorkError(DwlError):
    """The work itself failed (exit 1)."""

    exit_code = 1


class Aborted(DwlError):
    """The person at the keyboard stopped the command (q, or a run not kept): nothing was stored (exit 1)."""

    exit_code = 1
