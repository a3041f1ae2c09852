"""`dwl practice`: the learner's practice runs, one output line each (over :mod:`dwl_cli.app.practice`).

Also the line format of a practice run and the ``--advisor`` choice, which `dwl advise` shares.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from dwl_cli.cli.common import (
    AdviceSourceOpt,
    ConfirmSourceOpt,
    EtaOpt,
    GammaOpt,
    JsonOpt,
    JudgeOpt,
    LockOpt,
    QuietOpt,
    SeedOpt,
    SelectOpt,
    StoreOpt,
    UpdateOpt,
    choice,
    option,
    takes,
    terminal_width,
)
from dwl_cli.app.settings import PracticeSettings

if TYPE_CHECKING:
    from dwl_cli.app.practice import PracticeRow


def advisors() -> tuple[str, ...]:
    from dwl_cli.app.practice import ADVISORS  # lazy: start-up time

    return ADVISORS


def _practice_advisors() -> tuple[str, ...]:
    from dwl_cli.app.practice import PRACTICE_ADVISORS  # lazy: start-up time

    return PRACTICE_ADVISORS


def _entry_weights() -> tuple[str, ...]:
    from dwl_cli.app.common import ENTRY_WEIGHTS  # lazy: start-up time

    return ENTRY_WEIGHTS


def practice_line(row: PracticeRow, as_json: bool, header: bool) -> None:
    """One practice run as a JSON line, or an aligned text line (with a header before the first)."""
    env = row.ret is not None  # a domain with a return: it, not the racetrack's distance and speed
    if as_json:
        sys.stdout.write(json.dumps(row.as_json()) + "\n")
        sys.stdout.flush()
        return
    names = list(row.weights)
    width = terminal_width()
    if header:
        head = f"{'return':>9}" if env else f"{'dist m':>7} {'speed':>6}"
        for line in _fit([f"{'run':>4} {'outcome':<13} {head} {'reward':>6}",
                          *(f"{'w ' + n:>7} {'share':>5}" for n in names), "new points"], width):
            typer.echo(line)
    new = [f"{k} +{v}," for k, v in row.new_points.items()] or ["-"]
    new[-1] = new[-1].rstrip(",")
    metrics = f"{row.ret:>9.2f}" if env else f"{row.distance:>7.3f} {row.mean_speed:>6.3f}"
    fields = [f"{row.run:>4} {row.outcome:<13} {metrics} {row.reward:>6.3f}",
              *(f"{row.weights[n]:>7.3f} {row.share.get(n, 0.0):>5.2f}" for n in names), " ".join(new)]
    for line in _fit(fields, width, new):
        typer.echo(line)


def _fit(fields: list[str], width: int | None, last: list[str] | None = None) -> list[str]:
    """``fields`` joined by two spaces into one line, or, when that is wider than ``width``, into lines of at
    most ``width`` that break only between fields (continuation lines indented by 5); the last field, given as
    its ``last`` pieces, may itself break between them."""
    line = "  ".join(fields)
    if width is None or len(line) <= width:
        return [line]
    lines = [fields[0]]
    pieces = [(f, "  ") for f in fields[1:-1]] + [(p, "  " if i == 0 else " ") for i, p in enumerate(last or fields[-1:])]
    for piece, sep in pieces:
        if len(lines[-1]) + len(sep) + len(piece) <= width:
            lines[-1] += sep + piece
        else:
            lines.append("     " + piece)
    return lines


OPTIONS = {
    "runs": option("--runs", min=1, help="Number of practice runs."),
    "advisor": choice(None, "--advisor", names=_practice_advisors, help="scripted: the teacher's feedback after each run; none: add no data (advise later); relabel: each run's states with --teacher's actions (A), as DAgger does; confirm: a successful run (or one of reward >= --confirm-reward) whole (C)."),
    "judge": JudgeOpt,
    "teacher": option("--teacher", help="With --advisor relabel: policy:MODULE:ATTR, a Python function obs -> action whose actions relabel each run."),
    "confirm_reward": option("--confirm-reward", help="With --advisor confirm: also confirm a failed run whose reward in [0, 1] is at least this."),
    "update": UpdateOpt,
    "eta": EtaOpt,
    "select": SelectOpt,
    "gamma": GammaOpt,
    "entry_weight": choice(None, "--entry-weight", names=_entry_weights, help="Weight of a source entering the data: mean of the others, or one."),
    "confirm_source": ConfirmSourceOpt,
    "advice_source": AdviceSourceOpt,
    "seed": SeedOpt,
    "lock_timeout": LockOpt,
}


@takes(PracticeSettings, OPTIONS, store=(Path, StoreOpt), as_json=(bool, JsonOpt), quiet=(bool, QuietOpt))
def command(settings: PracticeSettings, store: Path, as_json: bool, quiet: bool) -> None:
    """Practice: execute, advisor feedback, adapt the weights, add the data (paper Fig. 1)."""
    from dwl_cli.app.practice import practice  # lazy: start-up time
    from dwl_cli.cli.progress import progress_bar  # lazy: start-up time

    shown: list[list[str]] = [[]]
    with progress_bar("practising", quiet, unit="runs") as bar:

        def line(row: Any) -> None:
            with bar.paused():  # the line above the bar, never inside it
                practice_line(row, as_json, list(row.weights) != shown[0])
            shown[0] = list(row.weights)

        practice(store, settings, progress=bar.progress, on_run=line)
