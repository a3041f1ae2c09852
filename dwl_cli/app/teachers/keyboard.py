"""A person driving one run live in the terminal (:mod:`dwl_cli.app.drive`); its key log is written
before the store, so a run the store cannot take is replayed with ``--teacher-file``."""

from __future__ import annotations

import math
import os
from pathlib import Path

from dwl_cli import cancel
from dwl_cli.app import drive
from dwl_cli.app.common import check_new_file, last_run_id
from dwl_cli.app.settings import DemonstrateSettings
from dwl_cli.app.teachers.base import Lesson, Runs, Teacher
from dwl_cli.core.teachers import Demonstration
from dwl_cli.errors import Aborted, InputError, WorkError
from dwl_cli.files.loaders import load_profile
from dwl_cli.files.teleop import write_teleop_log


class Keyboard(Teacher):
    name = "keyboard"
    named = "keyboard"
    only = ("pace", "log", "speed_step", "turn_step")

    def check(self, settings: DemonstrateSettings, path: Path) -> None:
        s = settings
        if s.teacher_file is not None:
            raise InputError("--teacher keyboard drives live; --teacher-file replays a file. Give one of them.")
        if s.runs != 1 or s.retry_failed:
            raise InputError("--teacher keyboard drives one run at a time; leave out --runs and --retry-failed.")
        if s.pace is not None:
            drive.check_pace(s.pace)
        for name, v in (("--speed-step", s.speed_step), ("--turn-step", s.turn_step)):
            if v is not None and not (math.isfinite(v) and 0 < v <= 10):
                raise InputError(f"{name}: expected a number in (0, 10] (set-point change per key press), got {v}.")
        if s.log is not None:
            check_new_file(Path(s.log), "--log", "a key log", path)

    def teach(self, lesson: Lesson) -> Runs:
        """The run driven and kept, its key log written; :class:`~dwl_cli.errors.Aborted` for one not kept."""
        s, summary = lesson.settings, lesson.summary
        run_index = (last_run_id(summary) if summary else 0) + 1
        out = Path(s.log) if s.log is not None else drive.default_log(lesson.path, run_index)
        if s.log is None:
            check_new_file(out, "--log", "a key log", lesson.path)
        steps = load_profile(s.profile) if s.speed_step is None or s.turn_step is None else None
        ss = s.speed_step if s.speed_step is not None else steps.speed_step  # type: ignore[union-attr]
        ts = s.turn_step if s.turn_step is not None else steps.turn_step  # type: ignore[union-attr]
        title = (f"dwl demonstrate · keyboard · track {lesson.track.name} · run {run_index} · "
                 f"seed {s.seed} · pace {s.pace or 1:g}x")
        view = drive.DriveScreen(lesson.track, lesson.robot, ss, ts, title, s.source)
        kept = drive.drive(view, s.seed, run_index, 1.0 if s.pace is None else s.pace)
        if kept is None:
            raise Aborted(f"demonstration not kept (run {run_index} driven); nothing was stored.")
        if os.path.lexists(out):  # made while the person drove
            raise InputError(f"--log: {out} appeared while you drove; nothing was stored. Move it away and drive again.")
        with cancel.held():  # a Ctrl-C meanwhile names the key log only once it is written
            write_teleop_log(out, kept[1])
            cancel.saying(lambda n: "the demonstration was stored" if n else
                          f"nothing was stored; your key log is {out} (`dwl demonstrate --teacher-file {out}` stores it)")
        demo = kept[0]

        def runs(store: Path, chunk: list[int]) -> list[Demonstration]:
            if chunk != [demo.run_index]:
                raise WorkError(
                    f"{store}: another process added runs while you drove run {demo.run_index}, so it "
                    f"would be run {chunk[0]}, with other noise; nothing was stored. Your key log is {out}: "
                    f"`dwl demonstrate --teacher-file {out}` stores it as the next run (that run's noise).")
            return [demo]

        return Runs(f"keyboard:{out.name}", f"a person at the keyboard (key log {out})", runs, kept=out)


TEACHER = Keyboard()
