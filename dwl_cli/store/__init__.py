"""The store of one experiment (README, "The store"): ``read_summary(path)``; ``with snapshot(path) as snap:
...``; ``transaction(path, change)``; ``verify(path)``."""

from dwl_cli.store.reader import (RunSummary, Snapshot, SourceInfo, StoreSummary, read_all_points, read_point_origins,
                                  read_points, read_records, read_run, read_summary, snapshot, snapshots, store_exists)
from dwl_cli.store.schema import SCHEMA_VERSION, SUPPORTED_VERSIONS, valid_source_name
from dwl_cli.store.verify import Integrity, repair, verify
from dwl_cli.store.writer import TRANSACTION_STAGES, Transaction, remove, transaction

__all__ = ["SCHEMA_VERSION", "SUPPORTED_VERSIONS", "TRANSACTION_STAGES", "Integrity", "RunSummary", "Snapshot", "SourceInfo",
           "StoreSummary", "Transaction", "read_all_points", "read_point_origins", "read_points", "read_records",
           "read_run", "read_summary", "remove", "repair", "snapshot", "snapshots", "store_exists", "transaction",
           "valid_source_name", "verify"]
