"""The teachers of `dwl demonstrate`, by name: the registry :data:`TEACHERS`.

To add one, write a module here with one :class:`~dwl_cli.app.teachers.base.Teacher` object, which turns a
``Lesson`` into ``Runs`` or ``Points``, and add it to the import and the tuple below.  A ``--teacher-file``
is read by the first teacher in the tuple that sniffs it.
"""

from __future__ import annotations

from pathlib import Path

from dwl_cli.app.settings import DemonstrateSettings
from dwl_cli.app.teachers import keyboard, lerobot, minari, pairs, robomimic, scripted, teleop
from dwl_cli.app.teachers.base import FILE, Lesson, Points, Runs, Teacher
from dwl_cli.errors import InputError

TEACHERS: dict[str, Teacher] = {t.name: t for t in (scripted.TEACHER, keyboard.TEACHER, robomimic.TEACHER,
                                                    lerobot.TEACHER, minari.TEACHER, pairs.TEACHER, teleop.TEACHER)}

CHOICES: tuple[str, ...] = tuple(dict.fromkeys(t.named for t in TEACHERS.values()))
"""``--teacher``'s values: scripted, keyboard, file."""

__all__ = ["CHOICES", "FILE", "TEACHERS", "Lesson", "Points", "Runs", "Teacher", "check", "pick"]


def check(s: DemonstrateSettings, path: Path) -> None:
    """Refuse ``s.teacher`` unknown, another teacher's options, or what the teacher it names refuses."""
    if s.teacher not in CHOICES:
        raise InputError(f"--teacher: expected one of {', '.join(CHOICES)}, got '{s.teacher}'.")
    for t in TEACHERS.values():
        given = [f"--{o.replace('_', '-')}" for o in t.only if getattr(s, o) is not None]
        if given and t.named != s.teacher:
            raise InputError(f"{', '.join(given)}: only apply with --teacher {t.named}.")
    for t in TEACHERS.values():
        if t.named == s.teacher:
            t.check(s, path)


def pick(s: DemonstrateSettings) -> Teacher:
    """The teacher of ``s``: the first file teacher that sniffs ``--teacher-file``, else the one ``--teacher`` names."""
    if s.teacher_file is not None:
        p = Path(s.teacher_file)
        return next(t for t in TEACHERS.values() if t.sniff(p))
    t = next((t for t in TEACHERS.values() if t.named == s.teacher != FILE), None)
    if t is None:
        raise InputError(f"--teacher {s.teacher} needs --teacher-file PATH.")
    return t
