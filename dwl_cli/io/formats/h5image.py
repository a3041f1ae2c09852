"""An HDF5 file built in memory, object by object, at close to libhdf5's own cost per object; written once.

The exports hold many small objects (robomimic: three groups, five datasets and five attributes per
episode; Minari: two groups, twelve datasets and six attributes per episode; 14,000 episodes at 1,000
practice runs).  libhdf5 itself needs about 9 us to create and fill a small dataset here, 5 us an
attribute and 2 us a group; h5py's low-level API adds about 5 us to every call (a Python wrapper per
object, registered in a weak-value dictionary, a lock, its own type conversion of strings), which made
the export three times libhdf5's floor.  So :class:`H5Image` calls libhdf5 directly, through ctypes,
in the library h5py itself is linked to (:func:`library`: its functions are found through h5py's own
extension module, and checked to know h5py's identifiers, so both share one library and one set of
objects), with everything that does not depend on the data made once through h5py: the property
lists (no time stamps, so the same content gives the same bytes), the dataspaces (one per shape), the
types.  Strings are handed over as C strings (UTF-8), each distinct one encoded once.  Where that
library cannot be reached (no ctypes handle to it on the platform), the same calls go through h5py's
low-level API: the same objects, built about twice as slowly.  Two properties h5py does not wrap are set
through the same library: every object is evicted from HDF5's metadata cache when it is closed
(``H5Pset_evict_on_close``: a quarter of libhdf5's own time saved for a file of many small objects),
and datasets get minimized object headers (``H5Pset_dset_no_attrs_hint``: no room kept for the
attributes they never get; 15-18% smaller exports).

Small datasets (up to :data:`COMPACT_BYTES`) are stored *compact*, inside their object header, larger
ones contiguous.  What h5py reads back is what its high-level API would have written: the same groups,
datasets (dtype, shape, values) and attributes (int64 scalars, variable-length UTF-8 strings,
float64); only the layout on disk differs.  The file lives in HDF5's core driver without a backing
store, so HDF5 never writes to the disk (when a disk fills under it, HDF5 fails to close the file and
may crash the process); :meth:`H5Image.write` writes the finished image in one plain write (see
:func:`dwl_cli.io.files.write_new`), which fails with an ordinary OSError, as does a failed HDF5 call.

Objects are the identifiers (``hid_t``, ints) of libhdf5: :meth:`H5Image.group` opens one, which the
caller closes with :meth:`H5Image.end` when its members are written (closing the file closes any left).
"""

from __future__ import annotations

import ctypes
from collections.abc import Mapping
from functools import cache
from pathlib import Path
from types import SimpleNamespace

import h5py
import numpy as np
from h5py import h5a, h5d, h5f, h5g, h5p, h5s, h5t

from dwl_cli.io.files import write_new

try:
    from h5py._objects import phil as _PHIL  # h5py's lock around its own libhdf5 calls
except ImportError:  # an h5py without it: no direct calls (see library)
    _PHIL = None

COMPACT_BYTES = 16 * 1024
"""Datasets up to this many bytes are stored inside their object header (HDF5 allows < 64 KiB)."""

_STR = h5py.string_dtype()
_BLOCK = 16 * 2**20  # the core driver grows its image in steps of this many bytes
_HID, _HERR, _PTR, _NAME = ctypes.c_int64, ctypes.c_int, ctypes.c_void_p, ctypes.c_char_p
_DEFAULT = _ALL = 0  # H5P_DEFAULT, H5S_ALL
_CALLS = {  # name: (result, arguments) of the libhdf5 functions called directly (HDF5 >= 1.10.1: 64-bit hid_t)
    "H5Gcreate2": (_HID, _HID, _NAME, _HID, _HID, _HID),
    "H5Gclose": (_HERR, _HID),
    "H5Dcreate2": (_HID, _HID, _NAME, _HID, _HID, _HID, _HID, _HID),
    "H5Dwrite": (_HERR, _HID, _HID, _HID, _HID, _HID, _PTR),
    "H5Dclose": (_HERR, _HID),
    "H5Acreate2": (_HID, _HID, _NAME, _HID, _HID, _HID),
    "H5Awrite": (_HERR, _HID, _HID, _PTR),
    "H5Aclose": (_HERR, _HID),
    "H5Pset_evict_on_close": (_HERR, _HID, ctypes.c_bool),
    "H5Iis_valid": (_HERR, _HID),
}
_OPTIONAL = {"H5Pset_dset_no_attrs_hint": (_HERR, _HID, ctypes.c_bool)}  # HDF5 >= 1.10.5; None where missing


@cache
def library() -> SimpleNamespace | None:
    """The functions of :data:`_CALLS` (``Gcreate2``, ...) in the libhdf5 h5py is linked to, and h5py's
    lock of that library (``phil``), or None where they cannot be found.

    ``ctypes.PyDLL`` of one of h5py's extension modules finds the symbols of the libraries it is linked
    to (dlopen's local scope), so this is h5py's libhdf5, never another copy; the calls keep the GIL,
    and take h5py's lock, as h5py's own calls do.  That it is the same library is checked: an
    identifier h5py made must be valid in it.
    """
    if h5py.version.hdf5_version_tuple < (1, 10, 1) or _PHIL is None:
        return None
    try:
        handle = ctypes.PyDLL(h5py.h5.__file__)
        calls = {}
        for name, (result, *args) in {**_CALLS, **_OPTIONAL}.items():
            fn = getattr(handle, name, None)
            if fn is None and name not in _OPTIONAL:
                return None
            if fn is not None:
                fn.restype, fn.argtypes = result, args
            calls[name[2:]] = fn
    except OSError:
        return None
    lib = SimpleNamespace(phil=_PHIL, **calls)
    probe = h5p.create(h5p.FILE_ACCESS)
    return lib if lib.Iis_valid(probe.id) > 0 else None


def file_access() -> h5p.PropFAID:
    """The image's file access properties: the core driver without a backing store, every object closed with
    the file, and (where :func:`library` is found) each object evicted from the metadata cache as it closes."""
    fapl = h5p.create(h5p.FILE_ACCESS)
    fapl.set_fapl_core(block_size=_BLOCK, backing_store=False)
    fapl.set_fclose_degree(h5f.CLOSE_STRONG)
    if (lib := library()) is not None and lib.Pset_evict_on_close(fapl.id, True) < 0:
        raise OSError("HDF5 could not set evict-on-close on the file access properties of the file being built in memory")
    return fapl


def _address(a: np.ndarray) -> int:
    """The address of the data of the C-contiguous array ``a`` (not empty), the quick way where it is writable."""
    try:
        return ctypes.addressof(ctypes.c_char.from_buffer(a))
    except (TypeError, ValueError):  # read-only
        return a.ctypes.data


def _failed(what: str, name: str) -> OSError:
    return OSError(f"HDF5 could not {what} '{name}' in the file being built in memory")


class H5Image:
    """A new HDF5 file in memory: :meth:`group` (closed by :meth:`end`), :meth:`datasets`, :meth:`attrs`,
    then :meth:`write`; a context manager that closes it (unwritten, when the block fails).

    ``track_order``: the root group lists its links in creation order (as ``h5py.File(...,
    track_order=True)``), not by name.  Objects are libhdf5 identifiers (ints), ``root`` the file's
    root group.
    """

    def __init__(self, *, track_order: bool = False) -> None:
        self._lib = library()
        fapl = file_access()
        fcpl = h5p.create(h5p.FILE_CREATE)
        fcpl.set_obj_track_times(False)
        if track_order:
            fcpl.set_link_creation_order(h5p.CRT_ORDER_TRACKED | h5p.CRT_ORDER_INDEXED)
        self._fid = h5f.create(b"dwl-export-image", h5f.ACC_TRUNC, fcpl=fcpl, fapl=fapl)
        root = h5g.open(self._fid, b"/")
        self.root: int = root.id
        self._open: dict[int, h5g.GroupID] = {root.id: root}  # the h5py objects (kept open) of the ids handed out
        self._gcpl = h5p.create(h5p.GROUP_CREATE)
        self._gcpl.set_obj_track_times(False)
        self._compact = h5p.create(h5p.DATASET_CREATE)
        self._compact.set_obj_track_times(False)
        self._compact.set_layout(h5d.COMPACT)
        self._contiguous = h5p.create(h5p.DATASET_CREATE)
        self._contiguous.set_obj_track_times(False)
        if self._lib is not None and self._lib.Pset_dset_no_attrs_hint is not None:
            for dcpl in (self._compact, self._contiguous):  # no room kept for attributes
                self._lib.Pset_dset_no_attrs_hint(dcpl.id, True)
        self._scalar = h5s.create(h5s.SCALAR)
        self._layouts: dict[tuple, tuple] = {}
        self._types: dict[np.dtype, h5t.TypeID] = {}
        self._str = h5t.py_create(_STR, logical=True)  # in the file: variable-length UTF-8
        self._str_mem = h5t.py_create(_STR)  # in memory, through h5py: the Python objects
        self._cstr = h5t.C_S1.copy()  # in memory, direct: char *, UTF-8
        self._cstr.set_size(h5t.VARIABLE)
        self._cstr.set_cset(h5t.CSET_UTF8)
        self._texts: dict[object, object] = {}  # strings -> their value to write (C strings, or an object array)
        self._int, self._float = np.zeros(1, np.int64), np.zeros(1, np.float64)  # an attribute's value, written from here
        self._int_at, self._float_at = self._int.ctypes.data, self._float.ctypes.data
        self._int_id, self._float_id = self._type(self._int.dtype).id, self._type(self._float.dtype).id
        self._gcpl_id, self._scalar_id, self._str_id, self._cstr_id = self._gcpl.id, self._scalar.id, self._str.id, self._cstr.id

    def _type(self, dtype: np.dtype) -> h5t.TypeID:
        t = self._types.get(dtype)
        if t is None:
            t = self._types[dtype] = h5t.py_create(dtype, logical=True)
        return t

    def _layout(self, dtype: np.dtype | None, shape: tuple[int, ...]) -> tuple:
        """The file type, dataspace and creation property list of a dataset of ``dtype`` (None: strings) and
        ``shape``, and their ids, made once for each."""
        key = (dtype, shape)
        out = self._layouts.get(key)
        if out is None:
            tid = self._str if dtype is None else self._type(dtype)
            nbytes = 0 if dtype is None else dtype.itemsize * int(np.prod(shape))  # strings: never compact
            dcpl = self._compact if 0 < nbytes <= COMPACT_BYTES else self._contiguous
            space = h5s.create_simple(shape)
            out = self._layouts[key] = (tid, space, dcpl, tid.id, space.id, dcpl.id)
        return out

    def _text(self, values: tuple[str, ...]) -> object:
        """The strings ``values`` as written: an array of C strings (direct) or a 1-d object array, made once."""
        out = self._texts.get(values)
        if out is None:
            if self._lib is not None:
                encoded = [v.encode() for v in values]
                if any(b"\0" in v for v in encoded):
                    raise ValueError("VLEN strings do not support embedded NULLs")  # as h5py says
                out = (ctypes.c_char_p * len(values))(*encoded)
            else:
                out = np.array(values, dtype=_STR)
            self._texts[values] = out
        return out

    def group(self, parent: int, name: str) -> int:
        """A new group ``name`` in ``parent``, open until :meth:`end`."""
        lib = self._lib
        if lib is None:
            g = h5g.create(self._open[parent], name.encode(), gcpl=self._gcpl)
            self._open[g.id] = g
            return g.id
        with lib.phil:
            g = lib.Gcreate2(parent, name.encode(), _DEFAULT, self._gcpl_id, _DEFAULT)
        if g < 0:
            raise _failed("create the group", name)
        return g

    def end(self, group: int) -> None:
        """Close ``group`` (its members stay in the file)."""
        lib = self._lib
        if lib is None:
            del self._open[group]  # h5py closes it
            return
        with lib.phil:
            lib.Gclose(group)

    def datasets(self, parent: int, arrays: Mapping[str, np.ndarray]) -> None:
        """New datasets in ``parent``, name -> the array it holds (its dtype and shape); an array of
        dtype object holds str, stored as variable-length UTF-8 (``h5py.string_dtype()``)."""
        lib = self._lib
        if lib is None:
            for name, data in arrays.items():
                self._h5py_dataset(parent, name, data)
            return
        create, write, close, layouts = lib.Dcreate2, lib.Dwrite, lib.Dclose, self._layouts
        with lib.phil:
            for name, data in arrays.items():
                if data.dtype.kind == "O":
                    tid, mem = self._str_id, self._cstr_id
                    lay = layouts.get((None, data.shape)) or self._layout(None, data.shape)
                    where = ctypes.addressof(self._text(tuple(data.ravel().tolist()))) if data.size else None
                else:
                    data = np.ascontiguousarray(data)
                    lay = layouts.get((data.dtype, data.shape)) or self._layout(data.dtype, data.shape)
                    tid = mem = lay[3]
                    where = _address(data) if data.size else None
                d = create(parent, name.encode(), tid, lay[4], _DEFAULT, lay[5], _DEFAULT)
                if d < 0:
                    raise _failed("create the dataset", name)
                ok = where is None or write(d, mem, _ALL, _ALL, _DEFAULT, where) >= 0
                close(d)
                if not ok:
                    raise _failed("write the dataset", name)

    def _h5py_dataset(self, parent: int, name: str, data: np.ndarray) -> None:
        """One dataset of :meth:`datasets` through h5py's low-level API."""
        strings = data.dtype.kind == "O"
        if not strings:
            data = np.ascontiguousarray(data)
        tid, space, dcpl = self._layout(None if strings else data.dtype, data.shape)[:3]
        dset = h5d.create(self._open[parent], name.encode(), tid, space, dcpl=dcpl)
        if data.size:
            values = self._text(tuple(data.ravel().tolist())).reshape(data.shape) if strings else data
            dset.write(h5s.ALL, h5s.ALL, values, mtype=self._str_mem if strings else tid)

    def attrs(self, obj: int, **values: int | float | str) -> None:
        """Scalar attributes of ``obj``: an int as int64, a float as float64, a str as UTF-8 text
        (what ``obj.attrs[name] = value`` writes in h5py)."""
        lib = self._lib
        if lib is None:
            for name, value in values.items():
                if isinstance(value, str):
                    tid, mem, data = self._str, self._str_mem, self._text((value,)).reshape(())
                else:
                    data = np.array(value, np.int64 if isinstance(value, (int, np.integer)) else np.float64)
                    tid = mem = self._type(data.dtype)
                h5a.create(self._open[obj], name.encode(), tid, self._scalar).write(data, mtype=mem)
            return
        create, write, close, number, real = lib.Acreate2, lib.Awrite, lib.Aclose, self._int, self._float
        with lib.phil:
            for name, value in values.items():
                if isinstance(value, str):
                    tid, mem, where = self._str_id, self._cstr_id, ctypes.addressof(self._text((value,)))
                elif isinstance(value, (int, np.integer)):
                    number[0] = value
                    tid = mem = self._int_id
                    where = self._int_at
                else:
                    real[0] = value
                    tid = mem = self._float_id
                    where = self._float_at
                a = create(obj, name.encode(), tid, self._scalar_id, _DEFAULT, _DEFAULT)
                if a < 0:
                    raise _failed("create the attribute", name)
                ok = write(a, mem, where) >= 0
                close(a)
                if not ok:
                    raise _failed("write the attribute", name)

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
        self._open.clear()
        if self._fid.valid:
            self._fid.close()

    def __enter__(self) -> H5Image:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
