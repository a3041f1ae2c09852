"""Commands that make and grow the data: demonstrate, info, practice, advise."""

from __future__ import annotations

import dataclasses
import json
import sys
from enum import Enum
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from dwl_cli import app as workflows
from dwl_cli.cli.common import (
    AdviceSourceOpt,
    ConfirmSourceOpt,
    EtaOpt,
    JsonOpt,
    JudgeOpt,
    LockOpt,
    QuietOpt,
    SeedOpt,
    StoreOpt,
    UpdateOpt,
    UpdateRule,
    app,
    emit_rows,
    progress_bar,
    stdout_console,
)
from dwl_cli.errors import InputError


class TeacherKind(str, Enum):
    scripted = "scripted"
    file = "file"


@app.command()
def demonstrate(
    store: Path = StoreOpt,
    source: str = typer.Option("T", "--source", help="Source tag of the demonstration data."),
    teacher: TeacherKind = typer.Option(TeacherKind.scripted, "--teacher", help="scripted, or file (with --teacher-file)."),
    profile: str = typer.Option("novice", "--profile", help="Teacher profile: a name in teachers/ or a path to a TOML file."),
    teacher_file: Optional[Path] = typer.Option(None, "--teacher-file", help="A teleop log (JSON Lines) to replay, or recorded (z, a) pairs (JSON Lines or CSV) to import."),
    runs: int = typer.Option(1, "--runs", min=1, help="Number of demonstration runs."),
    track: Optional[str] = typer.Option(None, "--track", help="Track: a name in tracks/ or a path (default: the store's, or paper)."),
    seed: int = SeedOpt,
    robot: Optional[str] = typer.Option(None, "--robot", help="Robot settings TOML, when the store is created."),
    bandwidth: Optional[float] = typer.Option(None, "--bandwidth", min=1e-6, help="Kernel bandwidth h, when the store is created."),
    retry_failed: int = typer.Option(0, "--retry-failed", min=0, help="Redo up to this many runs that fail (kept as discarded runs, without data)."),
    lock_timeout: float = LockOpt,
    as_json: bool = JsonOpt,
    quiet: bool = QuietOpt,
) -> None:
    """Record teacher demonstrations into the store (created when absent)."""
    with progress_bar("demonstrating", quiet) as bar:
        rows = workflows.demonstrate(
            store, source=source, teacher=teacher.value, profile=profile, teacher_file=teacher_file, runs=runs,
            track=track, seed=seed, robot_file=robot, bandwidth=bandwidth, retry_failed=retry_failed,
            lock_timeout=lock_timeout, progress=bar,
        )
    emit_rows(
        [dataclasses.asdict(r) for r in rows], as_json, f"demonstrations -> {store}",
        [("run", "Run"), ("source", "Source"), ("driver", "Driver"), ("outcome", "Outcome"), ("steps", "Steps"),
         ("distance", "Distance m"), ("mean_speed", "Mean speed m/s"), ("reward", "Reward")],
    )


@app.command()
def info(store: Path = StoreOpt, as_json: bool = JsonOpt, quiet: bool = QuietOpt) -> None:
    """Summarise a store: track, sources with point counts and weights, runs."""
    del quiet  # no progress to hide; taken so that scripts can pass -q to every command
    s = workflows.info(store)
    if as_json:
        sys.stdout.write(json.dumps(s) + "\n")
        return
    out = stdout_console()
    t = s["track"]
    runs = ", ".join(f"{k} {v}" for k, v in s["runs"].items() if k != "total") or "none"
    out.print(f"[bold]{s['store']}[/bold]  schema {s['schema_version']}, created by dwl {s['dwl_version']}, last written by dwl {s['written_by']}")
    out.print(f"track {t['name']}: {t['length_m']:.3f} m, width {t['width_m']} m; bandwidth {s['policy']['bandwidth']}")
    out.print(f"runs: {s['runs']['total']} ({runs})")
    table = Table(title="sources", title_justify="left")
    for head in ("Source", "Kind", "Points", "Share", "log w", "Description"):
        table.add_column(head)
    for src in s["sources"]:
        table.add_row(src["name"], src["kind"], str(src["points"]), f"{src['share']:.2f}", f"{src['log_weight']:.3f}", src["description"])
    out.print(table)


class Advisor(str, Enum):
    scripted = "scripted"
    none = "none"


class Entry(str, Enum):
    mean = "mean"
    one = "one"


def practice_line(row: workflows.PracticeRow, as_json: bool, header: bool) -> None:
    """One practice run as a JSON line, or an aligned text line (with a header before the first)."""
    d = dataclasses.asdict(row)
    if as_json:
        sys.stdout.write(json.dumps(d) + "\n")
        sys.stdout.flush()
        return
    names = list(row.weights)
    if header:
        typer.echo(f"{'run':>4} {'outcome':<13} {'dist m':>7} {'speed':>6} {'reward':>6}  "
                   + "  ".join(f"{'w ' + n:>7} {'share':>5}" for n in names) + "  new points")
    new = ", ".join(f"{k} +{v}" for k, v in row.new_points.items()) or "-"
    typer.echo(f"{row.run:>4} {row.outcome:<13} {row.distance:>7.3f} {row.mean_speed:>6.3f} {row.reward:>6.3f}  "
               + "  ".join(f"{row.weights[n]:>7.3f} {row.share.get(n, 0.0):>5.2f}" for n in names) + f"  {new}")


@app.command()
def practice(
    store: Path = StoreOpt,
    runs: int = typer.Option(23, "--runs", min=1, help="Number of practice runs."),
    advisor: Advisor = typer.Option(Advisor.scripted, "--advisor", help="scripted: the teacher's feedback after each run; none: add no data (advise later)."),
    judge: str = JudgeOpt,
    update: UpdateRule = UpdateOpt,
    eta: float = EtaOpt,
    entry: Entry = typer.Option(Entry.mean, "--entry-weight", help="Weight of a source entering the data: mean of the others, or one."),
    confirm_source: str = ConfirmSourceOpt,
    advice_source: str = AdviceSourceOpt,
    seed: int = SeedOpt,
    lock_timeout: float = LockOpt,
    as_json: bool = JsonOpt,
    quiet: bool = QuietOpt,
) -> None:
    """Practice: execute, advisor feedback, adapt the weights, add the data (paper Fig. 1)."""
    shown: list[list[str]] = [[]]

    def line(row: workflows.PracticeRow) -> None:
        practice_line(row, as_json, list(row.weights) != shown[0])
        shown[0] = list(row.weights)

    with progress_bar("practising", quiet) as bar:
        workflows.practice(
            store, runs=runs, advisor=advisor.value, judge=judge, seed=seed, rule=update.value, eta=eta,
            entry=entry.value, confirm_source=confirm_source, advice_source=advice_source,
            lock_timeout=lock_timeout, progress=bar, on_run=line,
        )


@app.command()
def advise(
    store: Path = StoreOpt,
    run: int = typer.Option(..., "--run", help="The practice run to advise."),
    file: Optional[Path] = typer.Option(None, "--file", help="A person's advice: JSON list of stretches (see teachers/example-advice.json)."),
    advisor: Optional[Advisor] = typer.Option(None, "--advisor", help="scripted: let the scripted advisor judge the run instead of a file."),
    judge: str = JudgeOpt,
    confirm_source: str = ConfirmSourceOpt,
    advice_source: str = AdviceSourceOpt,
    lock_timeout: float = LockOpt,
    as_json: bool = JsonOpt,
    quiet: bool = QuietOpt,
) -> None:
    """Apply advice to a stored practice run and add the resulting C and A data."""
    del quiet  # no progress to hide; taken so that scripts can pass -q to every command
    if (file is None) == (advisor is None or advisor == Advisor.none):
        raise InputError("advise: give exactly one of --file PATH or --advisor scripted.")
    row = workflows.advise(
        store, run_id=run, advice_file=file, judge=judge, confirm_source=confirm_source,
        advice_source=advice_source, lock_timeout=lock_timeout,
    )
    practice_line(row, as_json, True)
