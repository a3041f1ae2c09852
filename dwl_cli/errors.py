"""dwl's errors: each message names the file or option, the field, what was expected and what to do next;
the CLI prints it as one line on stderr and exits with ``exit_code`` (2 bad input, 1 failed work)."""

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
    """Other writers held the store for longer than the timeout; nothing was written (exit 1)."""

    exit_code = 1


class WorkError(DwlError):
    """The work itself failed (exit 1)."""

    exit_code = 1


class Aborted(DwlError):
    """The person at the keyboard stopped the command (q, or a run not kept): nothing was stored (exit 1)."""

    exit_code = 1
