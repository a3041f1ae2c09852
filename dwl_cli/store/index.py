"""The run index (schema version 2): every run's attributes in one dataset, ``/run_index``, their one
home, so that the store's summary is one read, not one group per run.

Row ``i`` is the attributes of run ``i + 1`` as one JSON object (:data:`~dwl_cli.store.schema.RUN_ATTRS`:
integers, finite numbers, strings; ``seed``, ``source_names`` and ``extra`` as the strings a version-1
run group holds them as).  :meth:`~dwl_cli.store.writer.Transaction.add_run` writes the row with the
run's group (its arrays), in the same transaction; a version-1 store's run groups give their attributes
to the index at its next write (:func:`create`).  A row is checked as a run's attributes are
(:func:`row_problems`: :func:`~dwl_cli.store.values.run_schema`, and its run id).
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


def create(f: h5py.File, texts: Iterable[str]) -> None:
    """Write the run index of ``f`` with ``texts``, one row per run in order (a version-1 store's migration)."""
    rows = list(texts)
    f.create_dataset(RUN_INDEX, data=np.array(rows, dtype=object), dtype=h5py.string_dtype(),
                     shape=INDEX.shape_for(r=len(rows)), maxshape=INDEX.shape_for(), chunks=(INDEX_CHUNK,))


def append(f: h5py.File, text: str) -> None:
    """Add the row of the next run to the run index of ``f``."""
    ds = f[RUN_INDEX]
    n = ds.shape[0]
    ds.resize(n + 1, axis=0)
    ds[n] = text
