"""The transaction protocol: how a change becomes the store, all of it or none of it.

Writes happen only inside :func:`transaction`: under an inter-process lock
(:mod:`dwl_cli.store.locking`) the store is opened through an :class:`~dwl_cli.store.overlay.Overlay`
(HDF5 reads the store file; its writes are kept in memory, as the pages they change) and changed there
(:class:`~dwl_cli.store.writer.Transaction`).  The changed pages then become the store in one of two ways:

* **in place** (:mod:`dwl_cli.store.journal`), where no reader has the store open and the file system
  is local: the old bytes of the pages go into a journal, fsynced; the pages are written into the store
  file, fsynced; the journal is removed.  A writer killed in between leaves the journal, and whoever
  opens the store next puts the old bytes back.  Readers hold a shared ``flock`` on the store file, and
  the commit an exclusive one, taken without waiting: it never patches a file a reader has open.
* **by copying**, where a reader has it open (or ``DWL_COMMIT=copy``, a network file system,
  ``DWL_LOCK=lockfile``): a temp file beside the store is made a copy of it
  (:class:`~dwl_cli.store.overlay.Copier`: the file system's clone where it has one, else a copy in the
  kernel; begun on a thread at the start of the transaction when a reader is there then) and fsynced;
  the changed pages are written over the copy, which is fsynced again and ``os.replace``-d over the
  store, and the directory is fsynced.  The store file itself is not written: its readers read on.

Either way a failed or killed command leaves the old store, and a reader sees the old or the new
version, never a half-written one.  The last step seals the new file (:mod:`dwl_cli.store.seal`).

A writer killed mid-transaction leaves its temporary file (``.<store>.XXXXXXXX.tmp``,
:func:`temp_files`) behind: readers never look at it, and the next writer removes it under the lock
(any such file then belongs to a writer that is gone; anything else under such a name is refused,
never deleted).

**What a transaction checks.**  A store its last commit sealed (nothing has written to the file since)
was sound when it was written, so a transaction checks what it reads and extends: the root, the
sources' attributes and layouts and the run index before it yields, the points, runs and records it
reads as it reads them, and everything it writes before it is written.  Any other store (edited by
hand or by another tool, copied, of version 1) is checked in full before the transaction yields, as
before: the summary from every run group (and the index against them), every point and every run, so
damage is never carried into a new version of the store.  A version-1 store gets its run index there
and becomes version 2.  A commit therefore costs what it reads and writes, plus (when it copies) the copy of the
file, which costs nothing where the file system clones and is otherwise made while the transaction works.

**Faults.**  HDF5 itself never writes to the disk: when a disk fills under it, HDF5 fails to close
the file and may crash the process (SIGSEGV), so the store's new version is made in memory and
written with plain ``os.write`` (a new store: its whole image; an existing one: the changed pages).
Before the lock is taken, a store path that exists and is not a
regular file (``/dev/null``, a FIFO) is refused, and so are a read-only store and a read-only
directory.  Before any work, the store's directory must have :data:`SPACE_MARGIN` free, and, for a
commit that will copy, the store's size too; before the changes are written, what they add (the journal
and the growth in place; a commit in place that finds a reader at its end copies then, and a disk that
cannot hold the copy refuses it there, with the store as it was).  Every OSError on the way (a
full disk, an immutable file, a failed fsync) is one :class:`~dwl_cli.errors.WorkError` line (exit 1),
and the store is as it was.

**Symlinks.**  A store path that is a symlink is written through: the lock, the temp file and the
rename are those of the link's target, so the link stays a link to the new version, as git and SQLite
users expect (``os.replace`` on the link itself would turn it into a regular file and part the two
paths silently).

The protocol passes six stages (:data:`TRANSACTION_STAGES`; a commit that copies skips ``journaled``); :data:`on_stage`, an observer that
only the crash tests set (``tests/launch_dwl.py``), is called with each.
"""

from __future__ import annotations

import io
import os
import re
import stat
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path

import h5py

from dwl_cli import __version__
from dwl_cli.core.models import PolicyConfig, RobotConfig, TrackConfig, to_json
from dwl_cli.errors import InputError, StoreError, WorkError
from dwl_cli.io.files import (
    check_space,
    current_umask,
    discard,
    file_kind,
    sync_directory,
    temp_beside,
    write_all,
    write_failed,
)
from dwl_cli.store import index, journal
from dwl_cli.store.locking import store_lock
from dwl_cli.store.overlay import Copier, Overlay, patch, release
from dwl_cli.store.access import check_path, damaged, guard, opened, trusted, version_of
from dwl_cli.store.reader import RunSummary, check_points, run_of, summary_of
from dwl_cli.store.schema import FORMAT, GROUPS, SCHEMA_VERSION, number_key
from dwl_cli.store.seal import stamp_of, write_seal
from dwl_cli.store.signals import sigint_deferred
from dwl_cli.store.values import attributes
from dwl_cli.store.writer import Transaction

SPACE_MARGIN = 4 * 2**20
"""Free space a transaction needs before it starts (4 MiB; beyond the store's size for one that will copy
the store): a disk that cannot hold the store's new version is refused before any work is done."""

TRANSACTION_STAGES = ("locked", "copied", "written", "journaled", "synced", "replaced")
"""The stages of a transaction, in order: ``locked`` (lock held, no temp file yet), ``copied`` (the store
opened; when copying, the temp file made and its copy of the store begun), ``written`` (changes made, the
HDF5 file still open), ``journaled`` (in place only: the journal written and fsynced, the store not yet
touched), ``synced`` (the new version written and fsynced: the temp file, not yet renamed; in place, the
store file itself, its journal not yet removed), ``replaced`` (renamed over the store, directory not yet
fsynced, not yet sealed; in place, the journal removed and the directory fsynced, not yet sealed)."""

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
    """Temp files a killed writer left beside the store (removed by the next write); for a symlinked
    store, beside its target."""
    real = _real_path(Path(path))
    pattern = _orphan_pattern(real)
    return sorted(p for p in real.parent.iterdir() if pattern.fullmatch(p.name))


def _remove_orphans(path: Path, shown: Path) -> None:
    """Delete temp files of writers that died mid-transaction (call with the lock held); something else
    under such a name (a directory, a symlink) is not dwl's to delete, and is refused."""
    for p in temp_files(path):
        try:
            st = os.lstat(p)
            if not stat.S_ISREG(st.st_mode):
                raise WorkError(f"{shown}: {p} has the name of a dwl temp file but is {file_kind(st.st_mode)}; dwl "
                                "deletes only its own temp files, so nothing was written. Move or remove it and run again.")
            p.unlink()
        except FileNotFoundError:
            continue
        except OSError as e:
            raise write_failed(shown, e, "the store (removing a killed writer's temp file)") from None


def _init(file: Path | io.BytesIO, track: TrackConfig, robot: RobotConfig, policy: PolicyConfig) -> None:
    """Write an empty store to ``file`` (a path, or an in-memory image)."""
    with h5py.File(file, "w", locking=False) as f:
        f.attrs.update(format=FORMAT, schema_version=SCHEMA_VERSION, dwl_version=__version__,
                       created=datetime.now(timezone.utc).isoformat(timespec="seconds"),
                       track=to_json(track), robot=to_json(robot), policy=to_json(policy))
        for name in GROUPS:
            f.create_group(name)
        index.create(f, [])


def _migrate(f: h5py.File, path: Path) -> None:
    """Make a version-1 store (checked in full) version 2: its run groups' attributes move to the run index."""
    keys = sorted(f["runs"])
    if keys != [number_key(i) for i in range(1, len(keys) + 1)]:
        raise damaged(path, f"/runs: numbered {keys[:3]}...{keys[-3:]}, expected 1, 2, ... without gaps")
    rows = []
    for key in keys:
        g = f["runs"][key]
        rows.append(index.row_text(attributes(g)))
        for name in list(g.attrs):
            del g.attrs[name]
    index.create(f, rows)
    f.attrs["schema_version"] = SCHEMA_VERSION


def _check_in_full(f: h5py.File, path: Path) -> None:
    """What a transaction checks of a store it cannot trust, beyond the summary: every point and every run."""
    check_points(f, path)
    for key in f["runs"]:
        run_of(f, path, int(key))


def _made_meanwhile(path: Path, s, track: TrackConfig, robot: RobotConfig) -> None:
    """The store another process created while this one waited to create it: appending to it is an append
    like any other, refused unless it is for the same track and robot."""
    if to_json(s.track) != to_json(track) or to_json(s.robot) != to_json(robot):
        what = "track" if to_json(s.track) != to_json(track) else "robot"
        raise InputError(f"{path}: another process created this store while this one waited for its lock, for "
                         f"track '{s.track.name}'; this run is for track '{track.name}'"
                         + (" with another robot" if what == "robot" else "")
                         + ". Nothing was written; use another --store for another track or robot.")


def _real_path(path: Path) -> Path:
    """Where the store's bytes live: ``path`` with every symlink resolved, so that a transaction writes
    through a symlinked store to its target (locks it, puts its temp file beside it and replaces it),
    as git and SQLite do, and the link stays a link.  (A symlinked directory on the way needs nothing:
    the temp file is made in the same directory either way.)"""
    return Path(os.path.realpath(path)) if path.is_symlink() else path


def _read_only(p: Path) -> bool:
    """Whether ``p`` may not be written: no write permission for this process (also a read-only mount
    or an immutable file), or no write bit at all (so a store made read-only with ``chmod a-w`` is kept
    read-only even for root, who has every permission)."""
    return not os.access(p, os.W_OK) or not os.stat(p).st_mode & 0o222


def _check_writable(path: Path, real: Path, exists: bool) -> None:
    """Refuse, before any lock or temp file is made, a store path that is not a regular file, a
    read-only store and a read-only directory (each one line naming what to do)."""
    if exists:
        st = os.stat(real)
        if not stat.S_ISREG(st.st_mode):
            raise StoreError(f"{path}: is {file_kind(st.st_mode)}, not a dwl store file; nothing was written. "
                             "Pass the store file with --store.")
        if _read_only(real):
            mode = stat.filemode(st.st_mode)
            why = (f"mode {mode}" if not st.st_mode & 0o222 else
                   f"not writable by this user (mode {mode}), immutable (lsattr) or on a read-only file system")
            raise WorkError(f"{path}: the store is read-only ({why}{'' if real == path else f'; the file {real}'}); "
                            "nothing was written. Make it writable (chmod u+w) to change it, or copy it; reading it "
                            "works as it is.")
    parent = real.parent
    if not parent.is_dir():
        raise StoreError(f"{path}: the directory {parent} does not exist; create it first or pass another --store.")
    if _read_only(parent):
        raise WorkError(f"{path}: the store's directory {parent} is read-only; dwl writes the store's lock and each "
                        "new version of the store beside it, so nothing was written. Make the directory writable, "
                        "or copy the store to a writable directory.")


_runs_sealed_here: dict[Path, tuple[str, tuple[RunSummary, ...]]] = {}
"""The runs of the store file this process's last commit to it sealed, with the seal's stamp: the next
transaction of this process on a file still of that stamp (nothing has written to it since) takes them
instead of parsing the run index again (`dwl practice --runs N` commits N times)."""
_RUNS_KEPT = 4
"""Stores whose runs :data:`_runs_sealed_here` keeps (the latest committed to)."""


def _remember(real: Path, stamp: str | None, tx: Transaction) -> None:
    """Keep the runs of the commit just sealed as ``stamp`` (forget the file's when it was not sealed)."""
    _runs_sealed_here.pop(real, None)
    if stamp is not None and tx.runs is not None:
        _runs_sealed_here[real] = (stamp, tx.runs)
        while len(_runs_sealed_here) > _RUNS_KEPT:  # a process that writes many stores keeps the last few
            del _runs_sealed_here[next(iter(_runs_sealed_here))]


def _temp_file(real: Path, shown: Path) -> tuple[int, Path]:
    """A new temp file beside the store (Ctrl-C cannot fall between making it and naming it)."""
    with sigint_deferred():
        try:
            return temp_beside(real)
        except OSError as e:
            raise write_failed(shown, e, "the store's temp file") from None


def _write_image(path: Path, fd: int, tmp: Path, image: memoryview, mode: int) -> None:
    """Write the finished store image into the temp file ``tmp`` (open as ``fd``), fsync it and give it
    ``mode``; a full disk is refused before a byte is written, when the file system says so."""
    check_space(tmp.parent, image.nbytes, path, "the store's new version")
    write_all(fd, image)
    os.fsync(fd)
    os.fchmod(fd, mode)


def remove(path: Path, *, lock_timeout: float = 30.0) -> None:
    """Delete the store at ``path`` (`dwl reproduce --force`) under its lock, so that no transaction of
    another process is cut short; a symlinked store loses its link, not the link's target.  An OSError
    is one :class:`WorkError` line."""
    path = Path(path)
    check_path(path)
    real = _real_path(path)
    _check_writable(path, real, True)
    with store_lock(real, lock_timeout):
        journal.recover(real, path)
        with opened(real, "r", path):  # a dwl store (its signature, format and version): nothing else is deleted
            pass
        _remove_orphans(real, path)
        try:
            path.unlink()
        except FileNotFoundError:
            return
        except OSError as e:
            raise write_failed(path, e, "the store (removing it)") from None
        sync_directory(path.parent, path, "the store's removal")


@contextmanager
def transaction(path: Path, *, create: tuple[TrackConfig, RobotConfig, PolicyConfig] | None = None,
                lock_timeout: float = 30.0) -> Iterator[Transaction]:
    """Open the store for one atomic change; with ``create``, make it first if it does not exist.

    Everything written through the yielded :class:`Transaction` becomes visible at once when the
    ``with`` block ends normally; an exception leaves the store byte-for-byte as it was.  The
    change is made in memory, over the store file opened read-only (HDF5 never writes to the disk
    itself: when a disk fills under it, HDF5 fails to close the file and may crash the process); the
    changed pages are then written into the store file under a rollback journal, or, when a reader
    has the store open, over a temp file's copy of it, which is fsynced and renamed over the store
    (see the module docstring); then the store is sealed.  Any OSError on the way (a full disk, a read-only or
    immutable file or directory) is one :class:`WorkError` line, and the store is as it was.
    """
    path = Path(path)
    if create is None or path.is_dir():
        check_path(path)
    real = _real_path(path)
    _check_writable(path, real, real.exists())
    with store_lock(real, lock_timeout):
        exists = real.exists()
        if not exists and create is None:
            check_path(path)  # removed while we waited for the lock
        if exists:
            _check_writable(path, real, True)  # replaced while we waited
        _stage("locked")
        _remove_orphans(real, path)
        journal.recover(real, path)  # a killed writer's change made in place: undone first
        tmp: Path | None = None
        fd = base = -1
        copier: Copier | None = None
        try:
            st = None
            if create is not None and not exists:
                check_space(real.parent, SPACE_MARGIN, path, "the store's new version")
                mode = 0o666 & ~current_umask()  # mkstemp makes it 0600; a new store gets the usual mode
                fd, tmp = _temp_file(real, path)
                image: io.BytesIO | Overlay = io.BytesIO()
                _init(image, *create)
            else:
                mode = stat.S_IMODE(os.stat(real).st_mode)
                with opened(real, "r", path):  # the signature, the format and the schema version
                    pass
                try:
                    base = os.open(real, os.O_RDONLY | os.O_CLOEXEC)
                    st = os.fstat(base)
                except OSError as e:
                    raise StoreError(f"{path}: cannot be read ({e.strerror}).") from None
                image = Overlay(base, st.st_size)
                in_place = journal.in_place_allowed(real) and journal.unread(base)
                # in place, a commit writes its journal and what it adds; copying, a copy of the store too
                check_space(real.parent, (0 if in_place else st.st_size) + SPACE_MARGIN, path, "the store's new version")
                if not in_place:  # a reader: copy, beside the work
                    fd, tmp = _temp_file(real, path)
                    copier = Copier(fd, base, st.st_size)
            _stage("copied")
            with guard(path):
                f = h5py.File(image, "r+", locking=False)
            with f:
                with guard(path):
                    sealed = trusted(f, real, st)
                    known = _runs_sealed_here.get(real) if sealed else None  # this process's last commit sealed it
                    runs = known[1] if known is not None and st is not None and known[0] == stamp_of(st) else None
                    s = summary_of(f, path, runs, sealed=sealed)  # refuse a damaged store before any work is done:
                    if not sealed:  # never copy NaN, infinity or wrong shapes on into a new version
                        _check_in_full(f, path)
                        if version_of(f) < SCHEMA_VERSION:
                            _migrate(f, path)
                if create is not None and exists:
                    _made_meanwhile(path, s, create[0], create[1])
                tx = Transaction(f, path, created=create is not None and not exists, runs=s.runs)
                yield tx
                f.attrs["written_by"] = __version__
                _stage("written")
            if isinstance(image, Overlay) and copier is None:
                if journal.commit(real, base, image, path, _stage):
                    os.close(base)
                    base = -1
                    _remember(real, write_seal(real), tx)
                    return
                fd, tmp = _temp_file(real, path)  # a reader opened the store meanwhile: copy it now
                copier = Copier(fd, base, image.base_size)
            try:
                if isinstance(image, Overlay):
                    assert copier is not None
                    copier.wait()
                    copier = None
                    check_space(tmp.parent, image.size - image.kept + image.changed_bytes, path,
                                "the store's new version")
                    patch(fd, image)
                    os.fsync(fd)
                    os.fchmod(fd, mode)
                else:
                    _write_image(path, fd, tmp, image.getbuffer(), mode)
            except OSError as e:
                raise write_failed(path, e, "the store's new version") from None
            finally:
                if copier is not None:
                    copier.cancel()  # interrupted while waiting for it: it must not write into a closed fd
                os.close(fd)
                fd = -1
            del image
            _stage("synced")
            try:
                os.replace(tmp, real)
            except OSError as e:
                raise write_failed(path, e, "the store's new version") from None
            tmp = None
            if base >= 0:  # the old version's last name is gone: freeing its blocks is the last close's work,
                release(base)  # which need not hold up the commit
                base = -1
            _stage("replaced")
            sync_directory(real.parent, path, "the store's new version")
            _remember(real, write_seal(real), tx)
        except BaseException:
            if copier is not None:
                copier.cancel()  # before its descriptors are closed
            if fd >= 0:
                os.close(fd)
            if base >= 0:
                os.close(base)
            if tmp is not None:
                discard(tmp)
            raise
