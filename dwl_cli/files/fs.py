"""File-system plumbing: reading a user's regular files (at most :data:`TEXT_LIMIT` bytes), writing outputs
whole (:func:`publish`), and one WorkError line for an OSError on the way (:func:`write_failed`)."""

from __future__ import annotations

import errno
import os
import stat
import uuid
from contextlib import suppress
from pathlib import Path

from dwl_cli.errors import InputError, WorkError

HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
"""The first eight bytes of an HDF5 file as h5py writes it."""

TEXT_LIMIT = 256 * 2**20
"""The most bytes dwl reads from a text input (TOML, JSON, JSON Lines, CSV)."""


# ---------------------------------------------------------------- reading a user's file
def file_kind(mode: int) -> str:
    """What a file of ``st_mode`` is, in words ('a directory', 'a named pipe (FIFO)', ...)."""
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a named pipe (FIFO)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket"), (stat.S_ISLNK, "a symbolic link")):
        if test(mode):
            return name
    return "not a regular file"


def not_regular(path: Path, mode: int, expected: str) -> InputError:
    return InputError(f"{path}: is {file_kind(mode)}, not a regular file; expected {expected}. Check the path.")


def open_regular(path: Path, expected: str = "a regular file") -> int:
    """A read-only descriptor of the regular file ``path`` (never blocks on a FIFO); InputError if not regular."""
    path = Path(path)
    st = os.stat(path)
    if not stat.S_ISREG(st.st_mode):
        raise not_regular(path, st.st_mode, expected)
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_BINARY", 0))
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):  # replaced between the stat and the open
            raise not_regular(path, st.st_mode, expected)
        if hasattr(os, "O_NONBLOCK"):
            os.set_blocking(fd, True)
    except BaseException:
        os.close(fd)
        raise
    return fd


def _mib(n: int) -> str:
    return f"{n / 2**20:.1f} MiB" if n >= 2**20 else f"{n} bytes"


def read_input(path: Path, expected: str, limit: int = TEXT_LIMIT) -> bytes:
    """The bytes of a user's input file; InputError if it is not regular or has more than ``limit`` bytes."""
    path = Path(path)
    fd = open_regular(path, expected)
    with os.fdopen(fd, "rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        data = fh.read(limit + 1) if size <= limit else b""
    if size > limit or len(data) > limit:
        raise InputError(f"{path}: is {_mib(max(size, len(data)))}, more than the {_mib(limit)} dwl reads from "
                         f"{expected}. Check the path, or split the file.")
    return data


def read_signature(path: Path, expected: str = "an HDF5 file (a dwl store or a dataset)") -> bytes:
    """The first ``len(HDF5_SIGNATURE)`` bytes of ``path`` (fewer if short); InputError if not a regular file."""
    with os.fdopen(open_regular(path, expected), "rb") as fh:
        return fh.read(len(HDF5_SIGNATURE))


# ---------------------------------------------------------------- facts of the process and the disk
def current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def fsync_dir(directory: Path) -> None:
    """fsync ``directory`` after a rename into it, where the system allows it."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        with suppress(OSError):
            os.fsync(fd)
    finally:
        os.close(fd)


# ---------------------------------------------------------------- writing
_HINTS = {
    errno.ENOSPC: "free some space (or use another directory) and run again",
    errno.EDQUOT: "free some space within your disk quota (or use another directory) and run again",
    errno.EROFS: "the file system is mounted read-only: use another directory",
    errno.EACCES: "make the file and its directory writable (or use another path) and run again",
    errno.EPERM: "the file or its directory may be immutable (lsattr) or not yours: make it writable "
                 "(or use another path) and run again",
    errno.EISDIR: "a directory is in the way: move it or use another path",
    errno.ENOTDIR: "a part of the path is not a directory: check the path",
    errno.ELOOP: "a symbolic link is in the way: remove it or use another path",
    errno.EIO: "the disk reported an I/O error: check it (dmesg) and run again",
}


def write_failed(target: Path, err: OSError, what: str, kept: str = "nothing was changed") -> WorkError:
    """The WorkError for an OSError while writing ``what`` for ``target``: path, reason, what was kept, a fix."""
    reason = err.strerror or type(err).__name__
    where = f" ({err.filename})" if err.filename and Path(str(err.filename)).name != Path(target).name else ""
    hint = _HINTS.get(err.errno or 0, "check the disk and the path and run again")
    return WorkError(f"{target}: cannot write {what}: {reason}{where}; {kept}. To fix: {hint}.")


def write_all(fd: int, data: bytes | bytearray | memoryview) -> None:
    view = memoryview(data).cast("B")
    while view:
        view = view[os.write(fd, view):]


def write_new(path: Path, data: bytes | bytearray | memoryview) -> None:
    """Create the new file ``path`` (O_EXCL: never through a symlink), write ``data`` and fsync it."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_BINARY", 0), 0o666)
    try:
        write_all(fd, data)
        os.fsync(fd)
    finally:
        os.close(fd)


def publish(out: Path, data: bytes | bytearray | memoryview, what: str) -> None:
    """Write ``data`` as ``out`` at once (temp file, fsync, rename: never through a symlink); WorkError on OSError."""
    out = Path(out)
    tmp = out.parent / f".{out.name}.{uuid.uuid4().hex}.tmp"
    try:
        write_new(tmp, data)
        os.replace(tmp, out)
    except OSError as e:
        discard(tmp)
        raise write_failed(out, e, what) from None
    fsync_dir(out.parent)


def discard(tmp: Path) -> None:
    """Remove a temporary file after a failure, if it can be (the cleanup never hides the error)."""
    with suppress(OSError):
        os.unlink(tmp)
