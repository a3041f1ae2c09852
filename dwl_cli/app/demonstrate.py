"""`dwl demonstrate`: teacher demonstrations into the store (scripted, a teleop log, recorded pairs, or a
robomimic / Minari file), created when absent."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, get_args

import numpy as np

from dwl_cli import cancel, store
from dwl_cli.app.common import (
    Progress,
    check_count,
    check_source_name,
    store_track,
)
from dwl_cli.core.bandwidth import GRID, CVData, select_bandwidth
from dwl_cli.core.models import BandwidthSelection, PolicyConfig, RobotConfig
from dwl_cli.core.teachers import demonstrate_scripted, replay_teleop
from dwl_cli.core.track import Track
from dwl_cli.core.types import SOURCE_KINDS, RunTrace
from dwl_cli.core.values import naming
from dwl_cli.errors import InputError
from dwl_cli.io import formats
from dwl_cli.io.loaders import load_profile, load_robot
from dwl_cli.io.teleop import load_pairs, load_teleop_log
from dwl_cli.store.schema import valid_source_name

Teacher = Literal["scripted", "file"]
TEACHERS: tuple[str, ...] = get_args(Teacher)
"""``--teacher``: the scripted teleoperating teacher, or a file (``--teacher-file``)."""

_BATCH = 32
AUTO = "auto"
"""``--bandwidth auto``: h by cross-validation on the data the creating command records (the default)."""


def parse_bandwidth(value: str | float | None) -> float | None:
    """``--bandwidth``: None (not given) or "auto" -> None (cross-validation); else a positive finite h <= 100."""
    if value is None or (isinstance(value, str) and value.strip().lower() == AUTO):
        return None
    try:
        h = float(value)
    except (TypeError, ValueError):
        h = math.nan
    if not (math.isfinite(h) and 0 < h <= 100):
        raise InputError(f"--bandwidth: expected 'auto' or a number in (0, 100], got '{value}'.")
    return h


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

    ``source_keys`` (a robomimic file only): "K1,K2", the filter keys that name sources (default:
    every key but the train/valid splits; see :mod:`dwl_cli.io.formats.robomimic`).  A new store
    made from a robomimic or Minari file takes the track and robot it records, unless ``track`` /
    ``robot_file`` are given.
    """
    if teacher not in TEACHERS:
        raise InputError(f"--teacher: expected one of {', '.join(TEACHERS)}, got '{teacher}'.")
    if retry_failed < 0:
        raise InputError(f"--retry-failed: expected 0 or more, got {retry_failed}.")
    check_source_name(source)
    fixed = parse_bandwidth(bandwidth)
    check_count(runs, "--runs")
    summary, track_cfg = store_track(path, track)
    if summary is not None and (robot_file is not None or bandwidth is not None):
        raise InputError(f"{path}: --robot and --bandwidth only apply when a store is created; this one exists.")
    keys = parse_source_keys(source_keys)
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
    kind, loaded = _load_teacher(teacher, profile, teacher_file, policy, robot, keys)
    rows: list[DemoRow] = []
    create = None if summary else (track_cfg, robot, policy)
    recorded_points: dict[str, list[CVData]] = {}
    with store.transaction(path, create=create, lock_timeout=lock_timeout) as tx:
        if create is not None and not tx.created and (robot_file is not None or bandwidth is not None):
            raise InputError(f"{path}: another process created this store while this one waited for its lock; "
                             "--robot and --bandwidth only apply when a store is created. Nothing was written.")
        rows += _record(tx, kind, loaded, source, profile, teacher_file, runs, seed, retry_failed, geometry, robot,
                        track_cfg.name, recorded_points, progress)
        if tx.created:  # a store another process made meanwhile keeps its own h
            data = {k: CVData(np.concatenate([d.obs for d in v]), np.concatenate([d.act for d in v]),
                              None if v[0].runs is None else np.concatenate([d.runs for d in v]),
                              None if v[0].steps is None else np.concatenate([d.steps for d in v]))
                    for k, v in recorded_points.items()}
            tx.set_policy(choose_policy(robot, fixed, data))
    return rows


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
    while kept < runs:
        cancel.check()
        chunk = list(range(next_index, next_index + min(_BATCH, runs - kept)))
        next_index += len(chunk)
        if kind == "scripted":
            demos = demonstrate_scripted(loaded, geometry, robot, seed, chunk)
            driver = f"scripted:{loaded.name}"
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
    return f"demonstration from {teacher_file}"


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
        if source_keys is not None:
            raise InputError("--source-keys: only applies to a robomimic file given as --teacher-file.")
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
