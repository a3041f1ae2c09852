"""An HDF5 file built in memory, object by object, at the lowest cost h5py allows; written once.

The exports hold many small objects (robomimic: a group of five datasets per episode; Minari: six
datasets and an ``infos`` group of seven per episode; 14,000 episodes at 1,000 practice runs).
h5py's high-level API costs several times HDF5's own work per object (a property list, a
dataspace, a type and a Python wrapper made anew for each call, and the ``io.BytesIO`` file
object's Python callbacks under every write), so :class:`H5Image` goes through ``h5py.h5g``,
``h5d``, ``h5a`` with everything that does not depend on the data made once: the creation
property lists (no time stamps, so the same store gives the same bytes), the scalar dataspace,
the types of int64, float64 and UTF-8 string attributes.  Small datasets (up to
:data:`COMPACT_BYTES`) are stored *compact*, inside their object header, larger ones contiguous.

What h5py reads back is what its high-level API would have written: the same groups, datasets
(dtype, shape, values) and attributes (int64 scalars, variable-length UTF-8 strings, float64);
only the layout on disk differs.  The file lives in HDF5's core driver without a backing store,
so HDF5 never writes to the disk (when a disk fills under it, HDF5 fails to close the file and may
crash the process); :meth:`H5Image.write` writes the finished image in one plain write (see
:func:`dwl_cli.io.files.write_new`), which fails with an ordinary OSError.
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
from h5py import h5a, h5d, h5f, h5g, h5p, h5s, h5t

from dwl_cli.io.files import write_new

COMPACT_BYTES = 16 * 1024
"""Datasets up to this many bytes are stored inside their object header (HDF5 allows < 64 KiB)."""

_STR = h5py.string_dtype()
_BLOCK = 16 * 2**20  # the core driver grows its image in steps of this many bytes


class H5Image:
    """A new HDF5 file in memory: :meth:`group`, :meth:`dataset`, :meth:`attrs`, then :meth:`write`;
    a context manager that closes it (unwritten, when the block fails).

    ``track_order``: the root group lists its links in creation order (as ``h5py.File(...,
    track_order=True)``), not by name.  Objects are the low-level ids of h5py (``GroupID``),
    ``root`` the file's root group.
    """

    def __init__(self, *, track_order: bool = False) -> None:
        fapl = h5p.create(h5p.FILE_ACCESS)
        fapl.set_fapl_core(block_size=_BLOCK, backing_store=False)
        fapl.set_fclose_degree(h5f.CLOSE_STRONG)
        fcpl = h5p.create(h5p.FILE_CREATE)
        fcpl.set_obj_track_times(False)
        if track_order:
            fcpl.set_link_creation_order(h5p.CRT_ORDER_TRACKED | h5p.CRT_ORDER_INDEXED)
        self._fid = h5f.create(b"dwl-export-image", h5f.ACC_TRUNC, fcpl=fcpl, fapl=fapl)
        self.root = h5g.open(self._fid, b"/")
        self._gcpl = h5p.create(h5p.GROUP_CREATE)
        self._gcpl.set_obj_track_times(False)
        self._compact = h5p.create(h5p.DATASET_CREATE)
        self._compact.set_obj_track_times(False)
        self._compact.set_layout(h5d.COMPACT)
        self._contiguous = h5p.create(h5p.DATASET_CREATE)
        self._contiguous.set_obj_track_times(False)
        self._scalar = h5s.create(h5s.SCALAR)
        self._types: dict[np.dtype, h5t.TypeID] = {}
        self._str = h5t.py_create(_STR, logical=True)  # in the file: variable-length UTF-8
        self._str_mem = h5t.py_create(_STR)  # in memory: the Python objects (as h5py's attrs.create writes them)

    def _type(self, dtype: np.dtype) -> h5t.TypeID:
        t = self._types.get(dtype)
        if t is None:
            t = self._types[dtype] = h5t.py_create(dtype, logical=True)
        return t

    def group(self, parent: h5g.GroupID, name: str) -> h5g.GroupID:
        """A new group ``name`` in ``parent``."""
        return h5g.create(parent, name.encode(), gcpl=self._gcpl)

    def dataset(self, parent: h5g.GroupID, name: str, data: np.ndarray, *, strings: bool = False) -> None:
        """A new dataset ``name`` in ``parent`` holding ``data`` (its dtype and shape); ``strings``:
        ``data`` is an array of str, stored as variable-length UTF-8 (``h5py.string_dtype()``)."""
        if strings:
            data = np.asarray(data, dtype=_STR)
            tid, mem = self._str, self._str_mem
        else:
            data = np.ascontiguousarray(data)
            tid = mem = self._type(data.dtype)
        space = h5s.create_simple(data.shape)
        small = 0 < data.nbytes <= COMPACT_BYTES and not strings
        dset = h5d.create(parent, name.encode(), tid, space, dcpl=self._compact if small else self._contiguous)
        if data.size:
            dset.write(h5s.ALL, h5s.ALL, data, mtype=mem)

    def attrs(self, obj: h5g.GroupID, **values: int | float | str) -> None:
        """Scalar attributes of ``obj``: an int as int64, a float as float64, a str as UTF-8 text
        (what ``obj.attrs[name] = value`` writes in h5py)."""
        for name, value in values.items():
            if isinstance(value, str):
                tid, mem, data = self._str, self._str_mem, np.array(value, dtype=_STR)
            else:
                data = np.array(value, dtype=np.int64 if isinstance(value, (int, np.integer)) else np.float64)
                tid = mem = self._type(data.dtype)
            h5a.create(obj, name.encode(), tid, self._scalar).write(data, mtype=mem)

    def image(self) -> bytes:
        """The finished file's bytes (the file stays open)."""
        h5f.flush(self._fid, h5f.SCOPE_GLOBAL)
        return self._fid.get_file_image()

    def write(self, target: Path) -> None:
        """Write the finished file to ``target``, a new file (O_EXCL, fsynced), and close it."""
        try:
            data = self.image()
        finally:
            self.close()
        write_new(target, data)

    def close(self) -> None:
        """Close the file (and, with it, every object still open in it); the image is dropped."""
        if self._fid.valid:
            self._fid.close()

    def __enter__(self) -> H5Image:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
