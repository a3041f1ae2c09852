"""The new version of a store, made without reading or writing what does not change (no HDF5 here).

:class:`Overlay` is the file HDF5 opens inside a transaction (h5py's file-object driver): it reads
from the store file through a read-only descriptor, and keeps every write in memory, as the pages it
changed, so that HDF5 reads only what the transaction reads and never writes to the disk itself (when a
disk fills under it, HDF5 fails to close the file and may crash the process).  The store file is never
written: readers keep seeing it whole.

:class:`Copier` makes the temp file that becomes the new version: a copy of the store file, made at the
start of the transaction on a thread beside it (the kernel copies, Python waits: ``FICLONE`` shares the
blocks where the file system can (Btrfs, XFS, bcachefs: no bytes copied), else ``copy_file_range`` copies
them in the kernel, else plain reads and writes), and fsynced there, so that by the time the transaction
has finished its work the bytes of the old version are on the disk.  :func:`patch` then writes the
overlay's pages over the copy, and the commit fsyncs it again (only those pages are dirty) and renames it
over the store; :func:`release` closes the replaced file on another thread (its blocks are freed at that
last close).  Both threads are started once per process and serve every commit in turn.
"""

from __future__ import annotations

import bisect
import errno
import fcntl
import io
import os
import queue
import threading
from collections.abc import Iterator

PAGE = 4096
"""The unit the overlay keeps changes in."""
FICLONE = 0x40049409
"""Linux's ioctl that makes a file share another's blocks (copy-on-write)."""
_STEP = 8 * 2**20
"""Bytes copied per call, so that a cancelled copy stops soon."""


class Overlay(io.RawIOBase):
    """The store file ``fd`` (read-only, ``size`` bytes) with the writes made through this object on top."""

    def __init__(self, fd: int, size: int) -> None:
        super().__init__()
        self._fd = fd
        self._base = size
        """Bytes of the store file still part of this file (a truncation below the store's size lowers it)."""
        self._size = size
        self._old = size
        self._pos = 0
        self._pages: dict[int, bytearray] = {}
        self._order: list[int] = []  # the changed pages' numbers, sorted

    # ------------------------------------------------------------ io.RawIOBase
    def readable(self) -> bool:
        return True

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        base = {io.SEEK_SET: 0, io.SEEK_CUR: self._pos, io.SEEK_END: self._size}[whence]
        if base + offset < 0:
            raise OSError(errno.EINVAL, "negative seek position")
        self._pos = base + offset
        return self._pos

    def tell(self) -> int:
        return self._pos

    def readinto(self, buf) -> int:
        view = memoryview(buf).cast("B")
        n = max(0, min(len(view), self._size - self._pos))
        self._fill(self._pos, view[:n])
        self._pos += n
        return n

    def write(self, data) -> int:
        view = memoryview(data).cast("B")
        pos, n = self._pos, len(view)
        done = 0
        while done < n:
            page, off = divmod(pos + done, PAGE)
            take = min(PAGE - off, n - done)
            buf = self._pages.get(page)
            if buf is None:
                buf = bytearray(PAGE)
                if take < PAGE:
                    self._fill(page * PAGE, memoryview(buf)[:max(0, min(PAGE, self._size - page * PAGE))])
                self._pages[page] = buf
                bisect.insort(self._order, page)
            buf[off:off + take] = view[done:done + take]
            done += take
        self._pos += n
        self._size = max(self._size, self._pos)
        return n

    def truncate(self, size: int | None = None) -> int:
        size = self._pos if size is None else size
        if size < self._size:
            last = size // PAGE
            for page in [p for p in self._pages if p > last or (p == last and size % PAGE == 0)]:
                del self._pages[page]
            self._order = sorted(self._pages)
            if size % PAGE and last in self._pages:
                self._pages[last][size % PAGE:] = bytes(PAGE - size % PAGE)
            self._base = min(self._base, size)
        self._size = size
        return size

    def flush(self) -> None:
        pass

    # ------------------------------------------------------------ what the commit needs
    @property
    def size(self) -> int:
        """The size of the new version."""
        return self._size

    @property
    def base_size(self) -> int:
        """The size of the store file (the old version)."""
        return self._old

    @property
    def kept(self) -> int:
        """Bytes of the store file at the start of the new version (the rest is new or zeros)."""
        return self._base

    def changes(self) -> Iterator[tuple[int, bytes]]:
        """(offset, bytes) of every run of changed pages, in order, cut at the new size."""
        run: list[int] = []
        for page in [*self._order, None]:
            if run and (page is None or page != run[-1] + 1):
                start = run[0] * PAGE
                if start < self._size:
                    data = b"".join(self._pages[q] for q in run)
                    yield start, data[:self._size - start]
                run = []
            if page is not None:
                run.append(page)

    @property
    def changed_bytes(self) -> int:
        return len(self._pages) * PAGE

    # ------------------------------------------------------------ reading
    def _fill(self, pos: int, out: memoryview) -> None:
        """``out`` filled with the bytes at ``pos``: changed pages from memory, the rest from the store
        file (zeros past it)."""
        n, done = len(out), 0
        if not n:
            return
        i = bisect.bisect_left(self._order, pos // PAGE)
        if i == len(self._order) or self._order[i] > (pos + n - 1) // PAGE:  # no changed page in the way
            self._read_base(pos, out)
            return
        pages = self._pages
        while done < n:
            at = pos + done
            page, off = divmod(at, PAGE)
            buf = pages.get(page)
            if buf is not None:
                take = min(PAGE - off, n - done)
                out[done:done + take] = buf[off:off + take]
                done += take
                continue
            end = (page + 1) * PAGE  # a run of pages the overlay has not changed
            while end < pos + n and end // PAGE not in pages:
                end += PAGE
            take = min(end, pos + n) - at
            self._read_base(at, out[done:done + take])
            done += take

    def _read_base(self, at: int, out: memoryview) -> None:
        got = 0
        want = max(0, min(len(out), self._base - at))
        while got < want:
            k = os.preadv(self._fd, [out[got:want]], at + got)
            if k == 0:
                break
            got += k
        if got < len(out):
            out[got:] = bytes(len(out) - got)


# ---------------------------------------------------------------- the copy
def _clone(dst: int, src: int) -> bool:
    """Make ``dst`` share ``src``'s blocks (FICLONE); False where the file system cannot."""
    try:
        fcntl.ioctl(dst, FICLONE, src)
        return True
    except OSError as e:
        if e.errno in (errno.EOPNOTSUPP, errno.ENOTTY, errno.EXDEV, errno.EINVAL, errno.ENOSYS, errno.EBADF, errno.EPERM):
            return False
        raise


def _copy(dst: int, src: int, size: int, stop: threading.Event) -> str:
    """Copy ``size`` bytes of ``src`` to ``dst`` (both at offset 0); returns how."""
    if _clone(dst, src):
        return "clone"
    done, how = 0, "copy_file_range"
    while done < size and not stop.is_set():
        n = 0
        if how == "copy_file_range":
            try:
                n = os.copy_file_range(src, dst, min(_STEP, size - done), done, done)
            except OSError as e:
                if e.errno not in (errno.EXDEV, errno.ENOSYS, errno.EOPNOTSUPP, errno.EINVAL, errno.ETXTBSY):
                    raise
                how = "read/write"
                continue
        else:
            data = os.pread(src, min(_STEP, size - done), done)
            os.lseek(dst, done, os.SEEK_SET)
            view = memoryview(data)
            while view:
                view = view[os.write(dst, view):]
            n = len(data)
        if n == 0:
            break
        done += n
    return how


class _Worker:
    """A daemon thread that runs jobs in turn, started once per process (starting a thread for every commit
    costs it a scheduler slice on a busy machine: the new thread must be scheduled before ``start`` returns)."""

    def __init__(self, name: str) -> None:
        self._name = name
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()

    def submit(self, job) -> None:
        with self._lock:
            if self._thread is None or not self._thread.is_alive():  # the first job, or a forked child
                self._thread = threading.Thread(target=self._serve, name=self._name, daemon=True)
                self._thread.start()
        self._jobs.put(job)

    def _serve(self) -> None:
        while True:
            self._jobs.get()()


_COPIES = _Worker("dwl-store-copy")
_RELEASES = _Worker("dwl-store-release")


class Copier:
    """Copies the store file ``src`` (``size`` bytes) into the temp file ``dst`` and fsyncs it, in a thread.

    :meth:`wait` returns once the copy is on the disk (raising the copy's OSError, if any);
    :meth:`cancel` stops it at the next step and waits for it, so that the caller may close the
    descriptors.
    """

    def __init__(self, dst: int, src: int, size: int) -> None:
        self._stop = threading.Event()
        self._done = threading.Event()
        self._error: BaseException | None = None
        self.how = ""
        _COPIES.submit(lambda: self._run(dst, src, size))

    def _run(self, dst: int, src: int, size: int) -> None:
        try:
            self.how = _copy(dst, src, size, self._stop)
            if not self._stop.is_set():
                os.fsync(dst)
        except BaseException as e:  # handed to the caller by wait()
            self._error = e
        finally:
            self._done.set()

    def wait(self) -> str:
        self._done.wait()
        if self._error is not None:
            raise self._error
        return self.how

    def cancel(self) -> None:
        self._stop.set()
        self._done.wait()


def release(fd: int) -> None:
    """Close ``fd`` in a thread: closing the last descriptor of a replaced store frees its blocks, which takes
    time in proportion to its size (and a TRIM on a disk mounted with ``discard``)."""
    _RELEASES.submit(lambda: os.close(fd))


def patch(fd: int, overlay: Overlay) -> None:
    """Make the copy of the store file in ``fd`` the overlay's new version: cut it where the overlay kept
    the store file, size it, and write every changed page (with ``os.write``)."""
    if overlay.kept < os.fstat(fd).st_size:
        os.ftruncate(fd, overlay.kept)
    os.ftruncate(fd, overlay.size)
    for offset, data in overlay.changes():
        os.lseek(fd, offset, os.SEEK_SET)
        view = data
        while view:
            view = view[os.write(fd, view):]
