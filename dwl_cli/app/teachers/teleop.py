"""A teleop key log (JSON Lines, :func:`~dwl_cli.files.teleop.load_teleop_log`), replayed once per run."""

from __future__ import annotations

from pathlib import Path

from dwl_cli.app.teachers.base import Lesson, Runs, Teacher, refuse_source_keys
from dwl_cli.core.teachers import replay_teleop
from dwl_cli.files.teleop import load_teleop_log


class Teleop(Teacher):
    name = "teleop"

    def sniff(self, path: Path) -> bool:
        return True  # asked last: any other file

    def teach(self, lesson: Lesson) -> Runs:
        s = lesson.settings
        p = Path(s.teacher_file)  # type: ignore[arg-type]
        refuse_source_keys(lesson, p)
        log = load_teleop_log(p)
        return Runs(f"teleop:{p.name}", f"demonstration from {s.teacher_file}",
                    lambda _, chunk: [replay_teleop(log, lesson.track, lesson.robot, s.seed, i) for i in chunk])


TEACHER = Teleop()
