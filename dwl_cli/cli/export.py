"""`dwl export`: the store's sources in the layouts of robomimic, Minari and LeRobot (over :mod:`dwl_cli.app.export`)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
import typer

from dwl_cli.app.settings import ExportSettings
from dwl_cli.cli.common import JsonOpt, QuietOpt, StoreOpt, choice, emit_rows, option, takes


def _formats() -> tuple[str, ...]:
    from dwl_cli.app.export import FORMATS  # lazy: start-up time

    return FORMATS


OPTIONS = {
    "out": typer.Argument(..., metavar="OUT", help="robomimic: the HDF5 file to write; minari: the dataset directory (OUT/data/...); lerobot: the dataset directory (OUT/meta, OUT/data)."),
    "format": choice(..., "--format", names=_formats, help="robomimic (data/demo_N, mask/<source>, mask/train|valid), minari (metadata.json, main_data.hdf5) or lerobot (v3.0: meta/info.json, data/chunk-000/file-000.parquet)."),
    "dataset_id": option("--dataset-id", help="Minari dataset id (default: dwl/<track>-v0)."),
    "valid_fraction": option("--valid-fraction", metavar="F", help="robomimic: the share of each source's demos in mask/valid (default 0.1, as split_train_val.py; 0: no split keys)."),
    "seed": option("--seed", help="robomimic: seed of the train/valid split (default 0)."),
    "force": option("--force", help="Replace OUT if it exists."),
    "weights": option("--weights", metavar="learned|equal|RECORD",
                      help="lerobot: a per-frame sample weight column, its source's weight (w / the largest w): the store's learned weights, equal ones (1), or a weights record of `dwl weigh` (its number or method)."),
}


@takes(ExportSettings, OPTIONS, ("out", "format", "store", *list(OPTIONS)[2:], "as_json", "quiet"),
       store=(Path, StoreOpt), as_json=(bool, JsonOpt), quiet=(bool, QuietOpt))
def command(settings: ExportSettings, store: Path, as_json: bool, quiet: bool) -> None:
    """Export the store's sources for robomimic, Minari or LeRobot: one episode per stretch of a source's points."""
    from dwl_cli.app.export import export  # lazy: start-up time
    from dwl_cli.cli.progress import progress_bar  # lazy: start-up time

    with progress_bar("exporting", quiet) as bar:
        rows = export(store, settings, progress=bar.progress)
    emit_rows([dataclasses.asdict(r) for r in rows], as_json, f"{settings.format} export -> {settings.out}",
              [("source", "Source"), ("kind", "Kind"), ("episodes", "Episodes"), ("steps", "Steps")])
