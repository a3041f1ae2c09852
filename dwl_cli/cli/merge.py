"""`dwl merge`: combine shard files, shown as the command they came from would (over :mod:`dwl_cli.app.merge`)."""

from __future__ import annotations

from pathlib import Path
import typer

from dwl_cli.app.settings import MergeSettings
from dwl_cli.cli.common import JsonOpt, LockOpt, QuietOpt, StoreOpt, option, takes
from dwl_cli.cli.evaluate import show_evaluation
from dwl_cli.cli.relearn import show_relearn
from dwl_cli.cli.reproduce import show_results


OPTIONS = {
    "files": typer.Argument(..., metavar="SHARD...", help="The shard files of one sharded command, all N of them."),
    "out": option("--out", help="For reproduce shards: where report.md and summary.json go (default: the shards' directory)."),
    "force": option("--force", help="For reproduce shards: replace a report.md and summary.json already in --out."),
    "lock_timeout": LockOpt,
}


@takes(MergeSettings, OPTIONS, ("files", "store", *list(OPTIONS)[1:], "as_json", "quiet"),
       store=(Path, StoreOpt), as_json=(bool, JsonOpt), quiet=(bool, QuietOpt))
def command(settings: MergeSettings, store: Path, as_json: bool, quiet: bool) -> None:
    """Combine the shard files of `--shard I/N` runs into one store record (or reproduce's report)."""
    del quiet  # no progress to hide; taken so that scripts can pass -q to every command
    from dwl_cli.app.merge import merge  # lazy: start-up time

    res = merge(store, settings)
    if res["kind"] == "evaluation":
        show_evaluation(res["record"], as_json)
    elif res["kind"] == "relearn":
        show_relearn(res["record"], as_json)
    else:
        show_results(res["summary"], settings.out or settings.files[0].parent, as_json)
