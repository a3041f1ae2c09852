"""The seal of a commit: what lets a reader or writer trust a store without checking every run in it.

Every store a commit writes was built from a store that had been checked (every part a writer reads or
extends, checked as it is read, and everything written checked before it is written), so it is sound as
long as nothing but dwl has changed it since.  The seal records which file that is: the committing
writer, still holding the store's lock, writes the identity of the new store file (device, inode, size,
modification and change times, as ``stat`` gives them after the rename) into the lock file
``<store>.lock``.  A reader (and the next writer) compares it with the file
it opened: when they agree, nothing has written to that file since the commit, and the store's summary
is read from its run index (:mod:`dwl_cli.store.index`) without opening every run group; a run's arrays
are checked when that run is read.  When they do not (the store was edited by hand or by another tool,
copied, restored, chmod-ed, written by a dwl before this one, or the seal is missing, torn or damaged),
the store is checked in full, as every store was before: the summary from every run group, checked
against the index, and a writer also checks every point and every run before it yields.

Any write to the file changes its change time (ctime), which no program can set; the writer waits until
the system's coarse clock has passed the new file's ctime before it writes the seal, so that a change
made after the seal cannot carry the same ctime even where the file system keeps timestamps to the
clock's tick.  A file system whose times are whole multiples of 10 ms (FAT, ext3, some NFS servers)
gets no seal: every command there checks the store in full, as before.
A change made by another program *during* a commit (between the rename and the seal) is not detected:
no dwl writer runs then, as they all wait for the lock.  The seal is a cache: losing it costs one full
check, never correctness, so it is written without fsync and a failure to write it is ignored.
"""

from __future__ import annotations

import os
import stat
import time
from pathlib import Path

MAGIC = "dwl-seal 1"
_COARSE = getattr(time, "CLOCK_REALTIME_COARSE", 5 if hasattr(time, "clock_gettime_ns") else None)
"""Linux's CLOCK_REALTIME_COARSE (5), the clock file systems take timestamps from."""
_MAX_WAIT = 0.05
"""The longest a writer waits for the coarse clock to pass the new file's ctime (one tick is 1-10 ms)."""
_COARSE_FS = 10_000_000
"""Times that are whole multiples of this many ns come from a file system too coarse to seal on."""


def seal_path(real: Path) -> Path:
    """Where the seal of the store file ``real`` is kept: its lock file ``<store>.lock``."""
    return real.with_name(real.name + ".lock")


def stamp_of(st: os.stat_result) -> str:
    """The seal's stamp of a file ``stat`` gave as ``st`` (device, inode, size, modification and change times)."""
    return f"{st.st_dev} {st.st_ino} {st.st_size} {st.st_mtime_ns} {st.st_ctime_ns}"


def _line(st: os.stat_result) -> bytes:
    return f"{MAGIC} {stamp_of(st)}\n".encode()


def _now_coarse() -> int:
    if _COARSE is not None:
        try:
            return time.clock_gettime_ns(_COARSE)
        except OSError:
            pass
    return time.time_ns() - 10_000_000  # no coarse clock: assume 10 ms ticks


def wait_past(st: os.stat_result) -> None:
    """Wait (at most :data:`_MAX_WAIT`) until the coarse clock is past ``st``'s change time, so that any later
    change to the file gets a later ctime."""
    deadline = time.monotonic() + _MAX_WAIT
    while _now_coarse() <= st.st_ctime_ns and time.monotonic() < deadline:
        time.sleep(0.0005)


def write_seal(real: Path) -> str | None:
    """Seal the store file ``real`` as it is now (call with the store's lock held, after the rename); the
    seal's stamp of the file (what :func:`stamp_of` gives while nothing writes to it), or None when none
    was written.

    Never raises: a seal that cannot be written (a read-only lock file, a full disk) costs the next
    command a full check, nothing more.
    """
    try:
        st = os.stat(real)
        if st.st_ctime_ns % _COARSE_FS == 0 and st.st_mtime_ns % _COARSE_FS == 0:
            return None  # a file system that keeps times to 10 ms or coarser (FAT, ext3, some NFS servers): no seal
        wait_past(st)
        if stamp_of(os.stat(real)) != stamp_of(st):  # changed while we waited: leave it unsealed
            return None
        fd = os.open(seal_path(real), os.O_WRONLY | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK, 0o666)
        try:
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                return None
            line = _line(st)
            os.ftruncate(fd, 0)
            if os.pwrite(fd, line, 0) != len(line):
                return None
        finally:
            os.close(fd)
        return stamp_of(st)
    except OSError:
        return None



def is_sealed(real: Path, st: os.stat_result) -> bool:
    """Whether the store file ``real``, opened and ``fstat``-ed as ``st``, is the file its last commit sealed."""
    try:
        fd = os.open(seal_path(real), os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError:
        return False
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            return False
        data = os.pread(fd, 256, 0)
    except OSError:
        return False
    finally:
        os.close(fd)
    return data == _line(st)  # a torn, stale or damaged seal differs
