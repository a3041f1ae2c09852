"""`dwl merge`: combine shard files, shown as the command they came from would (over :mod:`dwl_cli.app.merge`)."""

from __future__ import annotations

import json
import sys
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
    if res["already_merged"]:
        show_already_merged(res, store, len(settings.files), as_json)
    elif res["kind"] == "evaluation":
        show_evaluation(res["record"], as_json)
    elif res["kind"] == "relearn":
        show_relearn(res["record"], as_json)
    else:
        show_results(res["summary"], res["out"], as_json)


def show_already_merged(res: dict, store: Path, n: int, as_json: bool) -> None:
    """One line: these shards were merged before (a retried job), and nothing was written."""
    kind = res["kind"]
    if as_json:
        where = {"out": str(res["out"])} if kind == "reproduce" else {"store": str(store), "record": res["record"]["record"]}
        sys.stdout.write(json.dumps({"kind": kind, "already_merged": True, **where}) + "\n")
    elif kind == "reproduce":
        typer.echo(f"already merged: {res['out']} holds the report.md and summary.json of these {n} shards; "
                   "nothing was written.")
    else:
        typer.echo(f"already merged as {kind} record {res['record']['record']} of {store} (the same {n} shards); "
                   "nothing was written.")
