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
"""

from __future__ import annotations

import fcntl
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from dwl_cli.errors import InputError, LockTimeout, StoreError

_POLL = 0.05


@contextmanager
def store_lock(path: Path, timeout: float) -> Iterator[None]:
    """Hold the store's inter-process lock (``DWL_LOCK`` = flock | lockfile), polling until ``timeout`` s."""
    method = os.environ.get("DWL_LOCK") or "flock"
    if method not in ("flock", "lockfile"):
        raise InputError(f"DWL_LOCK: expected 'flock' or 'lockfile', got {method!r}.")
    lock_path = path.with_name(path.name + (".lock" if method == "flock" else ".lck"))
    fd = -1

    def attempt() -> bool:
        nonlocal fd
        try:
            if method == "lockfile":
                fd = os.open(lock_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
                os.write(fd, f"{os.getpid()}\n".encode())
            else:
                fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o666) if fd < 0 else fd
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except (FileExistsError, BlockingIOError):
            return False
        except OSError as e:
            raise StoreError(f"{lock_path}: cannot take the store's lock ({e.strerror}). Check that the directory "
                             "exists and is writable; on a network file system try DWL_LOCK=lockfile.") from None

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
