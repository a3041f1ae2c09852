"""The HDF5 store of one experiment: what it holds, how it is read, how it changes.

Only this package and :mod:`dwl_cli.io.formats` (the robomimic and Minari files, which are not the
store) import h5py.  The package is cut by what each module owns:

* :mod:`~dwl_cli.store.schema`: the layout, defined once (groups, attributes, datasets with their
  shapes and dtypes, record kinds, source names, numbering), read by everything below and by
  ``dwl check``;
* :mod:`~dwl_cli.store.values`: values checked against the schema before they are written;
* :mod:`~dwl_cli.store.access`: opening a store and looking into it, every h5py call guarded;
* :mod:`~dwl_cli.store.snapshot`: one version of a store read in one opening (:func:`snapshot`), and the
  public readers (``read_summary``, ``read_all_points``, ...), each one part of a snapshot;
* :mod:`~dwl_cli.store.reader`: the parts of an open store: the summary, points, runs, records, each checked;
* :mod:`~dwl_cli.store.points`: a store's points read where they lie, a column at a time (a big store's policy);
* :mod:`~dwl_cli.store.index`: the run index, what the summary reads instead of every run;
* :mod:`~dwl_cli.store.seal`: the seal of a commit, what lets a reader trust a store without checking every run;
* :mod:`~dwl_cli.store.overlay`: the new version of a store made without reading or writing what does not change;
* :mod:`~dwl_cli.store.writer`: :class:`Transaction`, the writes of one transaction;
* :mod:`~dwl_cli.store.commit`: :func:`transaction`, the lock / change in memory / commit protocol;
* :mod:`~dwl_cli.store.journal`: commits in place under a rollback journal, and the readers' shared lock;
* :mod:`~dwl_cli.store.signals`: Ctrl-C held where the protocol must not be cut;
* :mod:`~dwl_cli.store.locking`: the inter-process lock;
* :mod:`~dwl_cli.store.verify`: the structural checks of ``dwl check`` on the raw store.

Callers use the names re-exported here: ``from dwl_cli import store; store.read_summary(path)``,
``with store.snapshot(path) as snap: snap.summary(); snap.all_points()`` (several parts of one version),
``with store.transaction(path) as tx: tx.add_run(trace)``.
"""

from dwl_cli.store.commit import TRANSACTION_STAGES, remove, temp_files, transaction
from dwl_cli.store.points import StoredArray
from dwl_cli.store.reader import RunSummary, SourceInfo, StoreSummary
from dwl_cli.store.schema import (
    SCHEMA_VERSION,
    SUPPORTED_VERSIONS,
    valid_source_name,
)
from dwl_cli.store.snapshot import (
    Snapshot,
    read_all_points,
    read_episodes,
    read_origins,
    read_point_origins,
    read_points,
    read_raw,
    read_records,
    read_run,
    read_runs,
    read_summary,
    snapshot,
    snapshots,
    store_exists,
    stored_points,
)
from dwl_cli.store.verify import RawGroup
from dwl_cli.store.writer import Transaction

__all__ = ["SCHEMA_VERSION", "SUPPORTED_VERSIONS", "TRANSACTION_STAGES", "RawGroup", "RunSummary", "Snapshot", "SourceInfo",
           "StoreSummary", "StoredArray", "Transaction", "read_all_points", "read_episodes", "read_origins", "read_point_origins",
           "read_points", "read_raw", "read_records", "read_run", "read_runs", "read_summary", "remove", "snapshot", "snapshots",
           "store_exists", "stored_points", "temp_files", "transaction", "valid_source_name"]
