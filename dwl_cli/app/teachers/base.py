"""What a teacher of `dwl demonstrate` is (:class:`Teacher`), what it is given and what it gives."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from dwl_cli import store
from dwl_cli.app.settings import DemonstrateSettings
from dwl_cli.core.models import PolicyConfig, RobotConfig, TrackConfig
from dwl_cli.core.teachers import Demonstration
from dwl_cli.core.track import Track
from dwl_cli.errors import InputError

FILE = "file"
"""The ``--teacher`` of every file teacher: the one whose ``sniff`` takes ``--teacher-file`` reads it."""


@dataclass(frozen=True)
class Lesson:
    """What a teacher is given: the command's settings, the store (``summary`` None: a new one) and its world."""

    settings: DemonstrateSettings
    path: Path
    summary: store.StoreSummary | None
    track: Track
    robot: RobotConfig
    policy: PolicyConfig
    source_keys: tuple[str, ...] | None


@dataclass(frozen=True)
class Runs:
    """Demonstration runs stored as source ``--source``: ``drive(store, run_indices)`` gives one
    :class:`Demonstration` per index; ``kept``: a file that holds them already (named in an error)."""

    driver: str
    description: str
    drive: Callable[[Path, list[int]], list[Demonstration]]
    kept: Path | None = None


@dataclass(frozen=True)
class Points:
    """One source's points imported as they are: obs (n, 5), act (n, 2) float64; ``record`` is the
    store's "import" record; ``refused``: why the source cannot be stored (raised when it is reached);
    ``episodes``: how many the file holds for it (None: it records none)."""

    source: str
    kind: str
    description: str
    driver: str
    obs: np.ndarray
    act: np.ndarray
    record: dict[str, Any] = field(default_factory=dict)
    refused: str | None = None
    episodes: int | None = None


class Teacher:
    """A teacher: ``name`` (its key), ``named`` (the ``--teacher`` that picks it), ``only`` (the settings no
    other teacher takes); ``check`` its settings before the store is read, ``sniff`` a ``--teacher-file``
    (file teachers), ``recorded``: the track and robot the file records, ``teach``: runs or points."""

    name: ClassVar[str]
    named: ClassVar[str] = FILE
    only: ClassVar[tuple[str, ...]] = ()

    def check(self, settings: DemonstrateSettings, path: Path) -> None:
        return None

    def sniff(self, path: Path) -> bool:
        return False

    def recorded(self, path: Path, *, track: bool, robot: bool) -> tuple[TrackConfig | None, RobotConfig | None] | None:
        return None

    def teach(self, lesson: Lesson) -> Runs | tuple[Points, ...]:
        raise NotImplementedError


def refuse_source_keys(lesson: Lesson, path: Path) -> None:
    """``--source-keys`` given for a file that is not a robomimic file: refused."""
    if lesson.source_keys is not None:
        raise InputError(f"--source-keys: only applies to a robomimic file; {path} is not one.")
