"""Opening a store and looking into it, every h5py call guarded: the file opened and version-checked
(:func:`opened`), whether its last commit sealed it (:func:`trusted`, :mod:`dwl_cli.store.seal`), and
its members and datasets, each refused with a :class:`~dwl_cli.errors.StoreError` naming the store and
the field when it is not what a dwl writer writes (:func:`want`, :func:`dataset`, :func:`array`, ...),
for the readers (:mod:`dwl_cli.store.reader`).

Members are opened with h5py's low-level calls (:func:`~dwl_cli.store.values.member_of`): a store has
several objects per run, and h5py's high-level lookups cost tens of microseconds each.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from pydantic import BaseModel, ValidationError

from dwl_cli import __version__
from dwl_cli.errors import InputError, StoreError
from dwl_cli.io.files import HDF5_SIGNATURE, read_signature
from dwl_cli.store.journal import journal_path, read_lock
from dwl_cli.store.schema import FORMAT, SUPPORTED_VERSIONS, Array, is_number_key
from dwl_cli.store.seal import is_sealed
from dwl_cli.store.values import (
    H5_ERRORS,
    Problems,
    as_text,
    checked_array,
    has_member,
    kind_of_member,
    layout_problem,
    member_of,
    member_problem,
    parse_json,
    stored_of,
    values_of,
)


# ---------------------------------------------------------------- opening
def check_path(path: Path) -> None:
    """Refuse a directory or a missing path with a StoreError saying what to pass instead."""
    if path.is_dir():
        raise StoreError(f"{path}: is a directory, not a dwl store. Pass the store file with --store.")
    if not path.exists():
        raise StoreError(f"{path}: no such store. Create one with `dwl demonstrate --store {path}` first.")


@contextmanager
def guard(path: Path) -> Iterator[None]:
    """Turn what h5py, json and pydantic raise on a damaged store into one StoreError."""
    try:
        yield
    except H5_ERRORS as e:
        raise StoreError(f"{path}: damaged dwl store ({e}). Restore it from a backup or start a new store.") from None


@contextmanager
def opened(file: Path, mode: str, path: Path) -> Iterator[h5py.File]:
    """The store file ``file`` open and version-checked, under a shared lock that no commit in place
    passes (:func:`~dwl_cli.store.journal.read_lock`); errors name ``path``."""
    check_path(file)
    try:
        head = read_signature(file)
    except OSError as e:
        raise StoreError(f"{path}: cannot be read ({e.strerror}).") from None
    if head != HDF5_SIGNATURE and not journal_path(Path(os.path.realpath(file))).exists():
        raise StoreError(f"{path}: not a dwl store (not an HDF5 file). Check the path or pass --store.")
    with read_lock(Path(os.path.realpath(file)), path) as name:  # no commit patches it while it is open
        if head != HDF5_SIGNATURE and read_signature(file) != HDF5_SIGNATURE:  # after a killed commit was put back
            raise StoreError(f"{path}: not a dwl store (not an HDF5 file). Check the path or pass --store.")
        with guard(path):
            f = _h5_open(name, mode)
        with f:
            with guard(path):
                if f.attrs.get("format") != FORMAT or "schema_version" not in f.attrs:
                    raise StoreError(f"{path}: not a dwl store (no schema_version attribute). Check the path or pass --store.")
                if (v := int(f.attrs["schema_version"])) not in SUPPORTED_VERSIONS:
                    raise StoreError(
                        f"{path}: the store has schema version {v}, but this dwl ({__version__}) reads schema versions "
                        f"{', '.join(map(str, SUPPORTED_VERSIONS))}; use the dwl that wrote it, or start a new store."
                    )
            yield f


_SAME_FILE_OTHER_LOCKING = "flag values don't match"
"""The end of HDF5's refusal to open a file again in a process that has it open with other file-locking
flags ("file locking flag values don't match", "file locking 'ignore disabled locks' flag values don't match")."""

_OTHER_LOCKINGS: tuple[bool | str | None, ...] = (None, True, "best-effort")
"""h5py's file-locking settings other than dwl's own (False): HDF5's default (None), on (True), and on
unless the file system has no locks ("best-effort")."""


def _h5_open(name: str | Path, mode: str) -> h5py.File:
    """``name`` open by h5py without HDF5's own file locking (dwl's shared lock is held: :func:`opened`); or,
    if this process has the file open already with HDF5's locking (a Python user's ``h5py.File(store)``
    beside a dwl call), with that handle's settings: HDF5 opens a file once per process, and refuses a
    second opening of it with other locking flags."""
    try:
        return h5py.File(name, mode, locking=False)
    except OSError as e:
        if _SAME_FILE_OTHER_LOCKING not in str(e):
            raise
        refusal = e
    for locking in _OTHER_LOCKINGS:
        try:
            return h5py.File(name, mode, locking=locking)
        except OSError as e:
            if _SAME_FILE_OTHER_LOCKING not in str(e):
                raise
    raise refusal


def version_of(f: h5py.File) -> int:
    """The schema version of an open store (checked by :func:`opened`)."""
    return int(f.attrs["schema_version"])


def trusted(f: h5py.File, real: Path, st: os.stat_result | None) -> bool:
    """Whether the open store ``f``, the file ``real`` as ``fstat`` gave ``st``, is sealed by its last commit
    (:mod:`dwl_cli.store.seal`) and has a run index: then it is read as sound where it is not read."""
    return st is not None and version_of(f) >= 2 and is_sealed(real, st)


def opened_stat(f: h5py.File) -> os.stat_result | None:
    """``fstat`` of the file HDF5 opened (None if the driver does not say)."""
    try:
        return os.fstat(f.id.get_vfd_handle())
    except (OSError, TypeError, ValueError, RuntimeError):
        return None


# ---------------------------------------------------------------- refusals
def json_attr(path: Path, what: str, text: Any) -> Any:
    """A stored JSON attribute parsed; a damaged-store StoreError naming it if it is not JSON dwl can read."""
    try:
        return parse_json(text)
    except ValueError as e:
        raise damaged(path, f"{what} is not readable JSON ({e})") from None


def config(model: type[BaseModel], f: h5py.File, name: str, path: Path) -> Any:
    try:
        return model.model_validate(json_attr(path, f"attribute {name}", f.attrs[name]))
    except ValidationError as e:
        err = e.errors()[0]
        where = ".".join(map(str, err["loc"]))
        raise StoreError(f"{path}: stored {name} settings are invalid ({where + ': ' if where else ''}{err['msg']}); "
                         "start a new store.") from None


def damaged(path: Path, what: str) -> StoreError:
    """The refusal of a store holding ``what``, which no dwl writer writes."""
    return StoreError(f"{path}: damaged dwl store: {what}; no dwl writes that. "
                      f"Run `dwl check --store {path}` for the full list, and restore the store from a backup.")


def refuse(path: Path, p: Problems) -> None:
    """A damaged-store StoreError naming the first of the problems found, if any."""
    if p.items:
        raise damaged(path, p.items[0] + (f" (and {len(p.items) - 1} more)" if len(p.items) > 1 else ""))


def stored_values(path: Path, field: str, a: Any, shape: tuple[int | None, ...]) -> np.ndarray:
    """Stored numbers checked like written ones (shape, finite), as a StoreError naming ``path``."""
    if (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.ndim == len(shape)
            and all(s is None or s == d for s, d in zip(shape, a.shape)) and np.isfinite(a).all()):
        return a  # what checked_array gives, without its copy (a big store's points are read once)
    try:
        return checked_array(field, a, shape, tail="")
    except InputError as e:
        raise damaged(path, str(e).rstrip(".")) from None


# ---------------------------------------------------------------- members and layouts, checked
def want(path: Path, where: str, g: h5py.Group, name: str, want: str) -> Any:
    """Member ``name`` of ``g``, a ``want`` ("group" or "dataset") in this file; else a StoreError naming it."""
    item = member_of(g, name)
    if (kind := kind_of_member(item)) != want:
        raise damaged(path, f"{where}: {member_problem(f'/{name}' if g.name == '/' else name, kind, want)}")
    return item


def _dataset_id(g: h5py.Group, name: str) -> h5py.h5d.DatasetID | None:
    """Member ``name`` of ``g`` as a low-level dataset id if it is a hard link to a dataset, else None (for
    :func:`want` to say what it is instead)."""
    key = name.encode("utf-8", "surrogateescape")
    if not g.id.links.exists(key) or g.id.links.get_info(key).type != h5py.h5l.TYPE_HARD:
        return None
    obj = h5py.h5o.open(g.id, key)
    return obj if isinstance(obj, h5py.h5d.DatasetID) else None


def dataset(path: Path, where: str, g: h5py.Group, name: str, spec: Array, extendable: bool = False,
             **lengths: int | None) -> h5py.Dataset:
    """Dataset ``name`` of ``g``, stored as ``spec`` says (:func:`~dwl_cli.store.values.layout_problem`)."""
    ds = want(path, where, g, name, "dataset")
    if problem := layout_problem(name, stored_of(ds), spec, extendable, **lengths):
        raise damaged(path, f"{where}: {problem}")
    return ds


def array(path: Path, where: str, g: h5py.Group, name: str, spec: Array, **lengths: int | None) -> np.ndarray:
    """The values of dataset ``name`` of ``g``, stored as ``spec`` says (as :func:`dataset` checks it)."""
    ds = _dataset_id(g, name) or want(path, where, g, name, "dataset")
    if problem := layout_problem(name, stored := stored_of(ds), spec, False, **lengths):
        raise damaged(path, f"{where}: {problem}")
    return values_of(ds, stored)


def has(g: h5py.Group, name: str) -> bool:
    return has_member(g, name)


def group(f: h5py.File, path: Path, name: str) -> h5py.Group:
    """The group ``name`` of :data:`~dwl_cli.store.schema.GROUPS` under the root."""
    return want(path, "store", f, name, "group")


def members(path: Path, g: h5py.Group) -> list[tuple[str, h5py.Group]]:
    """The members of ``g`` (/sources, /runs, /records or a kind of record), each a group in this file."""
    out = []
    for name in g:
        if as_text(name) is None:
            raise damaged(path, f"{g.name}: the name {name!r} is not UTF-8 text")
        out.append((name, want(path, g.name, g, name, "group")))
    return out


def numbered(path: Path, g: h5py.Group, what: str) -> list[tuple[int, h5py.Group]]:
    """The members of ``g`` (/runs, or a kind of record) by number: groups named by six-digit numbers."""
    out = []
    for key, member in members(path, g):
        if not is_number_key(key):
            raise damaged(path, f"{g.name}: {key!r} is not a six-digit {what} number")
        out.append((int(key), member))
    return sorted(out, key=lambda t: t[0])
