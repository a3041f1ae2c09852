"""A store's points read where they lie: for a policy over a big store, without a copy of every point.

:meth:`Snapshot.stored_points <dwl_cli.store.snapshot.Snapshot.stored_points>` (and
:func:`~dwl_cli.store.snapshot.stored_points`, its one-part use) gives ``{source: (obs, act)}`` as
:func:`~dwl_cli.store.snapshot.read_all_points` does, but each array is a :class:`StoredArray`: a view
of the dataset in the open file, read one column at a time (:meth:`StoredArray.column`) by the one
reader that wants that, the kernel policy
(:class:`~dwl_cli.core.policy.SourceKernel` scales and sorts its points a dimension at a time into
its own arrays).  So a policy over N points costs its own copy and a column, not its copy and every
point read first (at 5M points, 280 MB less).  Anything else gets the whole array, checked as
:func:`~dwl_cli.store.snapshot.read_all_points` checks it: ``numpy.asarray`` of one, or pickling one
(to a worker process), reads it.

The arrays read the snapshot's open file: the version of the store that was there when the snapshot
opened it, even if a writer replaces the store meanwhile (:mod:`dwl_cli.store.snapshot`), so every
source's points come from one version, the version of everything else read from that snapshot.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import h5py
import numpy as np

from dwl_cli.store.access import damaged, dataset, guard, stored_values
from dwl_cli.store.reader import source_groups
from dwl_cli.store.schema import POINT_SETS


class StoredArray:
    """An (n, d) float64 dataset of an open store: ``shape``, ``len``, ``column(k)`` and the whole array
    through ``numpy.asarray``, each read checked (finite; a damaged-store StoreError naming it)."""

    ndim = 2
    dtype = np.dtype(np.float64)

    def __init__(self, path: Path, field: str, ds: h5py.Dataset):
        self._path, self._field, self._ds = path, field, ds
        self.shape: tuple[int, int] = tuple(int(s) for s in ds.shape)  # type: ignore[assignment]

    def __len__(self) -> int:
        return self.shape[0]

    def column(self, k: int) -> np.ndarray:
        """Column ``k``: (n,) float64, read from the file."""
        with guard(self._path):
            c = np.asarray(self._ds[:, k], dtype=np.float64)
        if not np.isfinite(c).all():
            np.asarray(self)  # raises the StoreError reading the whole array raises, naming the first bad value
            raise damaged(self._path, f"{self._field}: column {k} holds a value that is not finite")  # not reached
        return c

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        with guard(self._path):
            a = self._ds[()]
        a = stored_values(self._path, self._field, a, self.shape)
        return a if dtype is None else a.astype(dtype, copy=False)

    def __reduce__(self):
        return (np.asarray, (np.asarray(self),))  # a worker gets the array itself


def views_of(f: h5py.File, path: Path) -> dict[str, tuple[StoredArray, StoredArray]]:
    """``{source: (obs (n, 5), act (n, 2))}`` of every source of the open store ``f``, in insertion order, as
    :class:`StoredArray` views (the datasets' layouts checked), valid while ``f`` is open."""
    out = {}
    for name, g in source_groups(f, path):
        where = f"source '{name}'"
        obs = dataset(path, where, g, "obs", POINT_SETS["obs"])
        act = dataset(path, where, g, "act", POINT_SETS["act"], n=obs.shape[0])
        out[name] = (StoredArray(path, f"{where}: obs", obs), StoredArray(path, f"{where}: act", act))
    return out
