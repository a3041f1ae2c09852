"""What each command takes: one frozen dataclass per command.

The command line (:mod:`dwl_cli.cli`) builds it from the options, the library call (:mod:`dwl_cli.app`)
takes it, and a Python user or a test constructs it directly.  A field is named as its option
(``--entry-weight`` is ``entry_weight``) and its default is the option's default.  The values are
checked by the command that runs them, each error naming the option.  This module imports only the
standard library, so that the command line reads the fields at start-up.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class LearnerSettings:
    """How the learner weighs its sources: the weight update, its selection and a new source's weight.

    ``eta``, ``select`` and ``gamma`` left at None are the rule's own (:mod:`dwl_cli.core.rules`).
    """

    update: str = "paper"
    eta: float | None = None
    select: str | None = None
    gamma: float | None = None
    entry_weight: str = "mean"


@dataclass(frozen=True)
class PracticeSettings(LearnerSettings):
    """`dwl practice`: ``runs`` practice runs (paper Fig. 1), each committed as it finishes."""

    runs: int = 23
    advisor: str = "scripted"
    judge: str = "expert"
    confirm_source: str = "C"
    advice_source: str = "A"
    seed: int = 0
    lock_timeout: float = 30.0
