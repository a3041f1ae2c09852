"""The writes of a transaction: :class:`Transaction`, the store open for writing inside
:func:`dwl_cli.store.transaction` (:mod:`dwl_cli.store.commit` makes it durable).

Every write is checked (:mod:`dwl_cli.store.values`) before anything is written, so a refused write
changes nothing; the layout written is :mod:`dwl_cli.store.schema`'s.  The store a transaction
extends was checked against that layout when it was opened (:mod:`dwl_cli.store.reader`: a store its
last commit sealed, as far as the transaction reads or extends it; any other store in full), so a
damaged store is refused, never extended.  A run is written with its row of the run index
(:mod:`dwl_cli.store.index`).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import h5py
import numpy as np

from dwl_cli.core.models import PolicyConfig, to_json
from dwl_cli.core.types import RunTrace
from dwl_cli.errors import InputError
from dwl_cli.store import index
from dwl_cli.store.access import guard
from dwl_cli.store.reader import (
    RunSummary,
    StoreSummary,
    points_of,
    records_of,
    run_of,
    source_group,
    summary_of,
)
from dwl_cli.store.schema import (
    CHUNK,
    NO_RUN,
    PAYLOAD,
    POINT_SETS,
    RUN_METRICS,
    RUN_SCALARS,
    SOURCE_KINDS,
    is_number_key,
    next_number,
    number_key,
)
from dwl_cli.store.values import checked_array, checked_finite, checked_name, last_member, run_arrays

WEIGHT_FLOOR = 1e-300
"""Mean weights below this are saved as its log (a finite log-weight for a weight of 0)."""


class Transaction:
    """The store open for writing inside :func:`transaction`; every write is kept in memory (the overlay) until the commit."""

    def __init__(self, f: h5py.File, path: Path, created: bool = False,
                 runs: tuple[RunSummary, ...] | None = None) -> None:
        self._f = f
        self._path = path
        self.created = created
        """This transaction makes the store (it did not exist when the lock was taken)."""
        self._runs = runs  # the runs as the transaction was opened with them: they change only by add_run

    @property
    def summary(self) -> StoreSummary:
        """The state inside the transaction, including the writes made so far."""
        with guard(self._path):
            s = summary_of(self._f, self._path, self._runs)
        self._runs = s.runs
        return s

    @property
    def runs(self) -> tuple[RunSummary, ...] | None:
        """Every run's summary as the transaction has them, its own runs added (None where it has not read them)."""
        return self._runs

    def points(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """``{source: (obs (n, 5), act (n, 2))}`` inside the transaction, in insertion order."""
        with guard(self._path):
            return points_of(self._f, self._path)

    def run(self, run_id: int) -> RunTrace:
        """The full trace of run ``run_id`` inside the transaction."""
        with guard(self._path):
            return run_of(self._f, self._path, run_id)

    def records(self, kind: str) -> list[dict]:
        """The payloads of the records of ``kind`` inside the transaction."""
        checked_name("record kind", kind)
        with guard(self._path):
            return records_of(self._f, self._path, kind)

    def next_run_id(self) -> int:
        """The id :meth:`add_run` gives the next run: one past the highest stored (1 in an empty store)."""
        if self._runs is not None:
            return max((r.run_id for r in self._runs), default=0) + 1
        with guard(self._path):
            return next_number(self._f["runs"])

    def set_policy(self, policy: PolicyConfig) -> None:
        """Record the policy settings: the command that creates the store, once its data are in (the
        bandwidth chosen from them)."""
        self._f.attrs["policy"] = to_json(policy)

    def add_source(self, name: str, kind: str, description: str = "", introduced_run: int | None = None,
                   log_weight: float = 0.0) -> None:
        """Add an empty source; a name already in the store is refused."""
        if checked_name("source", name) in self._f["sources"]:
            raise InputError(f"{self._path}: already has a source '{name}'; choose another source name.")
        if kind not in SOURCE_KINDS:
            raise InputError(f"source '{name}': kind {kind!r} must be one of {', '.join(SOURCE_KINDS)}.")
        if introduced_run is not None and (not isinstance(introduced_run, int) or introduced_run < 0):
            raise InputError(f"source '{name}': introduced_run must be a run id (>= 0) or None.")
        w = checked_finite(f"source '{name}': log_weight", log_weight)
        order = len(self._f["sources"])
        g = self._f["sources"].create_group(name)
        g.attrs.update(kind=kind, description=description, log_weight=w, order=order,
                       introduced_run=NO_RUN if introduced_run is None else introduced_run)
        for ds, spec in POINT_SETS.items():
            g.create_dataset(ds, shape=spec.shape_for(n=0), maxshape=spec.shape_for(), chunks=spec.shape_for(n=CHUNK),
                             dtype=spec.dtype)

    def add_points(self, source: str, obs: np.ndarray, act: np.ndarray, run_id: int | None = None,
                   steps: np.ndarray | None = None) -> None:
        """Append obs (n, 5) and act (n, 2) to ``source``, taken from run ``run_id`` at ``steps`` (n,)."""
        g = source_group(self._f, source, self._path)
        field = f"points of source '{source}'"
        o = checked_array(f"{field}: obs", obs, POINT_SETS["obs"].shape_for())
        n = o.shape[0]
        new = {"obs": o, "act": checked_array(f"{field}: act", act, POINT_SETS["act"].shape_for(n=n)),
               "origin_run": np.full(n, NO_RUN if run_id is None else run_id, np.int64),
               "origin_step": np.full(n, NO_RUN, np.int64) if steps is None
               else checked_array(f"{field}: steps", steps, POINT_SETS["origin_step"].shape_for(n=n), True)}
        if run_id is not None and number_key(run_id) not in self._f["runs"]:
            raise InputError(f"{field}: run_id {run_id} is not a stored run.")
        for ds, values in new.items():
            g[ds].resize(g[ds].shape[0] + n, axis=0)
            g[ds][g[ds].shape[0] - n:] = values

    def add_run(self, trace: RunTrace) -> int:
        """Store ``trace`` as the next run (:meth:`next_run_id`); return its id."""
        arrays, e = run_arrays(trace), trace.episode
        scalars = {k: checked_finite(f"run: {k}", getattr(e, k)) for k in RUN_METRICS}
        try:
            extra = json.dumps(dict(trace.extra), sort_keys=True)
        except (TypeError, ValueError) as err:
            raise InputError(f"run: extra is not JSON-serialisable ({err}).") from None
        run_id = self.next_run_id()
        attrs = dict(run_id=run_id, kind=trace.kind, source=trace.source or "", driver=trace.driver,
                     seed=str(int(trace.seed)), run_index=int(trace.run_index), track=trace.track,
                     outcome=e.outcome, steps=int(arrays["obs"].shape[0]), extra=extra,
                     source_names=json.dumps(list(trace.source_names)), **scalars)
        row = index.row_text(attrs)
        g = self._f["runs"].create_group(number_key(run_id))
        index.append(self._f, row)  # the run's attributes: their one home
        for name, values in arrays.items():
            g.create_dataset(name, data=values)
        if trace.keys is not None:
            g.create_dataset("keys", data=list(trace.keys), dtype=h5py.string_dtype())
        if self._runs is not None:  # what a reader makes of the attributes just written
            self._runs = (*self._runs, RunSummary(source=attrs["source"] or None, extra=json.loads(extra),
                                                  **{k: t(attrs[k]) for k, t in RUN_SCALARS.items()}))
        return run_id

    def set_log_weights(self, weights: dict[str, float]) -> None:
        """Set the log-weights of the named sources (the others keep theirs); all must be finite."""
        groups = {n: source_group(self._f, n, self._path) for n in weights}
        checked = {n: checked_finite(f"log-weight of source '{n}'", w) for n, w in weights.items()}
        for n, w in checked.items():
            groups[n].attrs["log_weight"] = w

    def save_mean_weights(self, sources: Sequence[str], mean: Sequence[float]) -> None:
        """Make the mean relearned weights (``mean[i]`` of ``sources[i]``, not logs) the store's:
        log-weights log(max(w, :data:`WEIGHT_FLOOR`))."""
        self.set_log_weights({n: float(np.log(max(w, WEIGHT_FLOOR))) for n, w in zip(sources, mean)})

    def put_record(self, kind: str, payload: dict) -> int:
        """Store the JSON-serialisable ``payload`` as the next record of ``kind``; return its number."""
        checked_name("record kind", kind)
        try:
            text = json.dumps(payload, sort_keys=True, allow_nan=False)
        except (TypeError, ValueError) as err:
            raise InputError(f"record '{kind}': payload is not JSON without NaN/infinity ({err}).") from None
        g = self._f["records"].require_group(kind)
        last = last_member(g)  # six-digit numbers: the last by name is the highest (every name read only if not)
        n = 1 if last is None else int(last) + 1 if is_number_key(last) else next_number(g)
        g.create_group(number_key(n)).attrs[PAYLOAD] = text
        return n
