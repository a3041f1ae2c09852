"""Small facts about files shared by every writer and reader: the HDF5 signature, the process umask, fsync."""

from __future__ import annotations

import os
from pathlib import Path

HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
"""The first eight bytes of every HDF5 file (at offset 0, where h5py writes it)."""


def read_signature(path: Path) -> bytes:
    """The first bytes of ``path``, as many as the HDF5 signature has (fewer for a short file); OSError passes."""
    with open(path, "rb") as fh:
        return fh.read(len(HDF5_SIGNATURE))


def current_umask() -> int:
    """The process umask (read by setting and restoring it), for files made 0600 by mkstemp that should get the usual mode."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def fsync_path(p: Path, flags: int) -> None:
    """fsync a file (``os.O_RDWR``) or a directory (``os.O_RDONLY``)."""
    fd = os.open(p, flags)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
