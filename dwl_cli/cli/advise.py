"""`dwl advise`: advice on a stored practice run, from a file, marked on the screen or from the scripted advisor
(over :mod:`dwl_cli.app.advise`)."""

from __future__ import annotations

from pathlib import Path

import typer

from dwl_cli.app.settings import AdviseSettings
from dwl_cli.cli.common import (
    AdviceSourceOpt,
    ConfirmSourceOpt,
    JsonOpt,
    JudgeOpt,
    LockOpt,
    QuietOpt,
    StoreOpt,
    choice,
    option,
    say,
    takes,
)
from dwl_cli.cli.practice import advisors, practice_line


OPTIONS = {
    "run": typer.Option(..., "--run", help="The practice run to advise."),
    "file": option("--file", help="A person's advice: JSON list of stretches (see teachers/example-advice.json)."),
    "advisor": choice(None, "--advisor", names=advisors, help="scripted: let the scripted advisor judge the run instead of a file."),
    "interactive": option("--interactive", help="Mark the stretches yourself on the run drawn in this terminal (starting from --file's, if given); Enter applies them."),
    "save": option("--save", help="--interactive: also write the stretches applied as an advice file, which --file replays."),
    "judge": JudgeOpt,
    "confirm_source": ConfirmSourceOpt,
    "advice_source": AdviceSourceOpt,
    "lock_timeout": LockOpt,
}


@takes(AdviseSettings, OPTIONS, store=(Path, StoreOpt), as_json=(bool, JsonOpt), quiet=(bool, QuietOpt))
def command(settings: AdviseSettings, store: Path, as_json: bool, quiet: bool) -> None:
    """Apply advice to a stored practice run and add the resulting C and A data."""
    del quiet  # no progress to hide; taken so that scripts can pass -q to every command
    from dwl_cli.app.advise import advise  # lazy: start-up time

    row = advise(store, settings)
    if settings.interactive and settings.save is not None:
        say(f"advice file -> {settings.save}; `dwl advise --run {settings.run} --file {settings.save}` replays it.",
            err=True)
    practice_line(row, as_json, True)
