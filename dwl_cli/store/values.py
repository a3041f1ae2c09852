"""Values checked against the schema (:mod:`dwl_cli.store.schema`): before they are written (names,
finite arrays of the right shape and dtype, the arrays of a run), and as they are stored (what a
member of a group is, how a dataset is laid out, the types of the root's, a source's and a run's
attributes).

The checks of what is stored are shared: the reader (:mod:`dwl_cli.store.reader`) applies them to
the open file, so that every reader and every writer refuses a store they fail on before using or
extending it, and ``dwl check`` (:mod:`dwl_cli.store.verify`) applies them to the raw store and lists
every problem.  They take plain data (:class:`Stored`: how the file keeps a dataset, read by
:func:`stored_of`; what a member is, found by :func:`member_of`) and add what they find to a
:class:`Problems` list.

Every refusal of a value to write is an :class:`~dwl_cli.errors.InputError` naming the field; the
reader turns those it meets in a stored value into a StoreError naming the store.
"""

from __future__ import annotations

import json
import functools
import math
import os
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

import h5py
import numpy as np

from dwl_cli.core.types import RunTrace
from dwl_cli.errors import InputError
from dwl_cli.io.loaders import parser_limit
from dwl_cli.store.schema import (
    LEARNER_ARRAYS,
    OUTCOMES,
    ROOT_TEXT_ATTRS,
    RUN_ARRAYS,
    RUN_KINDS,
    RUN_METRICS,
    RUN_SCALARS,
    RUN_TEXT_ATTRS,
    SOURCE_KINDS,
    Array,
)

NOTHING_STORED = "; nothing was stored."


def checked_name(what: str, name: str) -> str:
    """``name`` if it can name an HDF5 group: a non-empty string without '/', not '.' or '..'."""
    if not isinstance(name, str) or not name or "/" in name or name in (".", ".."):
        raise InputError(f"{what} {name!r}: expected a non-empty name without '/'.")
    return name


def checked_array(field: str, a: Any, shape: tuple[int | None, ...], ints: bool = False,
                  tail: str = NOTHING_STORED) -> np.ndarray:
    """``a`` as a float64 (or int64) array of ``shape`` (None = any length), all values finite."""
    want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
    try:
        arr = np.asarray(a)
    except ValueError:
        raise InputError(f"{field}: expected an array of shape {want}, got a ragged sequence.") from None
    if arr.size and not (np.issubdtype(arr.dtype, np.integer) or (not ints and np.issubdtype(arr.dtype, np.floating))):
        what = "integers" if ints else "numbers"
        got = f"dtype {arr.dtype}" if isinstance(a, np.ndarray) else f"{a!r:.60}"
        raise InputError(f"{field}: expected {what}, got {got}.")
    if arr.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, arr.shape)):
        raise InputError(f"{field}: expected an array of shape {want}, got shape {arr.shape}.")
    arr = arr.astype(np.int64 if ints else np.float64, copy=False)
    if not np.isfinite(arr).all():
        bad = ~np.isfinite(arr)
        at = f" (first at index {tuple(int(i) for i in np.argwhere(bad)[0])})" if arr.ndim else ""
        raise InputError(f"{field}: contains NaN or infinity{at}{tail}")
    return arr


def checked_finite(field: str, x: Any) -> float:
    """``x`` as a finite float."""
    return float(checked_array(field, x, ()))


def run_arrays(t: RunTrace) -> dict[str, np.ndarray]:
    """The checked arrays of a run by dataset name (obs (k,5), act (k,2), ...; ``keys`` aside)."""
    f, e, m = f"run ({t.kind}, seed {t.seed}, index {t.run_index})", t.episode, len(t.source_names)
    if t.kind not in RUN_KINDS or e.outcome not in OUTCOMES:
        raise InputError(f"{f}: kind must be one of {RUN_KINDS} and outcome one of {OUTCOMES}.")
    out = {"obs": checked_array(f"{f}: obs", e.obs, RUN_ARRAYS["obs"].shape_for())}
    k = out["obs"].shape[0]
    for name, spec in RUN_ARRAYS.items():
        if name != "obs":
            out[name] = checked_array(f"{f}: {name}", getattr(e, name), spec.shape_for(k=k))
    for name, spec in LEARNER_ARRAYS.items():
        if not spec.ints and getattr(t, name) is not None:
            out[name] = checked_array(f"{f}: {name}", getattr(t, name), spec.shape_for(k=k, m=m))
    if t.chosen is not None:
        spec = LEARNER_ARRAYS["chosen"]
        chosen = checked_array(f"{f}: chosen", t.chosen, spec.shape_for(k=k), ints=True)
        if chosen.size and (chosen.min() < -1 or chosen.max() >= m):
            raise InputError(f"{f}: chosen must index source_names (0..{m - 1}) or be -1.")
        out["chosen"] = chosen.astype(np.dtype(spec.dtype))
    if t.keys is not None and len(t.keys) != k:
        raise InputError(f"{f}: keys has {len(t.keys)} entries for {k} steps.")
    return out


# ---------------------------------------------------------------- what is stored
@dataclass
class Problems:
    """Every problem found, as ``"<where>: <text>"`` lines in the order found."""

    items: list[str] = field(default_factory=list)

    def add(self, where: str, text: str) -> None:
        self.items.append(f"{where}: {text}")


def show(v: Any) -> str:
    """``repr`` of a stored value, numpy scalars shown as Python numbers."""
    return repr(v.item() if isinstance(v, np.generic) else v)


def as_int(v: Any) -> int | None:
    """``v`` as an int if it is an integer (numpy or Python, not bool), else None."""
    if isinstance(v, (bool, np.bool_)):
        return None
    if isinstance(v, (int, np.integer)):
        return int(v)
    return None


def as_float(v: Any) -> float | None:
    """``v`` as a finite float if it is a real number, else None."""
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
        return None
    return float(v) if math.isfinite(float(v)) else None


def as_text(v: Any) -> str | None:
    """``v`` if it is a string of UTF-8 text, else None (h5py decodes stored bytes that are not UTF-8 to lone
    surrogates, which no output can print)."""
    if not isinstance(v, str):
        return None
    try:
        v.encode("utf-8")
    except UnicodeEncodeError:
        return None
    return v


def parse_json(v: Any) -> Any:
    """JSON text parsed, refusing NaN and infinity (ValueError)."""
    def refuse(c: str) -> None:
        raise ValueError(f"{c} is not allowed")

    if as_text(v) is None:
        raise ValueError(f"expected JSON text, got {type(v).__name__ if not isinstance(v, str) else 'bytes that are not UTF-8'}")
    try:
        return json.loads(v, parse_constant=refuse)
    except (RecursionError, ValueError) as e:
        raise ValueError(parser_limit(e) or str(e)) from None


COMPRESSION_BOUND = 1000
"""A compressed dataset may claim at most this many times the bytes it has stored (a damaged shape can
claim exabytes; reading it would exhaust memory)."""


@dataclass(frozen=True)
class Stored:
    """How the store file keeps a dataset, apart from its values."""

    dtype: str
    """numpy's name of the dtype in native byte order (``float64``, ``int64``, ...), or ``str`` for HDF5 strings."""
    shape: tuple[int, ...]
    chunked: bool = False
    maxshape: tuple[int | None, ...] | None = None
    outside: str = ""
    """Where the data are if the store file does not hold them (external raw files, a virtual dataset's
    sources), as text; "" when it holds them."""
    nbytes: int = 0
    """The bytes its shape and dtype need in memory."""
    stored_bytes: int = 0
    """The bytes the file has allocated to it."""
    compressed: bool = False
    numpy_dtype: np.dtype | None = field(default=None, compare=False, repr=False)
    """The dtype h5py reads it as (kept: reading it again costs about 16 us a dataset)."""
    offset: int | None = field(default=None, compare=False, repr=False)
    """Where in the file its data start, for a contiguous dataset the file holds (None otherwise)."""

    @property
    def readable(self) -> bool:
        """Whether the store file holds the data, in no fewer bytes than they need (or, compressed, at most
        :data:`COMPRESSION_BOUND` times fewer): what can be read without reading elsewhere or exhausting memory."""
        return not self.outside and self.nbytes <= self.stored_bytes * (COMPRESSION_BOUND if self.compressed else 1)


H5_ERRORS = (OSError, RuntimeError, KeyError, ValueError, TypeError, MemoryError)
"""What h5py (and json, pydantic, numpy) raise on a damaged file: HDF5 errors are OSError, RuntimeError,
KeyError, ValueError or TypeError; a damaged shape can claim more memory than there is."""


_DTYPE_NAMES: dict[np.dtype, str] = {}


def _dtype_name_of(dt: np.dtype) -> str:
    """numpy's name of ``dt`` in native byte order, or ``str`` for HDF5 strings (kept: numpy's ``name`` is slow)."""
    name = _DTYPE_NAMES.get(dt)
    if name is None:
        name = _DTYPE_NAMES[dt] = "str" if h5py.check_string_dtype(dt) is not None else dt.newbyteorder("=").name
    return name


_PLAIN_TYPES = ((h5py.h5t.IEEE_F64LE, np.dtype("<f8")), (h5py.h5t.STD_I16LE, np.dtype("<i2")),
                (h5py.h5t.STD_I64LE, np.dtype("<i8")))
"""The HDF5 types of a store's arrays, and the dtypes h5py reads them as."""


def _dtype_of(dsid: h5py.h5d.DatasetID) -> np.dtype:
    """``dsid.dtype``: found by comparing its HDF5 type with a store's array types (7 us), else as h5py
    converts it (16 us)."""
    tid = dsid.get_type()
    for plain, dt in _PLAIN_TYPES:
        if tid == plain:
            return dt
    return dsid.dtype


def stored_of(ds: h5py.Dataset | h5py.h5d.DatasetID) -> Stored:
    """How the file keeps ``ds`` (a dataset, or its low-level id): its dtype, shape, chunking, the bytes it
    has, and whether its data are outside the file (what h5py's ``is_virtual``, ``external``, ``chunks``,
    ``maxshape`` say, read with one creation property list, or none for a dataset whose data have an
    address in the file, which only a contiguous one in the file has; only a chunked or virtual dataset
    can have a maxshape other than its shape, and only a chunked one filters)."""
    dsid = ds.id if isinstance(ds, h5py.Dataset) else ds
    if (offset := dsid.get_offset()) is not None:  # its data at an address in this file: contiguous, not external, unfiltered
        dcpl, layout, outside = None, h5py.h5d.CONTIGUOUS, ""  # (the creation property list costs 3 times as much)
    else:
        dcpl = dsid.get_create_plist()
        layout = dcpl.get_layout()
        n_external = dcpl.get_external_count() if layout == h5py.h5d.CONTIGUOUS else 0
        outside = ("in the source files of a virtual dataset" if layout == h5py.h5d.VIRTUAL
                   else f"in external files ({', '.join(repr(os.fsdecode(dcpl.get_external(i)[0])) for i in range(n_external))})"
                   if n_external else "")
    dt = _dtype_of(dsid)
    space = dsid.get_space()
    shape = space.shape
    if shape is None:
        maxshape = None
    elif layout in (h5py.h5d.CHUNKED, h5py.h5d.VIRTUAL):
        maxshape = tuple(None if d == h5py.h5s.UNLIMITED else d for d in space.get_simple_extent_dims(True))
    else:
        maxshape = shape
    chunked = layout == h5py.h5d.CHUNKED
    return Stored(dtype=_dtype_name_of(dt), shape=shape, chunked=chunked, maxshape=maxshape, outside=outside,
                  nbytes=math.prod(shape) * dt.itemsize if shape is not None else 0,
                  stored_bytes=dsid.get_storage_size(), compressed=chunked and dcpl is not None and dcpl.get_nfilters() > 0,
                  numpy_dtype=dt, offset=offset)


def last_member(g: h5py.Group) -> str | None:
    """The name of ``g``'s last member in name order (HDF5's name index, read from its end: not every
    name), or None for an empty group."""
    last: list[bytes] = []
    g.id.links.iterate(lambda name: last.append(name) or 1, idx_type=h5py.h5.INDEX_NAME, order=h5py.h5.ITER_DEC)
    return last[0].decode("utf-8", "surrogateescape") if last else None


def member_of(g: h5py.Group, name: str) -> h5py.Group | h5py.Dataset | str | None:
    """Member ``name`` of ``g`` if it is a group or dataset linked by name in this file; else what it is, as
    text (a soft or external link, which is not followed); None if there is none.

    A hard link is opened with h5py's low-level calls (its high-level lookups cost tens of microseconds
    each, and a store has several objects per run)."""
    key = name.encode("utf-8", "surrogateescape")
    if not g.id.links.exists(key):
        return None
    if g.id.links.get_info(key).type == h5py.h5l.TYPE_HARD:
        obj = h5py.h5o.open(g.id, key)
        if isinstance(obj, h5py.h5g.GroupID):
            return h5py.Group(obj)
        if isinstance(obj, h5py.h5d.DatasetID):
            return h5py.Dataset(obj)
        return "a named datatype"
    link = g.get(name, getlink=True)
    if isinstance(link, h5py.SoftLink):
        return f"a soft link to {link.path!r}"
    if isinstance(link, h5py.ExternalLink):
        return f"an external link to {link.path!r} in {link.filename!r}"
    return "unreadable"


def has_member(g: h5py.Group, name: str) -> bool:
    """Whether ``g`` has a link named ``name`` (of any kind)."""
    return g.id.links.exists(name.encode("utf-8", "surrogateescape"))


def values_of(ds: h5py.Dataset | h5py.h5d.DatasetID, s: Stored | None = None, fd: int | None = None) -> np.ndarray:
    """``ds[()]`` (``ds`` a dataset or its low-level id), the same values, read faster: strings as ``str``
    objects, numbers straight into an array.

    ``fd``: the descriptor of the file ``ds`` is in, open by HDF5's default (sec2) driver, whose bytes
    are the file's.  A contiguous dataset's numbers are then read from it where HDF5 says they lie (its
    offset, from the file's start), in the file's byte order, as HDF5 would read them: 3-5 us against
    H5Dread's 25 us for a run's small arrays.  A short read (a file cut short) falls back to H5Dread,
    which says what is wrong.
    """
    dsid = ds.id if isinstance(ds, h5py.Dataset) else ds
    s = stored_of(dsid) if s is None or s.numpy_dtype is None else s
    if s.dtype == "str":
        return np.array(h5py.Dataset(dsid).asstr()[()], dtype=object)
    dt = s.numpy_dtype
    if not s.shape or not s.nbytes or dt.kind not in "iuf":
        return h5py.Dataset(dsid)[()]
    out = np.empty(s.shape, dtype=dt)
    if fd is None or s.offset is None or os.preadv(fd, [memoryview(out).cast("B")], s.offset) != s.nbytes:
        dsid.read(h5py.h5s.ALL, h5py.h5s.ALL, out)
    return out


_TEXT = h5py.string_dtype()
_TEXT_TYPE = h5py.h5t.py_create(_TEXT)


def attributes(obj: h5py.Group | h5py.Dataset) -> dict[str, Any]:
    """``dict(obj.attrs)``, the same values, read faster: scalars of the types dwl writes (UTF-8 text,
    little-endian 64-bit integers and floats) with low-level calls, any other attribute as h5py reads it."""
    oid, out = obj.id, {}
    for i in range(h5py.h5a.get_num_attrs(oid)):
        aid = h5py.h5a.open(oid, index=i)
        name = aid.name.decode("utf-8", "surrogateescape")
        tid, arr = aid.get_type(), None
        if aid.get_space().get_simple_extent_type() == h5py.h5s.SCALAR:
            cls = tid.get_class()
            if cls == h5py.h5t.STRING and tid.is_variable_str() and tid.get_cset() == h5py.h5t.CSET_UTF8:
                arr = np.zeros((), dtype=_TEXT)
                aid.read(arr, mtype=_TEXT_TYPE)
                out[name] = arr[()].decode("utf-8", "surrogateescape")
                continue
            if tid.get_size() == 8 and tid.get_order() == h5py.h5t.ORDER_LE and (
                    cls == h5py.h5t.FLOAT or (cls == h5py.h5t.INTEGER and tid.get_sign() == h5py.h5t.SGN_2)):
                arr = np.zeros((), dtype="<f8" if cls == h5py.h5t.FLOAT else "<i8")
                aid.read(arr)
                out[name] = arr[()]
                continue
        out[name] = obj.attrs[name]
    return out


def kind_of_member(item: h5py.Group | h5py.Dataset | str | None) -> str | None:
    """What :func:`member_of` found, as :func:`member_problem` takes it."""
    return "group" if isinstance(item, h5py.Group) else "dataset" if isinstance(item, h5py.Dataset) else item


def member_problem(name: str, kind: str | None, want: str) -> str | None:
    """What is wrong with member ``name``, of ``kind`` (:func:`kind_of`), where the schema has a ``want``
    (``"group"`` or ``"dataset"`` linked by name in the store file); None if nothing."""
    if kind == want:
        return None
    if kind is None:
        return f"{want} {name} is missing"
    return f"{name} is {'a ' + kind if kind in ('group', 'dataset') else kind}, expected a {want}"


@functools.lru_cache(maxsize=None)
def _dtype_name(spec: Array) -> str:
    return "str" if spec.dtype == "str" else np.dtype(spec.dtype).name


def layout_problem(name: str, s: Stored, spec: Array, extendable: bool = False, **lengths: int | None) -> str | None:
    """What is wrong with how dataset ``name`` is stored, against ``spec`` (lengths not given: any); None if
    nothing.  Its data must be in the store file and fit in the bytes it has there, its shape and dtype
    those of ``spec``; a dataset writers extend (``extendable``) :func:`extend_problem` too."""
    if s.outside:
        return f"{name} keeps its data {s.outside}, expected them in the store file"
    if not s.readable:
        return f"{name} claims shape {s.shape} ({s.nbytes} bytes) but holds {s.stored_bytes} bytes"
    shape = spec.shape_for(**lengths)
    if len(s.shape) != len(shape) or any(d is not None and d != n for d, n in zip(shape, s.shape)):
        want = "(" + ", ".join("n" if d is None else str(d) for d in shape) + (",)" if len(shape) == 1 else ")")
        return f"{name} has shape {s.shape}, expected {want}"
    if s.dtype != _dtype_name(spec):
        return f"{name} has dtype {s.dtype}, expected {_dtype_name(spec)}"
    return extend_problem(name, s) if extendable else None


def extend_problem(name: str, s: Stored) -> str | None:
    """What keeps writers from appending rows to dataset ``name`` (None if nothing): it must be chunked,
    with unlimited rows."""
    if s.chunked and s.maxshape and s.maxshape[0] is None:
        return None
    return f"{name} is not chunked with unlimited rows (maxshape {s.maxshape}), expected resizable, as writers append to it"


def root_schema(p: Problems, a: dict) -> None:
    """The types of the root's text attributes (the settings' JSON is read by their models)."""
    for name in ROOT_TEXT_ATTRS:
        if not as_text(a.get(name)):
            p.add("store", f"attribute {name}: expected a non-empty string, got {show(a.get(name))}")
    if "written_by" in a and not as_text(a["written_by"]):
        p.add("store", f"attribute written_by: expected a dwl version, got {show(a['written_by'])}")
    try:
        datetime.fromisoformat(str(a.get("created")))
    except ValueError:
        p.add("store", f"attribute created: expected an ISO date and time, got {show(a.get('created'))}")


def source_schema(p: Problems, where: str, a: dict) -> tuple[str | None, int | None, int | None, float | None]:
    """The types of a source's attributes; returns its kind, order, entry run and log-weight (None where invalid)."""
    if (kind := as_text(a.get("kind"))) not in SOURCE_KINDS:
        p.add(where, f"attribute kind is {show(a.get('kind'))}, expected one of {', '.join(SOURCE_KINDS)}")
        kind = None
    if as_text(a.get("description")) is None:
        p.add(where, f"attribute description: expected a string, got {show(a.get('description'))}")
    if (order := as_int(a.get("order"))) is None:
        p.add(where, f"attribute order: expected an integer, got {show(a.get('order'))}")
    if (intro := as_int(a.get("introduced_run"))) is None:
        p.add(where, f"attribute introduced_run: expected an integer, got {show(a.get('introduced_run'))}")
    if (w := as_float(a.get("log_weight"))) is None:
        p.add(where, f"attribute log_weight: expected a finite number, got {show(a.get('log_weight'))}")
    return kind, order, intro, w


@dataclass(frozen=True)
class RunAttrs:
    """What a run's attributes say, None where a check failed."""

    kind: str | None
    scalars: dict[str, float | None]
    names: tuple[str, ...] | None
    extra: dict | None


def run_schema(p: Problems, where: str, a: dict) -> RunAttrs:
    """The types of a run's attributes (:data:`~dwl_cli.store.schema.RUN_SCALARS` and the JSON ones)."""
    kind = as_text(a.get("kind"))
    if kind not in RUN_KINDS:
        p.add(where, f"attribute kind is {show(a.get('kind'))}, expected one of {', '.join(RUN_KINDS)}")
    if as_text(a.get("outcome")) not in OUTCOMES:
        p.add(where, f"attribute outcome is {show(a.get('outcome'))}, expected one of {', '.join(OUTCOMES)}")
    for name in RUN_TEXT_ATTRS:
        if as_text(a.get(name)) is None:
            p.add(where, f"attribute {name}: expected a string, got {show(a.get(name))}")
    seed = as_text(a.get("seed"))
    if seed is None or not (seed.isascii() and seed.isdigit()):
        p.add(where, f"attribute seed: expected a decimal string of a seed >= 0, got {show(a.get('seed'))}")
    for name in (n for n, t in RUN_SCALARS.items() if t is int and n != "seed"):
        if as_int(a.get(name)) is None:
            p.add(where, f"attribute {name}: expected an integer, got {show(a.get(name))}")
    scalars = {name: as_float(a.get(name)) for name in RUN_METRICS}
    for name, v in scalars.items():
        if v is None:
            p.add(where, f"attribute {name}: expected a finite number, got {show(a.get(name))}")
    try:
        names = tuple(parse_json(a.get("source_names")))
        if not all(isinstance(n, str) for n in names) or len(set(names)) != len(names):
            raise ValueError("expected distinct source names")
    except (ValueError, TypeError) as e:
        p.add(where, f"attribute source_names: expected a JSON list of source names ({e})")
        names = None
    try:
        extra = parse_json(a.get("extra"))
        if not isinstance(extra, dict):
            raise ValueError("expected a JSON object")
    except (ValueError, TypeError) as e:
        p.add(where, f"attribute extra: {e}")
        extra = None
    return RunAttrs(kind, scalars, names, extra)
