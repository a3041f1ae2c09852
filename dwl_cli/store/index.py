"""The run index (schema version 2): every run's attributes in one dataset, ``/run_index``, their one
home, so that the store's summary is one read, not one group per run.

The index is UTF-8 JSON lines in one byte dataset: line ``i`` (a row) is the attributes of run ``i + 1`` as
one JSON object (:data:`~dwl_cli.store.schema.RUN_ATTRS`:
integers, finite numbers, strings; ``seed``, ``source_names`` and ``extra`` as the strings a version-1
run group holds them as).  :meth:`~dwl_cli.store.writer.Transaction.add_run` writes the row with the
run's group (its arrays), in the same transaction; a version-1 store's run groups give their attributes
to the index at its next write (:func:`create`).  A row is checked as a run's attributes are
(:func:`row_problems`: :func:`~dwl_cli.store.values.run_schema`, and its run id).  Bytes, not a dataset of
strings: HDF5 keeps each appended string in a heap of its own, so a string per commit would make the
index a thousand small reads after a thousand commits.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from typing import Any

import h5py
import numpy as np

from dwl_cli.store.schema import INDEX, INDEX_CHUNK, RUN_ATTRS, RUN_INDEX
from dwl_cli.store.values import Problems, RunAttrs, as_int, run_schema


def _plain(v: Any) -> Any:
    """A stored attribute value as JSON holds it (numpy scalars as Python numbers)."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating):
        return float(v)
    return v


def row_text(attrs: Mapping[str, Any]) -> str:
    """The index row of a run whose group has the attributes ``attrs`` (checked ones: finite numbers)."""
    return json.dumps({k: _plain(attrs[k]) for k in RUN_ATTRS}, sort_keys=True, allow_nan=False)


def parse_row(text: Any) -> dict:
    """An index row parsed (ValueError if it is not a JSON object of text)."""
    if isinstance(text, bytes):
        text = text.decode("utf-8")  # UnicodeDecodeError is a ValueError
    if not isinstance(text, str):
        raise ValueError(f"expected JSON text, got {type(text).__name__}")
    row = json.loads(text)
    if not isinstance(row, dict):
        raise ValueError("expected a JSON object")
    return row


def row_problems(p: Problems, run_id: int, row: dict) -> RunAttrs:
    """What is wrong with the index row of run ``run_id``: the types of a run's attributes, its run id."""
    where = f"run {run_id}"
    if unknown := sorted(set(row) - set(RUN_ATTRS)):
        p.add(where, f"unknown attributes {unknown}")
    attrs = run_schema(p, where, row)
    if (stored := as_int(row.get("run_id"))) is not None and stored != run_id:
        p.add(where, f"attribute run_id is {stored}, expected {run_id} (row {run_id - 1} of the run index)")
    return attrs


def rows_of(data: Any) -> list[bytes]:
    """The rows (JSON lines, without their newlines) of the run index's bytes ``data`` (ValueError if the
    bytes are not lines of UTF-8 text)."""
    raw = np.asarray(data, dtype=np.uint8).tobytes()
    if not raw:
        return []
    if not raw.endswith(b"\n"):
        raise ValueError("the last line does not end with a newline")
    raw.decode("utf-8")  # UnicodeDecodeError is a ValueError
    return raw[:-1].split(b"\n")


def _bytes(texts: Iterable[str | bytes]) -> np.ndarray:
    return np.frombuffer(b"".join((t.encode() if isinstance(t, str) else t) + b"\n" for t in texts), dtype=np.uint8)


def create(f: h5py.File, texts: Iterable[str | bytes]) -> None:
    """Write the run index of ``f`` with ``texts``, one row per run in order (a new store, a version-1 store's
    migration)."""
    data = _bytes(texts)
    f.create_dataset(RUN_INDEX, data=data, shape=INDEX.shape_for(b=len(data)), maxshape=INDEX.shape_for(),
                     chunks=(INDEX_CHUNK,), dtype=INDEX.dtype)


def append(f: h5py.File, text: str) -> None:
    """Add the row of the next run to the run index of ``f``."""
    ds, data = f[RUN_INDEX], _bytes([text])
    n = ds.shape[0]
    ds.resize(n + len(data), axis=0)
    ds[n:] = data


def rows(f: h5py.File) -> list[bytes]:
    """The rows of the run index of ``f``, as stored (for tools and tests that edit it by hand)."""
    return rows_of(f[RUN_INDEX][()])


def rewrite(f: h5py.File, texts: Iterable[str | bytes]) -> None:
    """Replace the run index of ``f`` with ``texts`` (for tools and tests that edit it by hand)."""
    data = _bytes(texts)
    ds = f[RUN_INDEX]
    ds.resize(len(data), axis=0)
    ds[:] = data
