"""What each command takes: one frozen dataclass per command.

The command line (:mod:`dwl_cli.cli`) builds it from the options, the library call (:mod:`dwl_cli.app`)
takes it, and a Python user or a test constructs it directly.  A field is named as its option
(``--entry-weight`` is ``entry_weight``) and its default is the option's default.  The values are
checked by the command that runs them, each error naming the option.  This module imports only the
standard library, so that the command line reads the fields at start-up.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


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


@dataclass(frozen=True)
class ReproduceSettings:
    """`dwl reproduce`: the paper's Section V and the ``scenario`` benchmarks, for seeds ``seed .. seed + seeds - 1``.

    ``rules``, ``methods`` and ``teachers`` are comma-separated names (``all``: every rule or method); ``rules``
    left at None is every rule, or for the paper scenario alone ``update`` and the recommended rule.
    """

    seed: int = 0
    seeds: int = 1
    update: str = "paper"
    select: str | None = None
    gamma: float | None = None
    scenario: str = "paper"
    rules: str | None = None
    methods: str | None = None
    force_methods: bool = False
    teachers: str = "expert,novice,sloppy"
    good_teacher: str = "expert"
    scenario_eval_runs: int = 50
    profile: str = "novice"
    track: str = "paper"
    practice_runs: int = 23
    eval_runs: int = 20
    relearn_runs: int = 50
    relearn_repeats: int = 10
    bandwidth: str = "auto"
    error_bars: str = "std"
    workers: int = 1
    scheduler: str | None = None
    shard: str | None = None
    shard_out: Path | None = None
    force: bool = False
