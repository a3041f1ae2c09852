"""A store's data files: HDF5 datasets with fletcher32, written once (``tmp/``, fsynced, renamed into ``data/``)."""

from __future__ import annotations

import hashlib
import os
import stat
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import h5py
import numpy as np

from dwl_cli.errors import StoreError, WorkError
from dwl_cli.files.fs import discard, file_kind, fsync_dir
from dwl_cli.store.catalog import DATA, TMP, damaged
from dwl_cli.store.schema import FileRow

_VERIFIED: set[tuple[str, str, int, int]] = set()


def sha256_of(p: Path) -> str:
    h = hashlib.sha256()
    with open(p, "rb") as f:
        while chunk := f.read(1 << 20):
            h.update(chunk)
    return h.hexdigest()


def write(path: Path, arrays: dict[str, np.ndarray], stage: Callable[[str], None] = lambda _: None) -> tuple[str, FileRow]:
    """Write ``arrays`` (by dataset path) as a new data file of store ``path``; its name and row.

    ``stage`` is called with "written" and "placed"; raises WorkError on an OSError.
    """
    name = f"{DATA}/{uuid.uuid4().hex}.h5"
    tmp = path / TMP / Path(name).name
    try:
        (path / TMP).mkdir(exist_ok=True)
        with h5py.File(tmp, "w", locking=False, libver="v110") as f:  # compact object headers: HDF5 1.10 and later
            for key, a in arrays.items():  # one chunk an array: read whole, checked by fletcher32
                f.create_dataset(key, data=a, fletcher32=True, chunks=a.shape if a.size else True)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        st = os.stat(tmp)
        row = FileRow(sha256=sha256_of(tmp), size=st.st_size)
        _VERIFIED.add((os.path.abspath(path / name), row.sha256, st.st_ino, st.st_mtime_ns))
        stage("written")
        os.replace(tmp, path / name)
        fsync_dir(path / DATA)
        stage("placed")
    except OSError as e:
        discard(tmp)
        raise WorkError(f"{path}: cannot write a data file ({e.strerror or e}); nothing was committed. "
                        "Check the free space and permissions of the store's directory.") from None
    except BaseException:  # a second Ctrl-C while writing: nothing is committed, and the temp file goes too
        discard(tmp)
        raise
    return name, row


@contextmanager
def opened(p: Path) -> Iterator[h5py.File]:
    """Data file ``p`` open for reading without HDF5's lock (through a file object if already open otherwise)."""
    try:
        f = h5py.File(p, "r", locking=False)
    except OSError:
        with open(p, "rb") as raw, h5py.File(raw, "r") as g:
            yield g
        return
    with f:
        yield f


def problem(path: Path, name: str, row: FileRow, deep: bool) -> str | None:
    """What is wrong with data file ``name`` for its ``row`` (None: nothing); ``deep`` also checks its SHA-256."""
    try:
        st = os.lstat(path / name)
    except FileNotFoundError:
        return f"{name} is missing"
    except OSError as e:
        return f"{name} cannot be read ({e.strerror})"
    if not stat.S_ISREG(st.st_mode):
        return f"{name} is {file_kind(st.st_mode)}"
    if st.st_size != row.size:
        return f"{name} has {st.st_size} bytes, the catalog says {row.size}"
    key = (os.path.abspath(path / name), row.sha256, st.st_ino, st.st_mtime_ns)
    if deep and key not in _VERIFIED:
        if sha256_of(path / name) != row.sha256:
            return f"{name} fails its checksum"
        _VERIFIED.add(key)
    return None


def read(path: Path, name: str, row: FileRow, keys: list[str]) -> dict[str, np.ndarray]:
    """The datasets ``keys`` of data file ``name``; StoreError if it differs from ``row``, FileNotFoundError if gone."""
    if (p := problem(path, name, row, deep=False)) is not None:
        if not os.path.lexists(path / name):
            raise FileNotFoundError(p)
        raise damaged(path, p)
    try:
        with opened(path / name) as f:
            return {k: f[k][()] for k in keys}
    except (OSError, KeyError, ValueError, TypeError, RuntimeError) as e:
        raise damaged(path, f"{name} cannot be read ({type(e).__name__}: {e})") from None


def members(path: Path, name: str) -> dict[str, tuple[tuple[int, ...], str]]:
    """Every dataset of data file ``name``, with its shape and dtype (for ``dwl check``)."""
    out: dict[str, tuple[tuple[int, ...], str]] = {}

    def visit(key: str, obj: object) -> None:
        if not isinstance(obj, h5py.Group):
            out[key] = (obj.shape, obj.dtype.str) if isinstance(obj, h5py.Dataset) else ((), "link")

    try:
        with opened(path / name) as f:
            f.visititems(visit)
    except (OSError, ValueError, RuntimeError) as e:
        raise StoreError(f"{name} cannot be read ({e})") from None
    return out
