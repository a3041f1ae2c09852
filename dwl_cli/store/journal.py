"""Committing in place with a rollback journal: a commit that costs what it changes (no HDF5 here).

A transaction's changes are pages of the store file (:class:`~dwl_cli.store.overlay.Overlay`).  The
copy protocol (:mod:`dwl_cli.store.commit`) writes them over a copy of the whole file and renames it
over the store: O(the store) per commit where the file system cannot clone (ext4: about 100 ms for a
100 MB store).  Committing in place writes them into the store file itself, as SQLite's rollback
journal does:

1. the writer holds the store's lock (:mod:`dwl_cli.store.locking`) and takes an exclusive
   ``flock`` on the store file itself, without waiting: if any reader has the file open (every dwl
   reader holds a shared ``flock`` on it while it reads, and so does HDF5's own file locking, the
   default of h5py and the HDF5 tools), the commit uses the copy protocol instead, which readers
   never see;
2. the old bytes of every page it will change (and of any tail it cuts off) and the file's old size
   go into the journal ``.<store>.journal`` beside the store, with a BLAKE2b checksum; the journal is
   fsynced, and so is the directory;
3. the pages are written into the store file, which is cut or grown to its new size and fsynced;
4. the journal is removed and the directory fsynced: that is the commit.

A writer killed (or a machine that crashes) between 2 and 4 leaves a *hot* journal.  Whoever opens
the store next puts the old pages back first (:func:`recover`, under the store's lock): the next
writer at the start of its transaction, a reader before it reads (:func:`read_lock`).  A journal cut
short (killed while it was written: its checksum fails) means the store was not touched, and it is
removed.  A reader takes its shared ``flock`` before it opens the file and checks for a journal
under it, so it never reads a file being patched: it waits while a writer writes the pages (a few
milliseconds), and opens the file by its locked descriptor (``/proc/self/fd/N``), so a version
renamed in between is never read unlocked.

**Where.**  In place only with ``flock`` locks (``DWL_LOCK=lockfile`` is for network file systems,
where ``flock`` may be local to one client) and on a local file system (:data:`LOCAL_FILE_SYSTEMS`,
by ``/proc/self/mounts``); elsewhere, and with ``DWL_COMMIT=copy``, every commit copies.
``DWL_COMMIT=in-place`` patches in place wherever ``flock`` locks are used.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import os
import stat
import struct
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from dwl_cli.errors import InputError, LockTimeout, StoreError, WorkError
from dwl_cli.io.files import (
    check_space,
    discard,
    sync_directory,
    write_all,
    write_failed,
)
from dwl_cli.store.locking import store_lock
from dwl_cli.store.overlay import Overlay, patch

MAGIC = b"dwl-journal 1\n\0\0"
_HEAD = struct.Struct("<16sQQQ32s")
"""magic, the store file's old size, the number of entries, the body's length, BLAKE2b-256 of the body."""
_ENTRY = struct.Struct("<QQ")
"""An entry of the body: offset and length, then that many old bytes."""

COMMIT_MODES = ("auto", "copy", "in-place")
LOCAL_FILE_SYSTEMS = frozenset({"ext2", "ext3", "ext4", "xfs", "btrfs", "bcachefs", "f2fs", "jfs", "reiserfs",
                                "nilfs2", "zfs", "tmpfs", "ramfs", "overlay"})
"""File systems where ``flock`` is seen by every process that opens the file: a store on one is committed in
place.  (NFS, Lustre, GPFS, CIFS and FUSE mounts are not: there every commit copies.)"""
_RECOVERY_TIMEOUT = 30.0
"""How long a reader waits for the store's lock to put back the pages of a killed writer."""


@dataclass(frozen=True)
class Journal:
    """The old state of the store file: its size and the old bytes at each (offset, bytes) it changes."""

    old_size: int
    pages: tuple[tuple[int, bytes], ...]


def journal_path(real: Path) -> Path:
    """The journal of the store file ``real``: ``.<store>.journal`` beside it."""
    return real.with_name(f".{real.name}.journal")


def encode(j: Journal) -> bytes:
    body = b"".join(_ENTRY.pack(offset, len(data)) + data for offset, data in j.pages)
    return _HEAD.pack(MAGIC, j.old_size, len(j.pages), len(body), hashlib.blake2b(body, digest_size=32).digest()) + body


def decode(data: bytes) -> Journal | None:
    """The journal in ``data``; None for one cut short or damaged (its writer died before it was whole:
    the store was not touched)."""
    if len(data) < _HEAD.size:
        return None
    magic, old_size, count, length, digest = _HEAD.unpack_from(data)
    body = data[_HEAD.size:]
    if magic != MAGIC or len(body) != length or hashlib.blake2b(body, digest_size=32).digest() != digest:
        return None
    pages, at = [], 0
    try:
        for _ in range(count):
            offset, n = _ENTRY.unpack_from(body, at)
            at += _ENTRY.size
            pages.append((offset, bytes(body[at:at + n])))
            at += n
    except struct.error:
        return None
    return Journal(old_size, tuple(pages)) if at == length else None


# ---------------------------------------------------------------- where a commit may be made in place
def commit_mode() -> str:
    """``DWL_COMMIT``: auto (default), copy or in-place."""
    mode = os.environ.get("DWL_COMMIT") or "auto"
    if mode not in COMMIT_MODES:
        raise InputError(f"DWL_COMMIT: expected one of {', '.join(COMMIT_MODES)}, got {mode!r}.")
    return mode


def _unescape(field: str) -> str:
    return field.replace("\\040", " ").replace("\\011", "\t").replace("\\012", "\n").replace("\\134", "\\")


def file_system(directory: Path) -> str | None:
    """The type of the file system holding ``directory`` (its longest mount point in ``/proc/self/mounts``),
    or None where that cannot be read."""
    try:
        with open("/proc/self/mounts", encoding="utf-8", errors="replace") as fh:
            lines = fh.read().splitlines()
    except OSError:
        return None
    where = os.path.realpath(directory)
    best, kind = -1, None
    for line in lines:
        parts = line.split()
        if len(parts) < 3:
            continue
        mount = _unescape(parts[1])
        if (where == mount or where.startswith(mount.rstrip("/") + "/")) and len(mount) > best:
            best, kind = len(mount), parts[2]
    return kind


def in_place_allowed(real: Path) -> bool:
    """Whether a commit to the store file ``real`` may be made in place (see the module docstring)."""
    mode = commit_mode()
    if mode == "copy" or (os.environ.get("DWL_LOCK") or "flock") != "flock":
        return False
    return mode == "in-place" or file_system(real.parent) in LOCAL_FILE_SYSTEMS


def unread(fd: int) -> bool:
    """Whether no process holds the file of ``fd`` open for reading (no shared ``flock`` on it): the
    exclusive lock taken and at once let go."""
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return False
    fcntl.flock(fd, fcntl.LOCK_UN)
    return True


# ---------------------------------------------------------------- the journal on disk
def read_journal(real: Path) -> tuple[bool, Journal | None]:
    """(whether a journal is there, the journal if it is whole)."""
    try:
        fd = os.open(journal_path(real), os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except FileNotFoundError:
        return False, None
    try:
        chunks = []
        while chunk := os.read(fd, 1 << 24):
            chunks.append(chunk)
    finally:
        os.close(fd)
    return True, decode(b"".join(chunks))


def _journal_of(real: Path, shown: Path) -> tuple[bool, Journal | None]:
    """:func:`read_journal`, an OSError as one StoreError line."""
    try:
        return read_journal(real)
    except OSError as e:
        raise StoreError(f"{shown}: a dwl writer was killed while committing and its journal {journal_path(real)} "
                         f"cannot be read ({e.strerror}); nothing was read. To fix: make it a readable file (or, if no "
                         "dwl process uses the store, remove what is there) and run again.") from None


def _write_journal(real: Path, j: Journal, shown: Path, mode: int) -> None:
    """Write the journal with the store file's ``mode`` (whoever may read the store may put it back), fsync
    it and its directory; on failure remove it (the store is untouched)."""
    where = journal_path(real)
    data = encode(j)
    try:
        check_space(real.parent, len(data), shown, "the store's journal")
        fd = os.open(where, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600)
    except OSError as e:
        raise write_failed(shown, e, "the store's journal") from None
    try:
        try:
            os.fchmod(fd, mode)
            write_all(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)
        sync_directory(real.parent, shown, "the store's journal")
    except BaseException as e:
        discard(where)
        if isinstance(e, OSError):
            raise write_failed(shown, e, "the store's journal") from None
        if isinstance(e, WorkError):
            raise WorkError(f"{shown}: cannot write the store's journal (its directory could not be fsynced); "
                            "nothing was changed. To fix: check the disk and run again.") from None
        raise


def _remove_journal(real: Path, shown: Path) -> None:
    """Remove the journal (the change it guarded is now the store, or has been undone) durably."""
    os.unlink(journal_path(real))
    sync_directory(real.parent, shown, "the store's new version")


def roll_back(fd: int, j: Journal) -> None:
    """Put the old bytes back into the store file ``fd`` (open for writing), cut it to its old size, fsync."""
    for offset, data in j.pages:
        view, at = memoryview(data), offset
        while view:
            n = os.pwrite(fd, view, at)
            view, at = view[n:], at + n
    os.ftruncate(fd, j.old_size)
    os.fsync(fd)


def recover(real: Path, shown: Path) -> bool:
    """With the store's lock held: put back what a killed writer's journal holds and remove it (a journal
    cut short is removed: its store was not touched).  Whether a journal was there."""
    there, j = _journal_of(real, shown)
    if not there:
        return False
    try:
        if j is not None:
            fd = os.open(real, os.O_RDWR | os.O_CLOEXEC)
            try:
                _wait_exclusive(fd, shown)
                roll_back(fd, j)
            finally:
                os.close(fd)
        _remove_journal(real, shown)
    except OSError as e:
        raise StoreError(f"{shown}: a dwl writer was killed while committing; its journal {journal_path(real)} holds "
                         f"the store's last version, which could not be put back ({e.strerror}). Nothing was read; "
                         "run any dwl command on the store as a user who may write it and its directory.") from None
    return True


def _poll(attempt: Callable[[], bool], refusal: str) -> None:
    """Call ``attempt`` until it returns True, every 10 ms; after :data:`_RECOVERY_TIMEOUT` s, a StoreError
    ``refusal``."""
    deadline = time.monotonic() + _RECOVERY_TIMEOUT
    while not attempt():
        if time.monotonic() > deadline:
            raise StoreError(refusal)
        time.sleep(0.01)


def _wait_exclusive(fd: int, shown: Path) -> None:
    def attempt() -> bool:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except BlockingIOError:
            return False

    _poll(attempt, f"{shown}: a dwl writer was killed while committing, and another process has had the store open "
                   f"for more than {_RECOVERY_TIMEOUT:g} s since, so its old version cannot be put back; close that "
                   "process and run again.")


# ---------------------------------------------------------------- reading under a shared lock
@contextmanager
def read_lock(real: Path, shown: Path) -> Iterator[str]:
    """Hold a shared ``flock`` on the store file ``real`` for the block; yields the name to open it by
    (``/proc/self/fd/N``: the file locked, even if another version is renamed over ``real`` meanwhile).

    Waits while a writer patches the file in place; a killed writer's journal is first put back
    (:func:`recover`, under the store's lock).  Where ``flock`` does not work (some network file
    systems: whose writers never commit in place) the file is read unlocked, as before.
    """
    for _ in range(100):
        try:
            fd = os.open(real, os.O_RDONLY | os.O_CLOEXEC)
        except OSError as e:
            raise StoreError(f"{shown}: cannot be read ({e.strerror}).") from None
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_SH)
                locked = True
            except OSError as e:
                if e.errno not in (errno.ENOLCK, errno.EINVAL, errno.EOPNOTSUPP, errno.ENOSYS, errno.EBADF):
                    raise
                locked = False
            if not locked:
                yield str(real)
                return
            st = os.fstat(fd)
            try:
                now = os.stat(real)
            except FileNotFoundError:  # removed meanwhile (`dwl reproduce --force`)
                raise StoreError(f"{shown}: no such store (it was removed while it was being opened).") from None
            if (st.st_dev, st.st_ino) != (now.st_dev, now.st_ino):
                continue  # a new version was renamed in between: read that one
            _, j = _journal_of(real, shown)
            if j is not None:  # under a shared lock, a whole journal is a killed writer's: undo it first
                os.close(fd)
                fd = -1
                _recover_for_reading(real, shown)
                continue
            name = f"/proc/self/fd/{fd}"
            yield name if os.path.exists(name) else str(real)
            return
        finally:
            if fd >= 0:
                os.close(fd)
    raise WorkError(f"{shown}: the store was replaced 100 times while it was being opened; nothing was read. "
                    "Run again.")


def _recover_for_reading(real: Path, shown: Path) -> None:
    """Put back a killed writer's journal for a reader: under the store's lock, taken in short tries while
    the journal is there (a writer that takes the lock first puts it back itself)."""
    def attempt() -> bool:
        if not journal_path(real).exists():
            return True
        try:
            with store_lock(real, 0.05):
                recover(real, shown)
            return True
        except LockTimeout:
            return False

    _poll(attempt, f"{shown}: a dwl writer was killed while committing, and another dwl process has held the "
                   f"store's lock for more than {_RECOVERY_TIMEOUT:g} s since; nothing was read. Run again when it "
                   "has finished.")


# ---------------------------------------------------------------- the commit
def commit(real: Path, base: int, overlay: Overlay, shown: Path, stage: Callable[[str], None]) -> bool:
    """Make the overlay's new version of the store in place (the module docstring's steps 1-4), or return
    False at once, having written nothing, when a reader has the file open.

    ``base``: the store file open read-only, the one the overlay reads.  ``stage`` is called with "journaled"
    (the journal durable, the store untouched), "synced" (the store patched and fsynced, the journal still
    there) and "replaced" (the journal removed: committed).  Any failure after the journal is written puts
    the old bytes back; if even that fails, the journal is left for the next command to put back.
    """
    try:
        fd = os.open(real, os.O_RDWR | os.O_CLOEXEC)
    except OSError as e:
        raise write_failed(shown, e, "the store") from None
    try:
        if os.fstat(fd).st_ino != os.fstat(base).st_ino:
            return False  # not the file the transaction read (cannot happen under the lock)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return False
        old_size = overlay.base_size
        pages = [(offset, os.pread(base, min(len(data), old_size - offset), offset))
                 for offset, data in overlay.changes() if offset < old_size]
        if overlay.kept < old_size:
            pages.append((overlay.kept, os.pread(base, old_size - overlay.kept, overlay.kept)))
        j = Journal(old_size, tuple(pages))
        check_space(real.parent, max(0, overlay.size - old_size) + len(encode(j)), shown, "the store's new version")
        _write_journal(real, j, shown, stat.S_IMODE(os.fstat(base).st_mode) & 0o666)
        stage("journaled")
        try:
            patch(fd, overlay)
            os.fsync(fd)
            stage("synced")
            _remove_journal(real, shown)
        except BaseException as e:
            _undo(fd, real, j, shown, e)
            raise
        stage("replaced")
        return True
    except OSError as e:
        raise write_failed(shown, e, "the store's new version") from None
    finally:
        os.close(fd)  # lets go of the exclusive lock


def _undo(fd: int, real: Path, j: Journal, shown: Path, cause: BaseException) -> None:
    """After a failure between the journal and its removal: the old version back, the journal removed; if
    that fails too, the journal is left (the next command puts it back) and the error says so."""
    if not journal_path(real).exists():
        return  # removed: the change was made (only the directory's fsync failed, which the error says)
    try:
        roll_back(fd, j)
        _remove_journal(real, shown)
    except (OSError, WorkError):
        if isinstance(cause, OSError):
            raise write_failed(shown, cause, "the store's new version",
                               kept=f"the old version is kept in {journal_path(real)}, and the next dwl command on "
                                    "the store puts it back") from None
