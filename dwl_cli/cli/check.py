"""`dwl check`: verify a store and list every problem found (over :mod:`dwl_cli.app.check`)."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import typer

from dwl_cli.app.settings import CheckSettings
from dwl_cli.cli.common import JsonOpt, QuietOpt, StoreOpt, option, takes
from dwl_cli.errors import WorkError


@takes(CheckSettings, {"repair": option("--repair", help="Remove what killed writers left (files no version uses, "
                                                           "unchanged for an hour).")},
       ("store", "as_json", "quiet", "repair"), store=(Path, StoreOpt), as_json=(bool, JsonOpt), quiet=(bool, QuietOpt))
def command(settings: CheckSettings, store: Path, as_json: bool, quiet: bool) -> None:
    """Verify a store: every checksum, the log, shapes, dtypes, finite values, sources, weights, every weight update."""
    from dwl_cli.app.check import check_store  # lazy: start-up time
    from dwl_cli.cli.progress import progress_bar  # lazy: start-up time

    with progress_bar("checking", quiet) as bar:
        r = check_store(store, settings, progress=bar.progress)
    if as_json:
        d = {k: str(v) if isinstance(v, Path) else v for k, v in dataclasses.asdict(r).items()}
        sys.stdout.write(json.dumps({**d, "ok": r.ok}) + "\n")
    else:
        typer.echo(f"{r.path}: schema {r.schema_version}, "
                   + ((f"version {r.version}, created by dwl {r.dwl_version}"
                       + (f", last written by dwl {r.written_by}" if r.written_by else "")
                       + f"; {r.sources} sources, {r.points} points, {r.runs} runs, {r.records} records; "
                       f"{r.updates_checked} weight updates recomputed") if r.version else "its log cannot be read to its end")
                   + (f"; {r.removed} files of killed writers removed" if r.removed else "")
                   + (f"; {r.garbage} files no version uses (`dwl check --repair` removes them)" if r.garbage else ""))
        for problem in r.problems:
            typer.echo(f"problem: {problem}")
        if r.ok:
            typer.echo("ok: the store is sound")
    if not r.ok:
        raise WorkError(f"{r.path}: {len(r.problems)} problem(s) found (listed on stdout); "
                        "restore the store from a backup or start a new one.")
