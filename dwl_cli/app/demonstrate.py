"""`dwl demonstrate`: teacher demonstrations into the store (created when absent), from a teacher of
:mod:`dwl_cli.app.teachers`: scripted, a person at the keyboard, a teleop log, recorded pairs, or a
robomimic / Minari file."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dwl_cli import cancel, store
from dwl_cli.app import teachers
from dwl_cli.app.common import (
    Progress,
    check_count,
    check_source_name,
    parse_bandwidth,
    settings_of,
    store_track,
)
from dwl_cli.app.demo_rows import DemoRow, ensure_source, import_points, parse_source_keys
from dwl_cli.app.settings import DemonstrateSettings

if TYPE_CHECKING:
    from dwl_cli.app.env_demonstrate import EnvRow
from dwl_cli.app.teachers import Lesson, Points, Runs
from dwl_cli.core.bandwidth import GRID, CVData, select_bandwidth
from dwl_cli.core.models import BandwidthSelection, PolicyConfig, RobotConfig, TrackConfig
from dwl_cli.core.track import Track
from dwl_cli.core.types import RunTrace
from dwl_cli.core.values import naming
from dwl_cli.errors import DwlError, InputError
from dwl_cli.files.loaders import load_robot

_BATCH = 32


def choose_policy(robot: RobotConfig, fixed: float | None, data: dict[str, CVData]) -> PolicyConfig:
    """The new store's policy: h given (``fixed``) or chosen by cross-validation on ``data``."""
    if fixed is not None:
        return PolicyConfig.for_robot(robot, fixed, BandwidthSelection(method="fixed"))
    scaling = PolicyConfig.for_robot(robot, GRID[0])
    with naming({"bandwidth": "--bandwidth"}):
        h, how = select_bandwidth(data, scaling, (robot.v_max, robot.omega_max))
    return PolicyConfig.for_robot(robot, h, how)


@dataclass(frozen=True)
class NewStore:
    """The store to create: its track, robot and first policy; h (None: cross-validated on the points
    recorded); ``asked``: --robot or --bandwidth given (they apply to a new store only)."""

    track: TrackConfig
    robot: RobotConfig
    policy: PolicyConfig
    bandwidth: float | None
    asked: bool


@cancel.cooperative()  # Ctrl-C stops between runs and steps (dwl_cli.cancel)
def demonstrate(path: Path, settings: DemonstrateSettings | None = None, /, *, progress: Progress | None = None,
                **options: Any) -> list[DemoRow] | list[EnvRow]:
    """Record demonstrations as source ``settings.source`` in the store at ``path`` (created when absent).

    ``settings``: a :class:`DemonstrateSettings`, or its fields as keyword ``options``; ``progress(kept, runs)``.
    Run ``i`` of the store draws its noise from (``seed``, ``i``); up to ``retry_failed`` failed runs are
    stored as discarded and redone.  A new store's h is ``bandwidth`` or cross-validated on the points recorded.
    """
    s = settings_of(DemonstrateSettings, settings, options)
    cancel.saying(lambda n: "the demonstrations were stored" if n else "nothing was stored")
    if s.teacher_file is not None:
        from dwl_cli.app.env_import import env_import, foreign_file  # lazy: start-up time (gymnasium)

        if foreign_file(s):
            return env_import(path, s, progress)
    if s.env is not None or s.teacher.startswith(("policy:", "sb3:")):
        if s.env is None:
            raise InputError(f"--teacher {s.teacher}: a policy runs in a Gymnasium env; give --env ID.")
        from dwl_cli.app.env_demonstrate import env_demonstrate  # lazy: start-up time (gymnasium)

        return env_demonstrate(path, s, progress)  # type: ignore[return-value]
    teachers.check(s, path)
    if s.retry_failed < 0:
        raise InputError(f"--retry-failed: expected 0 or more, got {s.retry_failed}.")
    check_source_name(s.source)
    fixed = parse_bandwidth(s.bandwidth)
    asked = s.robot is not None or s.bandwidth is not None
    check_count(s.runs, "--runs")
    summary, track_cfg = store_track(path, s.track)
    if summary is not None and asked:
        raise InputError(f"{path}: --robot and --bandwidth only apply when a store is created; this one exists.")
    keys = parse_source_keys(s.source_keys)
    if keys is not None and s.teacher_file is None:  # the keyboard and the scripted teacher read no file
        raise InputError("--source-keys: only applies to a robomimic file given as --teacher-file.")
    teacher = recorded = None  # a new store from a robomimic or Minari file takes the track and robot it records
    if summary is None and s.teacher_file is not None and (s.track is None or s.robot is None):
        teacher = teachers.pick(s)
        recorded = teacher.recorded(Path(s.teacher_file), track=s.track is None, robot=s.robot is None)
    if recorded is not None and recorded[0] is not None:
        track_cfg = recorded[0]
    robot = summary.robot if summary else (recorded[1] if recorded and recorded[1] else load_robot(s.robot))
    # a new store's h is chosen once its data are in (inside the transaction: never visible before)
    policy = summary.policy if summary else PolicyConfig.for_robot(robot, fixed or GRID[0])
    lesson = Lesson(s, path, summary, Track(track_cfg), robot, policy, keys)
    taught = (teacher or teachers.pick(s)).teach(lesson)
    new = None if summary else NewStore(track_cfg, robot, policy, fixed, asked)
    try:
        return _commit(path, lesson, taught, new, progress)
    except DwlError as e:
        kept = taught.kept if isinstance(taught, Runs) else None
        if kept is not None and str(kept) not in str(e):  # the drive is not lost: its key log is written
            e.args = (f"{e} Your drive's key log is {kept}; `dwl demonstrate --teacher-file {kept}` replays it.",)
        raise


def _commit(path: Path, lesson: Lesson, taught: Runs | tuple[Points, ...], new: NewStore | None,
            progress: Progress | None) -> list[DemoRow]:
    """The demonstrations recorded in one transaction (the store created as ``new`` if absent); every point
    added is also in ``recorded``, for a new store's h."""
    def change(tx: store.Transaction) -> list[DemoRow]:
        recorded: dict[str, list[CVData]] = {}
        if new is not None and not tx.created and new.asked:
            raise InputError(f"{path}: another process created this store meanwhile; "
                             "--robot and --bandwidth only apply when a store is created. Nothing was written.")
        if isinstance(taught, Runs):
            rows = _record_runs(tx, lesson, taught, recorded, progress)
        else:
            rows = import_points(tx, taught, recorded, progress)
        if tx.created:  # a store another process made meanwhile keeps its own h
            data = {k: CVData(np.concatenate([d.obs for d in v]), np.concatenate([d.act for d in v]),
                              None if v[0].runs is None else np.concatenate([d.runs for d in v]),
                              None if v[0].steps is None else np.concatenate([d.steps for d in v]))
                    for k, v in recorded.items()}
            tx.set_policy(choose_policy(new.robot, new.bandwidth, data))  # type: ignore[union-attr]
        return rows

    create = None if new is None else (new.track, new.robot, new.policy)
    return store.transaction(path, change, create=create, timeout=lesson.settings.lock_timeout)


def _record_runs(tx: store.Transaction, lesson: Lesson, taught: Runs, recorded: dict[str, list[CVData]],
                 progress: Progress | None) -> list[DemoRow]:
    s, rows = lesson.settings, []
    ensure_source(tx, s.source, "teacher", taught.description)
    next_index = tx.next_run_id()
    kept, retries = 0, s.retry_failed
    if progress:
        progress(0, s.runs)
    while kept < s.runs:
        cancel.check()
        chunk = list(range(next_index, next_index + min(_BATCH, s.runs - kept)))
        next_index += len(chunk)
        for d in taught.drive(tx.summary.path, chunk):
            ep = d.episode
            discard = ep.outcome != "success" and retries > 0
            retries -= discard
            trace = RunTrace(
                kind="demonstration", episode=ep, seed=s.seed, run_index=d.run_index, track=lesson.track.name,
                source=s.source, driver=taught.driver, keys=d.keys, extra={"discarded": "retried"} if discard else {},
            )
            run_id = tx.add_run(trace)
            if not discard:
                tx.add_points(s.source, ep.obs, ep.act, run_id=run_id, steps=np.arange(ep.steps))
                recorded.setdefault(s.source, []).append(
                    CVData(ep.obs, ep.act, np.full(ep.steps, run_id, np.int64), np.arange(ep.steps)))
                kept += 1
            rows.append(DemoRow(run_id, s.source, taught.driver, ep.outcome, 1, ep.steps, 0 if discard else ep.steps,
                                ep.distance, ep.mean_speed, ep.reward))
            if progress:
                progress(kept, s.runs)
    return rows


