"""Errors about values: a :class:`BadValue` names the value ("eta", "update rule"), never an option;
the layer that knows the option restates it (:meth:`BadValue.named`, :func:`naming`)."""

from __future__ import annotations

from contextlib import contextmanager
from typing import Iterable, Iterator, Mapping

from dwl_cli.errors import InputError


class BadValue(InputError):
    """A value the core refuses: ``subject`` (what the value is), ``problem`` (what was expected, what came)."""

    def __init__(self, subject: str, problem: str) -> None:
        self.subject, self.problem = subject, problem
        super().__init__(f"{subject}: {problem}")

    def __reduce__(self):  # pickles across worker processes with its fields
        return (type(self), (self.subject, self.problem))

    def named(self, option: str) -> InputError:
        return InputError(f"{option}: {self.problem}")


@contextmanager
def naming(options: Mapping[str, str]) -> Iterator[None]:
    """Restate a :class:`BadValue` raised inside for its option, if its subject is in ``options``."""
    try:
        yield
    except BadValue as e:
        if e.subject not in options:
            raise
        raise e.named(options[e.subject]) from None


def listing(items: Iterable[object], most: int = 10) -> str:
    """Items for a one-line message: ``1, 2, 3`` or, past ``most``, ``1, 2, ..., 10 and 999990 more``."""
    items = list(items)
    shown = ", ".join(map(str, items[:most]))
    return shown if len(items) <= most else f"{shown} and {len(items) - most} more"
