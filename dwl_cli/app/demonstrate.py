"""`dwl demonstrate`: teacher demonstrations into the store (scripted, a person at the keyboard, a teleop
log, recorded pairs, or a robomimic / Minari file), created when absent."""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, get_args

import numpy as np

from dwl_cli import cancel, store
from dwl_cli.app import drive
from dwl_cli.app.common import (
    AUTO,
    parse_bandwidth,
    Progress,
    check_count,
    check_new_file,
    check_source_name,
    last_run_id,
    store_track,
)
from dwl_cli.core.bandwidth import GRID, CVData, select_bandwidth
from dwl_cli.core.models import BandwidthSelection, PolicyConfig, RobotConfig
from dwl_cli.core.teachers import Demonstration, TeleopLog, demonstrate_scripted, replay_teleop
from dwl_cli.core.track import Track
from dwl_cli.core.types import SOURCE_KINDS, RunTrace
from dwl_cli.core.values import naming
from dwl_cli.errors import Aborted, DwlError, InputError, WorkError
import dwl_cli.formats as formats
from dwl_cli.files.loaders import load_profile, load_robot
from dwl_cli.files.teleop import load_pairs, load_teleop_log, write_teleop_log
from dwl_cli.store.schema import valid_source_name

Teacher = Literal["scripted", "keyboard", "file"]
TEACHERS: tuple[str, ...] = get_args(Teacher)
"""``--teacher``: the scripted teleoperating teacher, a person driving live in the terminal
(:mod:`dwl_cli.app.drive`), or a file (``--teacher-file``)."""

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
class DemoRow:
    """One line of `dwl demonstrate` output."""

    run: int | None
    source: str
    driver: str
    outcome: str
    steps: int
    points: int
    distance: float
    mean_speed: float
    reward: float


def _ensure_source(tx: store.Transaction, name: str, kind: str, description: str) -> None:
    current = {s.name: s for s in tx.summary.sources}
    if name in current:
        if current[name].kind != kind:
            raise InputError(
                f"--source: source '{name}' in the store is of kind '{current[name].kind}', not '{kind}'. "
                "Pick another source name."
            )
        return
    others = [s.log_weight for s in current.values() if s.n_points > 0]
    tx.add_source(name, kind, description, log_weight=float(np.mean(others)) if others else 0.0)


@cancel.cooperative()  # Ctrl-C stops between runs and steps (dwl_cli.cancel)
def demonstrate(
    path: Path,
    *,
    source: str = "T",
    teacher: Teacher = "scripted",
    profile: str = "novice",
    teacher_file: Path | None = None,
    runs: int = 1,
    track: str | None = None,
    seed: int = 0,
    robot_file: str | None = None,
    bandwidth: str | float | None = None,
    retry_failed: int = 0,
    source_keys: str | None = None,
    lock_timeout: float = 30.0,
    progress: Progress | None = None,
    pace: float | None = None,
    log: Path | None = None,
    speed_step: float | None = None,
    turn_step: float | None = None,
) -> list[DemoRow]:
    """Record demonstrations as source ``source`` in the store at ``path`` (created when absent).

    Scripted: ``runs`` runs of the teacher ``profile``.  File: a teleop log
    (replayed ``runs`` times, each with its own noise) or recorded (z, a) pairs
    (imported once, as they are).  Run ``i`` of the store draws its noise from
    (``seed``, ``i``).  With ``retry_failed`` R, up to R runs that fail are
    stored as discarded (their points are not added) and replaced by a new run,
    as a teacher redoes a demonstration that went off the track.

    ``bandwidth`` (a new store only): a number, or None / "auto" for h by cross-validation on the
    points this call records (:mod:`dwl_cli.core.bandwidth`), recorded in the store's policy.

    Keyboard (:mod:`dwl_cli.app.drive`): one run driven live in the terminal at ``pace`` (default 1,
    real time), with the press steps ``speed_step`` and ``turn_step`` (default: the ``profile``'s).  Only
    a run the person keeps is stored, after its key log is written to ``log`` (default
    :func:`~dwl_cli.app.drive.default_log`), the teleop log that ``teacher_file`` replays as the same run.
    The store is not locked while the person drives.

    ``source_keys`` (a robomimic file only): "K1,K2", the filter keys that name sources (default:
    every key but the train/valid splits; see :mod:`dwl_cli.formats.robomimic`).  A new store
    made from a robomimic or Minari file takes the track and robot it records, unless ``track`` /
    ``robot_file`` are given.
    """
    if teacher not in TEACHERS:
        raise InputError(f"--teacher: expected one of {', '.join(TEACHERS)}, got '{teacher}'.")
    live = _check_keyboard(path, teacher, teacher_file, runs, retry_failed, pace, log, speed_step, turn_step)
    if retry_failed < 0:
        raise InputError(f"--retry-failed: expected 0 or more, got {retry_failed}.")
    check_source_name(source)
    fixed = parse_bandwidth(bandwidth)
    check_count(runs, "--runs")
    summary, track_cfg = store_track(path, track)
    if summary is not None and (robot_file is not None or bandwidth is not None):
        raise InputError(f"{path}: --robot and --bandwidth only apply when a store is created; this one exists.")
    keys = parse_source_keys(source_keys)
    if keys is not None and teacher_file is None:  # the keyboard and the scripted teacher read no file
        raise InputError("--source-keys: only applies to a robomimic file given as --teacher-file.")
    recorded = None  # a new store from a robomimic or Minari file takes the track and robot the file records
    if (summary is None and teacher_file is not None and (track is None or robot_file is None)
            and formats.detect(Path(teacher_file)) is not None):
        recorded = formats.recorded_env(Path(teacher_file), track=track is None, robot=robot_file is None)
    if recorded is not None and recorded[0] is not None:
        track_cfg = recorded[0]
    robot = summary.robot if summary else (recorded[1] if recorded and recorded[1] else load_robot(robot_file))
    # a new store's h is chosen once its data are in (inside the transaction: never visible before)
    policy = summary.policy if summary else PolicyConfig.for_robot(robot, fixed or GRID[0])
    geometry = Track(track_cfg)
    if live:
        kind, loaded = "keyboard", _drive(path, summary, geometry, robot, profile, seed, pace, log, speed_step, turn_step,
                                          source)
        teacher_file = loaded[2]
    else:
        kind, loaded = _load_teacher(teacher, profile, teacher_file, policy, robot, keys)
    create = None if summary else (track_cfg, robot, policy)
    try:
        return _commit(path, create, lock_timeout, kind, loaded, source, profile, teacher_file, runs, seed,
                       retry_failed, geometry, robot, track_cfg.name, robot_file, bandwidth, fixed, progress)
    except DwlError as e:
        if live and str(teacher_file) not in str(e):  # the drive is not lost: its key log is written
            e.args = (f"{e} Your drive's key log is {teacher_file}; `dwl demonstrate --teacher-file {teacher_file}` "
                      "replays it.",)
        raise


def _commit(path: Path, create, lock_timeout: float, kind: str, loaded, source: str, profile: str,
            teacher_file: Path | None, runs: int, seed: int, retry_failed: int, geometry: Track, robot: RobotConfig,
            track_name: str, robot_file: str | None, bandwidth: str | float | None, fixed: float | None,
            progress: Progress | None) -> list[DemoRow]:
    """The demonstrations recorded in one transaction (the store created with ``create`` if absent)."""
    def change(tx: store.Transaction) -> list[DemoRow]:
        rows: list[DemoRow] = []
        recorded_points: dict[str, list[CVData]] = {}
        if create is not None and not tx.created and (robot_file is not None or bandwidth is not None):
            raise InputError(f"{path}: another process created this store meanwhile; "
                             "--robot and --bandwidth only apply when a store is created. Nothing was written.")
        rows += _record(tx, kind, loaded, source, profile, teacher_file, runs, seed, retry_failed, geometry, robot,
                        track_name, recorded_points, progress)
        if tx.created:  # a store another process made meanwhile keeps its own h
            data = {k: CVData(np.concatenate([d.obs for d in v]), np.concatenate([d.act for d in v]),
                              None if v[0].runs is None else np.concatenate([d.runs for d in v]),
                              None if v[0].steps is None else np.concatenate([d.steps for d in v]))
                    for k, v in recorded_points.items()}
            tx.set_policy(choose_policy(robot, fixed, data))
        return rows

    return store.transaction(path, change, create=create, timeout=lock_timeout)


def _record(tx: store.Transaction, kind: str, loaded, source: str, profile: str, teacher_file: Path | None, runs: int,
            seed: int, retry_failed: int, geometry: Track, robot: RobotConfig, track_name: str,
            recorded: dict[str, list[CVData]], progress: Progress | None) -> list[DemoRow]:
    """Record the demonstrations into ``tx``; every point added is also appended to ``recorded``."""
    rows: list[DemoRow] = []
    if kind == "dataset":
        rows += _import_dataset(tx, loaded, source, recorded)
        if progress:
            progress(1, 1)
        return rows
    _ensure_source(tx, source, "teacher", _describe(kind, profile, teacher_file))
    if kind == "pairs":
        obs, act = loaded
        tx.add_points(source, obs, act)
        recorded.setdefault(source, []).append(CVData(obs, act))
        tx.put_record("import", {"source": source, "file": str(teacher_file), "points": int(len(obs))})
        rows.append(DemoRow(None, source, f"file:{teacher_file.name}", "imported", 0, len(obs), 0.0, 0.0, 0.0))
        if progress:
            progress(1, 1)
        return rows
    next_index = tx.next_run_id()
    kept, retries = 0, retry_failed
    if progress:
        progress(0, runs)
    while kept < runs:
        cancel.check()
        chunk = list(range(next_index, next_index + min(_BATCH, runs - kept)))
        next_index += len(chunk)
        if kind == "scripted":
            demos = demonstrate_scripted(loaded, geometry, robot, seed, chunk)
            driver = f"scripted:{loaded.name}"
        elif kind == "keyboard":
            if chunk != [loaded[0].run_index]:
                raise WorkError(
                    f"{tx.summary.path}: another process added runs while you drove run {loaded[0].run_index}, so it "
                    f"would be run {chunk[0]}, with other noise; nothing was stored. Your key log is {teacher_file}: "
                    f"`dwl demonstrate --teacher-file {teacher_file}` stores it as the next run (that run's noise).")
            demos = [loaded[0]]
            driver = f"keyboard:{teacher_file.name}"
        else:
            demos = [replay_teleop(loaded, geometry, robot, seed, i) for i in chunk]
            driver = f"teleop:{teacher_file.name}"
        for d in demos:
            ep = d.episode
            discard = ep.outcome != "success" and retries > 0
            retries -= discard
            trace = RunTrace(
                kind="demonstration", episode=ep, seed=seed, run_index=d.run_index, track=track_name,
                source=source, driver=driver, keys=d.keys, extra={"discarded": "retried"} if discard else {},
            )
            run_id = tx.add_run(trace)
            if not discard:
                tx.add_points(source, ep.obs, ep.act, run_id=run_id, steps=np.arange(ep.steps))
                recorded.setdefault(source, []).append(
                    CVData(ep.obs, ep.act, np.full(ep.steps, run_id, np.int64), np.arange(ep.steps)))
                kept += 1
            rows.append(DemoRow(run_id, source, driver, ep.outcome, ep.steps, 0 if discard else ep.steps,
                                ep.distance, ep.mean_speed, ep.reward))
            if progress:
                progress(kept, runs)
    return rows


def _import_dataset(tx: store.Transaction, data: formats.Imported, default: str,
                    recorded: dict[str, list[CVData]]) -> list[DemoRow]:
    """Add a robomimic file's or Minari dataset's points, each to the source the file names."""
    rows = []
    for s in data.sources:
        name, kind = s.name or default, s.kind or "teacher"
        if s.name is not None and not valid_source_name(s.name):
            raise InputError(f"{data.path}: source '{s.name}' (from the file's {data.named_by}) "
                             "is not a valid source name; expected 1-64 letters, digits, '-', '_' or '.'.")
        if kind not in SOURCE_KINDS:
            raise InputError(f"{data.path}: source '{name}': kind '{kind}' is not one of {', '.join(SOURCE_KINDS)}.")
        _ensure_source(tx, name, kind, f"imported from {data.format} {data.path}")
        tx.add_points(name, s.obs, s.act)
        recorded.setdefault(name, []).append(CVData(s.obs, s.act))  # no run labels: +-1 step in file order
        tx.put_record("import", {"source": name, "file": str(data.path), "format": data.format,
                                 "episodes": s.episodes, "points": int(len(s.obs))})
        rows.append(DemoRow(None, name, f"{data.format}:{data.path.name}", "imported", 0, len(s.obs), 0.0, 0.0, 0.0))
    return rows


def _describe(kind: str, profile: str, teacher_file: Path | None) -> str:
    if kind == "scripted":
        return f"scripted teleoperating teacher, profile {profile}"
    if kind == "keyboard":
        return f"a person at the keyboard (key log {teacher_file})"
    return f"demonstration from {teacher_file}"


def _check_keyboard(path: Path, teacher: str, teacher_file: Path | None, runs: int, retry_failed: int,
                    pace: float | None, log: Path | None, speed_step: float | None, turn_step: float | None) -> bool:
    """Whether the keyboard teacher drives, refusing its options without it and its bad values with it."""
    if teacher != "keyboard":
        given = [o for o, v in (("--pace", pace), ("--log", log), ("--speed-step", speed_step),
                                ("--turn-step", turn_step)) if v is not None]
        if given:
            raise InputError(f"{', '.join(given)}: only apply with --teacher keyboard.")
        return False
    if teacher_file is not None:
        raise InputError("--teacher keyboard drives live; --teacher-file replays a file. Give one of them.")
    if runs != 1 or retry_failed:
        raise InputError("--teacher keyboard drives one run at a time; leave out --runs and --retry-failed.")
    if pace is not None:
        drive.check_pace(pace)
    for name, v in (("--speed-step", speed_step), ("--turn-step", turn_step)):
        if v is not None and not (math.isfinite(v) and 0 < v <= 10):
            raise InputError(f"{name}: expected a number in (0, 10] (set-point change per key press), got {v}.")
    if log is not None:
        check_new_file(Path(log), "--log", "a key log", path)
    return True


def _drive(path: Path, summary: store.StoreSummary | None, geometry: Track, robot: RobotConfig, profile: str, seed: int,
           pace: float | None, log: Path | None, speed_step: float | None, turn_step: float | None, source: str,
           ) -> tuple[Demonstration, TeleopLog, Path]:
    """A run driven live and kept, its key log written (before the store is: a store that cannot be written
    then leaves the log to replay); :class:`~dwl_cli.errors.Aborted` for one aborted or not kept."""
    run_index = (last_run_id(summary) if summary else 0) + 1
    out = Path(log) if log is not None else drive.default_log(path, run_index)
    if log is None:
        check_new_file(out, "--log", "a key log", path)
    steps = load_profile(profile) if speed_step is None or turn_step is None else None
    ss = speed_step if speed_step is not None else steps.speed_step  # type: ignore[union-attr]
    ts = turn_step if turn_step is not None else steps.turn_step  # type: ignore[union-attr]
    title = (f"dwl demonstrate · keyboard · track {geometry.name} · run {run_index} · "
             f"seed {seed} · pace {pace or 1:g}x")
    kept = drive.drive(geometry, robot, seed, run_index, ss, ts, 1.0 if pace is None else pace, title, source)
    if kept is None:
        raise Aborted(f"demonstration not kept (run {run_index} driven); nothing was stored.")
    if os.path.lexists(out):  # made while the person drove
        raise InputError(f"--log: {out} appeared while you drove; nothing was stored. Move it away and drive again.")
    write_teleop_log(out, kept[1])
    return kept[0], kept[1], out


def parse_source_keys(value: str | None) -> tuple[str, ...] | None:
    """``--source-keys K1,K2`` -> ("K1", "K2"); None when not given."""
    if value is None:
        return None
    keys = tuple(k.strip() for k in value.split(",") if k.strip())
    if not keys:
        raise InputError(f"--source-keys: expected filter keys separated by commas (e.g. expert,novice), got '{value}'.")
    return keys


def _load_teacher(teacher: str, profile: str, teacher_file: Path | None, policy: PolicyConfig, robot: RobotConfig,
                  source_keys: tuple[str, ...] | None = None):
    """('scripted', TeacherProfile) | ('teleop', TeleopLog) | ('pairs', (obs, act)) | ('dataset', Imported)."""
    if teacher_file is None:
        if teacher != "scripted":
            raise InputError("--teacher file needs --teacher-file PATH.")
        return "scripted", load_profile(profile)
    p = Path(teacher_file)
    if formats.detect(p) is not None:
        data = formats.read_dataset(p, source_keys=source_keys)
        formats.check_ranges(data, policy, robot)
        return "dataset", data
    if source_keys is not None:
        raise InputError(f"--source-keys: only applies to a robomimic file; {p} is not one.")
    if p.suffix.lower() == ".csv":
        return "pairs", load_pairs(p, policy, robot)
    if _looks_like_pairs(p):
        return "pairs", load_pairs(p, policy, robot)
    return "teleop", load_teleop_log(p)


def _looks_like_pairs(p: Path) -> bool:
    """A JSON Lines file whose first object has a 'z' field holds recorded pairs."""
    try:
        with p.open("rb") as fh:
            for raw in fh:
                if raw.strip():
                    obj = json.loads(raw)
                    return isinstance(obj, dict) and "z" in obj
    except (OSError, ValueError, RecursionError):
        return False  # the teleop loader reports what is wrong
    return False
