"""`dwl advise`: advice on a stored practice run, from a file, marked on the screen or from the scripted advisor
(over :mod:`dwl_cli.app.advise`)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from dwl_cli.cli.common import (
    AdviceSourceOpt,
    ConfirmSourceOpt,
    JsonOpt,
    JudgeOpt,
    LockOpt,
    QuietOpt,
    StoreOpt,
    choice,
)
from dwl_cli.cli.practice import advisors, practice_line
from dwl_cli.errors import InputError


def command(
    store: Path = StoreOpt,
    run: int = typer.Option(..., "--run", help="The practice run to advise."),
    file: Optional[Path] = typer.Option(None, "--file", help="A person's advice: JSON list of stretches (see teachers/example-advice.json)."),
    advisor: Optional[str] = choice(None, "--advisor", names=advisors, help="scripted: let the scripted advisor judge the run instead of a file."),
    interactive: bool = typer.Option(False, "--interactive", help="Mark the stretches yourself on the run drawn in this terminal (starting from --file's, if given); Enter applies them."),
    save: Optional[Path] = typer.Option(None, "--save", help="--interactive: also write the stretches applied as an advice file, which --file replays."),
    judge: str = JudgeOpt,
    confirm_source: str = ConfirmSourceOpt,
    advice_source: str = AdviceSourceOpt,
    lock_timeout: float = LockOpt,
    as_json: bool = JsonOpt,
    quiet: bool = QuietOpt,
) -> None:
    """Apply advice to a stored practice run and add the resulting C and A data."""
    del quiet  # no progress to hide; taken so that scripts can pass -q to every command
    scripted = not (advisor is None or advisor == "none")
    if interactive:
        if scripted:
            raise InputError("advise: --interactive is your own advice; leave out --advisor.")
        from dwl_cli.app.advise import advise_interactive  # lazy: start-up time

        row = advise_interactive(store, run_id=run, advice_file=file, save=save, confirm_source=confirm_source,
                                 advice_source=advice_source, lock_timeout=lock_timeout)
        if save is not None:
            typer.echo(f"advice file -> {save}; `dwl advise --run {run} --file {save}` replays it.", err=True)
    else:
        if save is not None:
            raise InputError("--save: only applies with --interactive (an advice file is already a file).")
        if (file is None) == (not scripted):
            raise InputError("advise: give exactly one of --file PATH, --interactive or --advisor scripted.")
        from dwl_cli.app.advise import advise  # lazy: start-up time

        row = advise(
            store, run_id=run, advice_file=file, judge=judge, confirm_source=confirm_source,
            advice_source=advice_source, lock_timeout=lock_timeout,
        )
    practice_line(row, as_json, True)
