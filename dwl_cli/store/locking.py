"""The inter-process lock of a store, and fsync helpers (no HDF5 here).

A writer holds the lock for the whole of a transaction.  The lock is chosen by
the environment variable ``DWL_LOCK``:


* ``flock`` (default): an exclusive ``fcntl.flock`` on ``<store>.lock`` (created if missing, never
  deleted); the kernel releases it if the process dies.
* ``lockfile``: a file ``<store>.lck`` made with ``O_CREAT | O_EXCL`` holding the owner's pid, for
  network file systems where flock is unreliable; removed on release.  A process killed by
  SIGKILL leaves it behind: delete it by hand once no dwl process uses the store.

On a network file system (NFS, Lustre, GPFS) ``flock`` may be local to one
client or unsupported; use ``DWL_LOCK=lockfile`` there, or better, give each
cluster job its own store or shard file and merge them afterwards.  The two
kinds do not see each other: every process writing one store must use the same.

The lock file is opened with ``O_NOFOLLOW`` (and ``O_EXCL`` for ``lockfile``): a symlink planted in
its place is refused, never followed (as root, following it would create or truncate any file), and
so is anything but a regular file there.
"""

from __future__ import annotations

import errno
import fcntl
import os
import stat
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from dwl_cli.errors import InputError, LockTimeout, WorkError
from dwl_cli.io.files import file_kind

_POLL = 0.05


@contextmanager
def store_lock(path: Path, timeout: float) -> Iterator[None]:
    """Hold the store's inter-process lock (``DWL_LOCK`` = flock | lockfile), polling until ``timeout`` s."""
    method = os.environ.get("DWL_LOCK") or "flock"
    if method not in ("flock", "lockfile"):
        raise InputError(f"DWL_LOCK: expected 'flock' or 'lockfile', got {method!r}.")
    lock_path = path.with_name(path.name + (".lock" if method == "flock" else ".lck"))
    fd = -1

    def refuse(e: OSError | None, what: str = "") -> WorkError:
        why = what or (e.strerror if e is not None else "")
        hint = {errno.ELOOP: "it is a symbolic link, which dwl never follows there (it could point anywhere); "
                             "remove it and run again",
                errno.EISDIR: "a directory is in its place; remove it and run again"}.get(
            e.errno if e is not None else errno.EISDIR, "check that the directory exists and is writable; on a "
                                                        "network file system try DWL_LOCK=lockfile")
        if e is None:
            hint = "remove it and run again"
        return WorkError(f"{lock_path}: cannot take the store's lock ({why}); nothing was written. To fix: {hint}.")

    def attempt() -> bool:
        nonlocal fd
        try:
            if method == "lockfile":
                fd = os.open(lock_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644)
                os.write(fd, f"{os.getpid()}\n".encode())
            else:
                if fd < 0:
                    fd = os.open(lock_path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK, 0o666)
                    if not stat.S_ISREG(mode := os.fstat(fd).st_mode):
                        raise refuse(None, f"it is {file_kind(mode)}, not a lock file")
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except FileExistsError:
            if lock_path.is_symlink():  # O_EXCL never follows it; say so rather than wait for it
                raise refuse(OSError(errno.ELOOP, os.strerror(errno.ELOOP))) from None
            try:
                if not stat.S_ISREG(mode := os.lstat(lock_path).st_mode):  # no writer ever releases that
                    raise refuse(None, f"it is {file_kind(mode)}, not a lock file") from None
            except FileNotFoundError:
                pass  # released meanwhile: try again
            return False
        except BlockingIOError:
            return False
        except OSError as e:
            raise refuse(e) from None

    deadline = time.monotonic() + timeout
    try:
        while not attempt():
            if (left := deadline - time.monotonic()) <= 0:
                hint = " If no dwl process uses the store, delete the lock file." if method == "lockfile" else ""
                raise LockTimeout(f"{path}: another dwl process has held the store's lock for more than {timeout:g} s "
                                  f"(lock file {lock_path}). Wait for it to finish or raise --lock-timeout.{hint}")
            time.sleep(min(_POLL, left))
        yield
    finally:
        if fd >= 0:
            if method == "lockfile":
                lock_path.unlink(missing_ok=True)
            os.close(fd)  # releases the flock
