"""The scripted teleoperating teacher (:class:`~dwl_cli.core.teachers.ScriptedTeacher`) of ``--profile``."""

from __future__ import annotations

from dwl_cli.app.teachers.base import Lesson, Runs, Teacher
from dwl_cli.core.teachers import demonstrate_scripted
from dwl_cli.files.loaders import load_profile


class Scripted(Teacher):
    name = "scripted"
    named = "scripted"

    def teach(self, lesson: Lesson) -> Runs:
        s, profile = lesson.settings, load_profile(lesson.settings.profile)
        return Runs(f"scripted:{profile.name}", f"scripted teleoperating teacher, profile {s.profile}",
                    lambda _, chunk: demonstrate_scripted(profile, lesson.track, lesson.robot, s.seed, chunk))


TEACHER = Scripted()
