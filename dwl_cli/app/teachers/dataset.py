"""A dataset file of a format of :mod:`dwl_cli.formats`, imported as it is: each source it names, its points."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import dwl_cli.formats as formats
from dwl_cli.app.teachers.base import Lesson, Points, Teacher
from dwl_cli.core.models import RobotConfig, TrackConfig
from dwl_cli.core.types import SOURCE_KINDS
from dwl_cli.store.schema import valid_source_name


@dataclass(frozen=True)
class Dataset(Teacher):
    """The teacher of the files of ``format`` (a name of :data:`dwl_cli.formats.REGISTRY`)."""

    format: str
    named: ClassVar[str] = "file"

    @property
    def name(self) -> str:  # type: ignore[override]
        return self.format

    def sniff(self, path: Path) -> bool:
        return formats.REGISTRY[self.format].sniff(path)

    def recorded(self, path: Path, *, track: bool, robot: bool) -> tuple[TrackConfig | None, RobotConfig | None] | None:
        return formats.recorded_env(path, track=track, robot=robot)

    def teach(self, lesson: Lesson) -> tuple[Points, ...]:
        data = formats.read_dataset(Path(lesson.settings.teacher_file), source_keys=lesson.source_keys)  # type: ignore[arg-type]
        formats.check_ranges(data, lesson.policy, lesson.robot)
        return tuple(source_points(data, s, lesson.settings.source) for s in data.sources)


def source_points(data: formats.Imported, s: formats.SourcePoints, default: str) -> Points:
    """Source ``s`` of ``data`` as :class:`Points` (unnamed: ``default``), ``refused`` where its name or kind is bad."""
    name, kind = s.name or default, s.kind or "teacher"
    refused = None
    if s.name is not None and not valid_source_name(s.name):
        refused = (f"{data.path}: source '{s.name}' (from the file's {data.named_by}) "
                   "is not a valid source name; expected 1-64 letters, digits, '-', '_' or '.'.")
    elif kind not in SOURCE_KINDS:
        refused = f"{data.path}: source '{name}': kind '{kind}' is not one of {', '.join(SOURCE_KINDS)}."
    return Points(name, kind, f"imported from {data.format} {data.path}", f"{data.format}:{data.path.name}",
                  s.obs, s.act, {"source": name, "file": str(data.path), "format": data.format,
                                 "episodes": s.episodes, "points": int(len(s.obs))}, refused, s.episodes)
