"""Recorded (z, a) pairs (JSON Lines or CSV, :func:`~dwl_cli.files.teleop.load_pairs`), imported as they are."""

from __future__ import annotations

import json
from pathlib import Path

from dwl_cli.app.teachers.base import Lesson, Points, Teacher, refuse_source_keys
from dwl_cli.files.teleop import load_pairs


class Pairs(Teacher):
    name = "pairs"

    def sniff(self, path: Path) -> bool:
        """A CSV file, or JSON Lines whose first object has a 'z' field."""
        if path.suffix.lower() == ".csv":
            return True
        try:
            with path.open("rb") as fh:
                for raw in fh:
                    if raw.strip():
                        obj = json.loads(raw)
                        return isinstance(obj, dict) and "z" in obj
        except (OSError, ValueError, RecursionError):
            return False  # the teleop loader reports what is wrong
        return False

    def teach(self, lesson: Lesson) -> tuple[Points, ...]:
        s = lesson.settings
        p = Path(s.teacher_file)  # type: ignore[arg-type]
        refuse_source_keys(lesson, p)
        obs, act = load_pairs(p, lesson.policy, lesson.robot)
        return (Points(s.source, "teacher", f"demonstration from {s.teacher_file}", f"file:{p.name}", obs, act,
                       {"source": s.source, "file": str(s.teacher_file), "points": int(len(obs))}),)


TEACHER = Pairs()
