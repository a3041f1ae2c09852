"""`dwl plot`: draw a figure of the paper, or one run, into a file (over :mod:`dwl_cli.app.plot`)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
import typer

from dwl_cli.app.settings import PlotSettings
from dwl_cli.cli.common import JsonOpt, QuietOpt, StoreOpt, choice, option, takes
from dwl_cli.experiments.error_bars import ERROR_BARS


def _figures() -> tuple[str, ...]:
    from dwl_cli.app.plot import FIGURES  # lazy: start-up time

    return FIGURES


ErrorBarsOpt = choice("std", "--error-bars", names=lambda: ERROR_BARS,
                      help="Error bars of Figs. 5 and 6: std (one standard deviation), ci (95% interval of the mean) "
                           "or var (variance, the paper's choice).")


OPTIONS = {
    "figure": choice(..., "--figure", names=_figures, help="weights (Fig. 3), performance (Fig. 4), evaluation (Fig. 5), relearn (Fig. 6), or run."),
    "out": typer.Option(..., "--out", help="Output file: .png, .svg or .pdf."),
    "run": option("--run", help="With --figure run: the run to draw."),
    "record": option("--record", metavar="N", show_default=False,
                     help="With --figure evaluation or relearn: the record to draw, 1, 2, ... as "
                          "`dwl evaluate` / `dwl relearn-weights` numbered it (default: the newest)."),
    "error_bars": ErrorBarsOpt,
    "force": option("--force", help="Replace OUT if it exists."),
}


@takes(PlotSettings, OPTIONS, store=(Path, StoreOpt), as_json=(bool, JsonOpt), quiet=(bool, QuietOpt))
def command(settings: PlotSettings, store: Path, as_json: bool, quiet: bool) -> None:
    """Draw a figure of the paper from the store, or one run on the track."""
    del quiet  # no progress to hide; taken so that scripts can pass -q to every command
    from dwl_cli.app.plot import plot  # lazy: start-up time

    written = plot(store, settings)
    if as_json:
        sys.stdout.write(json.dumps({"figure": settings.figure, "run": settings.run, "record": settings.record,
                                     "error_bars": settings.error_bars, "out": str(written)}) + "\n")
        return
    typer.echo(str(written))
