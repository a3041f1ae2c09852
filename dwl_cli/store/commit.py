"""The transaction protocol: how a change becomes the store, all of it or none of it.

Writes happen only inside :func:`transaction`: under an inter-process lock
(:mod:`dwl_cli.store.locking`) the store is copied to a temporary file beside it, changed there
(:class:`~dwl_cli.store.writer.Transaction`), fsynced and ``os.replace``-d over the store, and the
directory is fsynced.  A failed or killed command leaves the old store.  Readers take no lock: they
see the old or the new file, never a half-written one.  A writer killed mid-transaction leaves its
temporary file (``.<store>.XXXXXXXX.tmp``, :func:`temp_files`) behind: readers never look at it,
and the next writer removes it under the lock (any such file then belongs to a writer that is gone).
A transaction checks the summary, every point and every run before it starts, so damage is never
carried into a new version of the store.

The protocol passes five stages (:data:`TRANSACTION_STAGES`); :data:`on_stage`, an observer that
only the crash tests set (``tests/launch_dwl.py``), is called with each.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path

import h5py

from dwl_cli import __version__
from dwl_cli.core.models import PolicyConfig, RobotConfig, TrackConfig, to_json
from dwl_cli.errors import InputError
from dwl_cli.io.files import current_umask, fsync_path
from dwl_cli.store.locking import store_lock
from dwl_cli.store.reader import (
    check_path,
    guard,
    opened,
    points_of,
    run_of,
    summary_of,
)
from dwl_cli.store.schema import FORMAT, GROUPS, SCHEMA_VERSION
from dwl_cli.store.signals import sigint_deferred
from dwl_cli.store.writer import Transaction

TRANSACTION_STAGES = ("locked", "copied", "written", "synced", "replaced")
"""The stages of a transaction, in order: ``locked`` (lock held, no temp file yet), ``copied`` (temp
copy made), ``written`` (changes written, the HDF5 file still open), ``synced`` (temp file closed and
fsynced, not yet renamed), ``replaced`` (renamed over the store, directory not yet fsynced)."""

on_stage: Callable[[str], None] | None = None
"""Called with each stage name of :data:`TRANSACTION_STAGES` as a transaction reaches it, if set.

Production never sets it.  It is the crash tests' hook: their launcher (``tests/launch_dwl.py``) sets
an observer that pauses at a chosen stage (to be killed exactly there) or makes every commit slow.
"""


def _stage(name: str) -> None:
    if on_stage is not None:
        on_stage(name)


def _orphan_pattern(path: Path) -> re.Pattern[str]:
    return re.compile(rf"\.{re.escape(path.name)}\.[a-z0-9_]{{8}}\.tmp")  # the names mkstemp gives


def temp_files(path: Path) -> list[Path]:
    """Temp files a killed writer left beside the store (removed by the next write)."""
    pattern = _orphan_pattern(Path(path))
    return sorted(p for p in Path(path).parent.iterdir() if pattern.fullmatch(p.name))


def _remove_orphans(path: Path) -> None:
    """Delete temp files of writers that died mid-transaction (call with the lock held)."""
    for p in temp_files(path):
        p.unlink(missing_ok=True)


def _init(file: Path, track: TrackConfig, robot: RobotConfig, policy: PolicyConfig) -> None:
    """Write an empty store to ``file``."""
    with h5py.File(file, "w", locking=False) as f:
        f.attrs.update(format=FORMAT, schema_version=SCHEMA_VERSION, dwl_version=__version__,
                       created=datetime.now(timezone.utc).isoformat(timespec="seconds"),
                       track=to_json(track), robot=to_json(robot), policy=to_json(policy))
        for name in GROUPS:
            f.create_group(name)


def _made_meanwhile(path: Path, s, track: TrackConfig, robot: RobotConfig) -> None:
    """The store another process created while this one waited to create it: appending to it is an append
    like any other, refused unless it is for the same track and robot."""
    if to_json(s.track) != to_json(track) or to_json(s.robot) != to_json(robot):
        what = "track" if to_json(s.track) != to_json(track) else "robot"
        raise InputError(f"{path}: another process created this store while this one waited for its lock, for "
                         f"track '{s.track.name}'; this run is for track '{track.name}'"
                         + (" with another robot" if what == "robot" else "")
                         + ". Nothing was written; use another --store for another track or robot.")


@contextmanager
def transaction(path: Path, *, create: tuple[TrackConfig, RobotConfig, PolicyConfig] | None = None,
                lock_timeout: float = 30.0) -> Iterator[Transaction]:
    """Open the store for one atomic change; with ``create``, make it first if it does not exist.

    Everything written through the yielded :class:`Transaction` becomes visible at once when the
    ``with`` block ends normally; an exception leaves the store byte-for-byte as it was.
    """
    path = Path(path)
    if create is None or path.is_dir():
        check_path(path)
    with store_lock(path, lock_timeout):
        exists = path.exists()
        if not exists and create is None:
            check_path(path)  # removed while we waited for the lock
        _stage("locked")
        _remove_orphans(path)
        tmp: Path | None = None
        try:
            with sigint_deferred():  # Ctrl-C cannot fall between making the temp file and naming it in tmp
                fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
                tmp = Path(tmp_name)
                os.close(fd)
            if create is not None and not exists:
                os.chmod(tmp, 0o666 & ~current_umask())  # mkstemp makes it 0600; a new store gets the usual mode
                _init(tmp, *create)
            else:
                shutil.copyfile(path, tmp)
                shutil.copymode(path, tmp)
            _stage("copied")
            with opened(tmp, "r+", path) as f:
                with guard(path):
                    s = summary_of(f, path)  # refuse a damaged store before any work is done: never copy
                    points_of(f, path)  # NaN, infinity or wrong shapes on into a new version
                    for key in f["runs"]:
                        run_of(f, path, int(key))
                if create is not None and exists:
                    _made_meanwhile(path, s, create[0], create[1])
                yield Transaction(f, path, created=create is not None and not exists)
                f.attrs["written_by"] = __version__
                _stage("written")
            fsync_path(tmp, os.O_RDWR)
            _stage("synced")
            os.replace(tmp, path)
            _stage("replaced")
            fsync_path(path.parent, os.O_RDONLY)
        except BaseException:
            if tmp is not None:
                tmp.unlink(missing_ok=True)
            raise
