"""`dwl export`: the store's sources in the layouts of robomimic and Minari (over :mod:`dwl_cli.app.export`)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Optional

import typer

from dwl_cli.cli.common import JsonOpt, QuietOpt, StoreOpt, choice, emit_rows


def _formats() -> tuple[str, ...]:
    from dwl_cli.app.export import FORMATS  # lazy: start-up time

    return FORMATS


def command(
    out: Path = typer.Argument(..., metavar="OUT", help="robomimic: the HDF5 file to write; minari: the dataset directory (OUT/data/...)."),
    fmt: str = choice(..., "--format", names=_formats, help="robomimic (data/demo_N, mask/<source>, mask/train|valid) or minari (metadata.json, main_data.hdf5)."),
    store: Path = StoreOpt,
    dataset_id: Optional[str] = typer.Option(None, "--dataset-id", help="Minari dataset id (default: dwl/<track>-v0)."),
    valid_fraction: Optional[float] = typer.Option(None, "--valid-fraction", metavar="F", help="robomimic: the share of each source's demos in mask/valid (default 0.1, as split_train_val.py; 0: no split keys)."),
    seed: Optional[int] = typer.Option(None, "--seed", help="robomimic: seed of the train/valid split (default 0)."),
    force: bool = typer.Option(False, "--force", help="Replace OUT if it exists."),
    as_json: bool = JsonOpt,
    quiet: bool = QuietOpt,
) -> None:
    """Export the store's sources for robomimic or Minari: one episode per stretch of a source's points."""
    del quiet  # no progress to hide; taken so that scripts can pass -q to every command
    from dwl_cli.app.export import export  # lazy: start-up time

    rows = export(store, fmt=fmt, out=out, dataset_id=dataset_id, valid_fraction=valid_fraction, seed=seed, force=force)
    emit_rows([dataclasses.asdict(r) for r in rows], as_json, f"{fmt} export -> {out}",
              [("source", "Source"), ("kind", "Kind"), ("episodes", "Episodes"), ("steps", "Steps")])
