"""One version of a store, read in one opening: :func:`snapshot`, and the public readers over it.

A command that reads several parts of a store for one answer (its summary, the points and where they came
from, runs, records) reads them from one :class:`Snapshot`: the store opened once, under one shared lock
(:func:`~dwl_cli.store.journal.read_lock`, taken by :func:`~dwl_cli.store.access.opened`).  A commit by
another process meanwhile does not patch the file a snapshot has open: it copies it and renames the new
version over the store (:mod:`dwl_cli.store.commit`), and the snapshot reads on in the version that was
there when it was opened.  So every part read from one snapshot is of one version; a new snapshot sees the
new one.  Whether the store is sealed (:mod:`dwl_cli.store.seal`) is decided once, when it is opened.

Each ``read_*`` function is one snapshot read for one part (``read_summary(p)`` is ``snap.summary()`` of
a snapshot of ``p``).  What each part is and how it is checked is :mod:`dwl_cli.store.reader`'s.

Every read is guarded (what h5py raises on a damaged file becomes one StoreError naming the store); the
caller's own code inside the ``with`` block is not: its errors stay its own.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import h5py
import numpy as np

from dwl_cli.core.types import Episode, RunTrace
from dwl_cli.store.access import guard, opened, opened_stat, trusted
from dwl_cli.store.points import StoredArray, views_of
from dwl_cli.store.reader import (
    RunSummary,
    StoreSummary,
    episode_of,
    index_texts,
    origins_of,
    points_of,
    records_of,
    run_of,
    source_points,
    summary_of,
)
from dwl_cli.store.values import checked_name
from dwl_cli.store.verify import RawGroup, raw_group


@dataclass(frozen=True, eq=False)
class Snapshot:
    """The store at ``path`` as it was when :func:`snapshot` opened it (``file``, read-only, for the ``with``
    block); ``sealed``: whether its last commit sealed it then.  Each method reads one part of that version
    and checks it as the ``read_*`` function of the same name does (which is one call of it)."""

    file: h5py.File
    path: Path
    sealed: bool

    @contextmanager
    def _reading(self) -> Iterator[h5py.File]:
        """The open file, its reads guarded (:func:`~dwl_cli.store.access.guard`)."""
        if not self.file:
            raise RuntimeError(f"{self.path}: a store snapshot read after its `with` block")  # a caller's bug
        with guard(self.path):
            yield self.file

    @cached_property
    def _rows(self) -> list[bytes] | None:
        """The run index's rows (None in version 1), read once for every run read from this snapshot."""
        with self._reading() as f:
            return index_texts(f, self.path)

    @cached_property
    def _summary(self) -> StoreSummary:
        with self._reading() as f:
            return summary_of(f, self.path, sealed=self.sealed)

    def summary(self) -> StoreSummary:
        """Configs, sources and run summaries (read once per snapshot)."""
        return self._summary

    def points(self, source_name: str) -> tuple[np.ndarray, np.ndarray]:
        """The points of ``source_name``: obs (n, 5) float64 and act (n, 2) float64."""
        with self._reading() as f:
            return source_points(f, self.path, source_name)

    def all_points(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """``{source: (obs (n, 5), act (n, 2))}`` for every source, in insertion order."""
        with self._reading() as f:
            return points_of(f, self.path)

    def stored_points(self) -> dict[str, tuple[StoredArray, StoredArray]]:
        """``{source: (obs (n, 5), act (n, 2))}`` as :class:`~dwl_cli.store.points.StoredArray` views of this
        snapshot's file, read where they lie while the snapshot is open (:mod:`dwl_cli.store.points`)."""
        with self._reading() as f:
            return views_of(f, self.path)

    def point_origins(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """``{source: (origin_run (n,) int64, origin_step (n,) int64)}``: where each point was taken (-1 = none)."""
        with self._reading() as f:
            return origins_of(f, self.path)

    def origins(self) -> dict[str, np.ndarray]:
        """``{source: origin_run (n,) int64}``: the run each point was taken from (-1 for none)."""
        return {name: run for name, (run, _) in self.point_origins().items()}

    def run(self, run_id: int) -> RunTrace:
        """The full trace of run ``run_id``, as it was given to :meth:`Transaction.add_run`."""
        rows = self._rows
        with self._reading() as f:
            return run_of(f, self.path, run_id, rows)

    def runs(self, run_ids: Iterable[int]) -> dict[int, RunTrace]:
        """The full traces of runs ``run_ids`` (each checked as :meth:`run` checks it)."""
        return {run_id: self.run(run_id) for run_id in dict.fromkeys(run_ids)}

    def episodes(self, run_ids: Iterable[int]) -> dict[int, tuple[RunSummary, Episode]]:
        """The summary and episode (the arrays every run has, not the learner's) of runs ``run_ids``, each
        checked as it is read (what `dwl export` needs of the runs its stretches come from)."""
        rows = self._rows
        with self._reading() as f:
            return {run_id: episode_of(f, self.path, run_id, rows) for run_id in dict.fromkeys(run_ids)}

    def records(self, kind: str) -> list[dict]:
        """The payloads of the records of ``kind``, in the order they were put (``[]`` if none)."""
        checked_name("record kind", kind)
        with self._reading() as f:
            return records_of(f, self.path, kind)

    def raw(self) -> RawGroup:
        """The whole store as plain data, without the checks of the other readers (for ``dwl check``)."""
        with self._reading() as f:
            return raw_group(f["/"])


@contextmanager
def snapshot(path: Path) -> Iterator[Snapshot]:
    """The store at ``path`` open for reading for the ``with`` block, as one version (module docstring).

    Refuses (StoreError) a missing path, a directory, a file that is not HDF5 or not a dwl store, a schema
    version this dwl does not read; waits while a commit patches the store in place.  Hold it only as long as
    the reads need: while it is open, every commit to the store copies it instead of patching it.
    """
    path = Path(path)
    with opened(path, "r", path) as f:
        with guard(path):
            sealed = trusted(f, Path(os.path.realpath(path)), opened_stat(f))
        yield Snapshot(f, path, sealed)


@contextmanager
def snapshots(paths: Sequence[Path]) -> Iterator[list[Snapshot]]:
    """A :func:`snapshot` of each store of ``paths``, all open for the ``with`` block (a command over several stores)."""
    with ExitStack() as stack:
        yield [stack.enter_context(snapshot(p)) for p in paths]


# ---------------------------------------------------------------- the public readers: one part, one snapshot
def store_exists(path: Path) -> bool:
    """Whether ``path`` is an existing file (not checked to be a valid store)."""
    return Path(path).is_file()


def read_summary(path: Path) -> StoreSummary:
    """Configs, sources and run summaries of the store at ``path`` (:meth:`Snapshot.summary`)."""
    with snapshot(path) as snap:
        return snap.summary()


def read_points(path: Path, source_name: str) -> tuple[np.ndarray, np.ndarray]:
    """The points of ``source_name``: obs (n, 5) float64 and act (n, 2) float64 (:meth:`Snapshot.points`)."""
    with snapshot(path) as snap:
        return snap.points(source_name)


def read_all_points(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{source: (obs (n, 5), act (n, 2))}`` for every source, in insertion order (:meth:`Snapshot.all_points`)."""
    with snapshot(path) as snap:
        return snap.all_points()


@contextmanager
def stored_points(path: Path) -> Iterator[dict[str, tuple[StoredArray, StoredArray]]]:
    """``{source: (obs (n, 5), act (n, 2))}`` as views of the store open for the ``with`` block
    (:meth:`Snapshot.stored_points`)."""
    with snapshot(path) as snap:
        yield snap.stored_points()


def read_origins(path: Path) -> dict[str, np.ndarray]:
    """``{source: origin_run (n,) int64}``: the run each point was taken from, -1 for none (:meth:`Snapshot.origins`)."""
    with snapshot(path) as snap:
        return snap.origins()


def read_point_origins(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{source: (origin_run (n,), origin_step (n,))}``: where each point was taken (:meth:`Snapshot.point_origins`)."""
    with snapshot(path) as snap:
        return snap.point_origins()


def read_run(path: Path, run_id: int) -> RunTrace:
    """The full trace of run ``run_id`` (:meth:`Snapshot.run`)."""
    with snapshot(path) as snap:
        return snap.run(run_id)


def read_runs(path: Path, run_ids: Iterable[int]) -> dict[int, RunTrace]:
    """The full traces of runs ``run_ids``, read in one opening (:meth:`Snapshot.runs`)."""
    with snapshot(path) as snap:
        return snap.runs(run_ids)


def read_episodes(path: Path, run_ids: Iterable[int]) -> dict[int, tuple[RunSummary, Episode]]:
    """The summary and episode of runs ``run_ids``, read in one opening (:meth:`Snapshot.episodes`)."""
    with snapshot(path) as snap:
        return snap.episodes(run_ids)


def read_records(path: Path, kind: str) -> list[dict]:
    """The payloads of the records of ``kind``, in the order they were put, ``[]`` if none (:meth:`Snapshot.records`)."""
    checked_name("record kind", kind)  # before the store is opened, as before
    with snapshot(path) as snap:
        return snap.records(kind)


def read_raw(path: Path) -> RawGroup:
    """The whole store as plain data, without the checks of the other readers (for ``dwl check``).

    Refuses (StoreError) only what cannot be read at all: a missing path, a directory, a file that
    is not HDF5 or not a dwl store, a schema version this dwl does not read, unreadable HDF5.
    """
    with snapshot(path) as snap:
        return snap.raw()
