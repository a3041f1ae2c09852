"""The `dwl` command line: thin typer commands over :mod:`dwl_cli.workflows`.

Data goes to stdout (a table, or JSON Lines with ``--json``); progress and
errors go to stderr.  A :class:`~dwl_cli.errors.DwlError` becomes one line on
stderr and exit code 2 (bad input) or 1 (failed work); Ctrl-C exits 130.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
from contextlib import contextmanager
from enum import Enum
from pathlib import Path
from typing import Any, Iterator, Optional

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table
from typer.core import TyperGroup

from dwl_cli import __version__, workflows
from dwl_cli.errors import DwlError, InputError


class _Group(TyperGroup):
    """Turns dwl errors into one stderr line and an exit code; lists commands in definition order."""

    def list_commands(self, ctx: typer.Context) -> list[str]:
        return list(self.commands)

    def invoke(self, ctx: typer.Context) -> Any:
        try:
            return super().invoke(ctx)
        except DwlError as e:
            typer.echo(f"dwl: error: {e}", err=True)
            raise typer.Exit(e.exit_code) from None
        except KeyboardInterrupt:
            typer.echo("dwl: interrupted; finished work was kept.", err=True)
            raise typer.Exit(130) from None


app = typer.Typer(
    cls=_Group,
    help="Demonstration Weight Learning: learn to drive a racetrack from demonstration sources of unequal reliability.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=True,
)

StoreOpt = typer.Option(Path("dwl.h5"), "--store", envvar="DWL_STORE", help="The experiment's HDF5 store ($DWL_STORE).")
JsonOpt = typer.Option(False, "--json", help="JSON Lines on stdout instead of a table.")
QuietOpt = typer.Option(False, "--quiet", "-q", help="No progress bar.")
LockOpt = typer.Option(30.0, "--lock-timeout", min=0.0, help="Seconds to wait for another dwl process's lock.")
SeedOpt = typer.Option(0, "--seed", min=0, help="Seed; run i draws its numbers from (seed, i).")
WorkersOpt = typer.Option(1, "--workers", help="Local processes to spread the independent runs over (same numbers).")
SchedulerOpt = typer.Option(None, "--scheduler", help="Send the runs to a Dask scheduler, e.g. tcp://host:8786 (pip install 'dwl\\[dask]').")
ShardOpt = typer.Option(None, "--shard", help="Run only shard I/N and write a shard file for `dwl merge` "
                        "(default: $SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT; 'none' ignores them).")
ShardOutOpt = typer.Option(None, "--shard-out", help="The shard file to write (default: <store>.shard-I-of-N.json).")


class UpdateRule(str, Enum):
    paper = "paper"
    baseline = "baseline"
    normalized = "normalized"


UpdateOpt = typer.Option(UpdateRule.paper, "--update", help="Weight update rule: paper (Eq. 3-7), baseline, normalized.")
EtaOpt = typer.Option(1.0, "--eta", help="Learning rate of the weight update.")
JudgeOpt = typer.Option("expert", "--judge", help="Profile whose eye the scripted advisor judges with.")
ConfirmSourceOpt = typer.Option("C", "--confirm-source", help="Source tag of confirmed data.")
AdviceSourceOpt = typer.Option("A", "--advice-source", help="Source tag of advice-corrected data.")


def _version(value: bool) -> None:
    if value:
        typer.echo(f"dwl {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version and exit."),
) -> None:
    """Demonstration Weight Learning (Argall, Browning and Veloso, ICRA 2009)."""


# ---------------------------------------------------------------- output helpers
def _plain(v: Any) -> Any:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    return v


def _emit(rows: list[dict], as_json: bool, title: str, columns: list[tuple[str, str]]) -> None:
    """Rows to stdout: JSON Lines, or a rich table of ``columns`` ((key, header) pairs)."""
    if as_json:
        for r in rows:
            sys.stdout.write(json.dumps({k: _plain(v) for k, v in r.items()}) + "\n")
        return
    table = Table(title=title, title_justify="left")
    for key, head in columns:
        numeric = bool(rows) and isinstance(rows[0].get(key), (int, float))
        table.add_column(head, justify="right" if numeric else "left")
    for r in rows:
        table.add_row(*(_cell(r.get(k)) for k, _ in columns))
    _out().print(table)


def _out() -> Console:
    """stdout for tables: the terminal's width, or wide enough not to cut cells when piped."""
    c = Console(soft_wrap=True)
    return c if c.is_terminal else Console(soft_wrap=True, width=160)


def _cell(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3f}"
    return str(v)


@contextmanager
def _progress(label: str, quiet: bool) -> Iterator[Any]:
    """A progress callback drawing on stderr, only on a terminal and without --quiet."""
    console = Console(stderr=True)
    if quiet or not console.is_terminal:
        yield None
        return
    with Progress(TextColumn(label), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), console=console, transient=True) as bar:
        task = bar.add_task(label, total=None)

        def update(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total)

        yield update


# ---------------------------------------------------------------- commands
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
    with _progress("demonstrating", quiet) as bar:
        rows = workflows.demonstrate(
            store, source=source, teacher=teacher.value, profile=profile, teacher_file=teacher_file, runs=runs,
            track=track, seed=seed, robot_file=robot, bandwidth=bandwidth, retry_failed=retry_failed,
            lock_timeout=lock_timeout, progress=bar,
        )
    _emit(
        [dataclasses.asdict(r) for r in rows], as_json, f"demonstrations -> {store}",
        [("run", "Run"), ("source", "Source"), ("driver", "Driver"), ("outcome", "Outcome"), ("steps", "Steps"),
         ("distance", "Distance m"), ("mean_speed", "Mean speed m/s"), ("reward", "Reward")],
    )


@app.command()
def info(store: Path = StoreOpt, as_json: bool = JsonOpt) -> None:
    """Summarise a store: track, sources with point counts and weights, runs."""
    s = workflows.info(store)
    if as_json:
        sys.stdout.write(json.dumps(s) + "\n")
        return
    out = _out()
    t = s["track"]
    runs = ", ".join(f"{k} {v}" for k, v in s["runs"].items() if k != "total") or "none"
    out.print(f"[bold]{s['store']}[/bold]  schema {s['schema_version']}, written by dwl {s['dwl_version']}")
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


def _practice_line(row: workflows.PracticeRow, as_json: bool, header: bool) -> None:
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
        _practice_line(row, as_json, list(row.weights) != shown[0])
        shown[0] = list(row.weights)

    with _progress("practising", quiet) as bar:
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
) -> None:
    """Apply advice to a stored practice run and add the resulting C and A data."""
    if (file is None) == (advisor is None or advisor == Advisor.none):
        raise InputError("advise: give exactly one of --file PATH or --advisor scripted.")
    row = workflows.advise(
        store, run_id=run, advice_file=file, judge=judge, confirm_source=confirm_source,
        advice_source=advice_source, lock_timeout=lock_timeout,
    )
    _practice_line(row, as_json, True)


class WeightsKind(str, Enum):
    learned = "learned"
    equal = "equal"


@app.command()
def evaluate(
    store: Path = StoreOpt,
    sources: Optional[str] = typer.Option(None, "--sources", help="Comma-separated sources the policy may use (default: all)."),
    weights: WeightsKind = typer.Option(WeightsKind.learned, "--weights", help="The store's learned weights, or equal weights."),
    conditions: Optional[str] = typer.Option(None, "--conditions", help="'paper': each source alone, all equal, all learned (Fig. 5)."),
    runs: int = typer.Option(20, "--runs", help="Test executions per condition."),
    track: Optional[str] = typer.Option(None, "--track", help="Evaluate on another track (a name in tracks/ or a path)."),
    seed: int = SeedOpt,
    workers: int = WorkersOpt,
    scheduler: Optional[str] = SchedulerOpt,
    shard: Optional[str] = ShardOpt,
    shard_out: Optional[Path] = ShardOutOpt,
    lock_timeout: float = LockOpt,
    as_json: bool = JsonOpt,
) -> None:
    """Test executions per condition (no data added): distance, speed, success (Fig. 5)."""
    rec = workflows.evaluate(store, sources=sources, weights=weights.value, conditions=conditions, runs=runs,
                             track=track, seed=seed, workers=workers, scheduler=scheduler, shard=shard,
                             shard_out=shard_out, lock_timeout=lock_timeout)
    (_show_shard if "shard_file" in rec else _show_evaluation)(rec, as_json)


def _show_evaluation(rec: dict, as_json: bool) -> None:
    rows = [
        {"condition": c["name"], "sources": ",".join(c["sources"]), "weights": c["weights"], "n": c["n"],
         "success_rate": c["success_rate"], "distance_mean": c["distance"]["mean"], "distance_var": c["distance"]["var"],
         "distance_std": c["distance"]["std"], "speed_mean": c["mean_speed"]["mean"], "speed_var": c["mean_speed"]["var"],
         "speed_std": c["mean_speed"]["std"], "track": rec["track"], "record": rec["record"]}
        for c in rec["conditions"]
    ]
    _emit(rows, as_json, f"evaluation {rec['record']} on {rec['track']} ({rec['runs']} runs per condition, seed {rec['seed']})",
          [("condition", "Condition"), ("weights", "Weights"), ("n", "Runs"), ("success_rate", "Success"),
           ("distance_mean", "Distance m"), ("distance_var", "var"), ("speed_mean", "Speed m/s"), ("speed_var", "var")])


def _show_shard(res: dict, as_json: bool) -> None:
    """A shard file written: where, which share, and how to merge."""
    if as_json:
        sys.stdout.write(json.dumps(res) + "\n")
        return
    what = next(k for k in ("runs", "repeats", "seeds") if k in res)
    i, n = res["shard"]
    typer.echo(f"shard {i}/{n} ({res['kind']}, {what} {', '.join(map(str, res[what]))}) -> {res['shard_file']}; "
               f"when all {n} shards are written, combine them with `dwl merge`.")


@app.command("relearn-weights")
def relearn_weights(
    store: Path = StoreOpt,
    runs: int = typer.Option(50, "--runs", help="Executions per repeat."),
    repeats: int = typer.Option(10, "--repeats", help="Independent repeats from equal weights."),
    update: UpdateRule = UpdateOpt,
    eta: float = EtaOpt,
    save: bool = typer.Option(False, "--save", help="Make the mean relearned weights the store's weights."),
    seed: int = SeedOpt,
    workers: int = WorkersOpt,
    scheduler: Optional[str] = SchedulerOpt,
    shard: Optional[str] = ShardOpt,
    shard_out: Optional[Path] = ShardOutOpt,
    lock_timeout: float = LockOpt,
    as_json: bool = JsonOpt,
    quiet: bool = QuietOpt,
) -> None:
    """Relearn the weights from the final data and equal weights, adding no data (Fig. 6)."""
    rec = workflows.relearn_weights(store, runs=runs, repeats=repeats, seed=seed, rule=update.value, eta=eta,
                                    save=save, workers=workers, scheduler=scheduler, shard=shard,
                                    shard_out=shard_out, lock_timeout=lock_timeout)
    (_show_shard if "shard_file" in rec else _show_relearn)(rec, as_json)


def _show_relearn(rec: dict, as_json: bool) -> None:
    runs, repeats = rec["runs"], rec["n_repeats"]
    rows = [{"source": n, "mean": m, "var": v, "std": s, "runs": runs, "repeats": repeats, "rule": rec["rule"],
             "ranking": ">".join(rec["ranking"]), "ranking_agreement": rec["ranking_agreement"], "saved": rec["saved"],
             "record": rec["record"]}
            for n, m, v, s in zip(rec["sources"], rec["mean"], rec["var"], rec["std"])]
    _emit(rows, as_json, f"relearned weights, record {rec['record']} ({runs} runs x {repeats} repeats, rule {rec['rule']}; "
          f"ranking {'>'.join(rec['ranking'])} in {rec['ranking_agreement']:.0%} of repeats)",
          [("source", "Source"), ("mean", "Mean weight"), ("var", "var"), ("std", "std")])


@app.command()
def reproduce(
    out: Path = typer.Option(Path("results"), "--out", help="Directory for the store(s), figures, report.md and summary.json."),
    seed: int = SeedOpt,
    seeds: int = typer.Option(1, "--seeds", help="Repeat the whole experiment over this many seeds (seed, seed+1, ...)."),
    update: UpdateRule = UpdateOpt,
    profile: str = typer.Option("novice", "--profile", help="Teacher profile of the demonstration."),
    track: str = typer.Option("paper", "--track", help="Track (a name in tracks/ or a path)."),
    practice_runs: int = typer.Option(23, "--practice-runs", min=1, help="Practice runs (paper: 23)."),
    eval_runs: int = typer.Option(20, "--eval-runs", min=2, help="Test runs per condition (paper: 20)."),
    relearn_runs: int = typer.Option(50, "--relearn-runs", min=1, help="Relearning executions (paper: 50)."),
    relearn_repeats: int = typer.Option(10, "--relearn-repeats", min=1, help="Relearning repeats."),
    workers: int = WorkersOpt,
    scheduler: Optional[str] = SchedulerOpt,
    shard: Optional[str] = ShardOpt,
    shard_out: Optional[Path] = typer.Option(None, "--shard-out", help="The shard file to write (default: <out>/shard-I-of-N.json)."),
    quiet: bool = QuietOpt,
    as_json: bool = JsonOpt,
) -> None:
    """The paper's Section V end to end on the embedded defaults: store, figures and report.md."""
    from dwl_cli.reproduce import Settings, reproduce as run

    console = Console(stderr=True)
    say = None if quiet else (lambda msg: console.print(f"[dim]dwl reproduce:[/dim] {msg}"))
    settings = Settings(profile=profile, track=track, practice_runs=practice_runs, eval_runs=eval_runs,
                        relearn_runs=relearn_runs, relearn_repeats=relearn_repeats, rule=update.value)
    summary = run(out, seed=seed, seeds=seeds, settings=settings, progress=say, workers=workers, scheduler=scheduler,
                  shard=shard, shard_out=shard_out)
    if "shard_file" in summary:
        _show_shard(summary, as_json)
    else:
        _show_claims(summary, out, as_json)


def _show_claims(summary: dict, out: Path, as_json: bool) -> None:
    rows = []
    for i, c in enumerate(summary["results"][0]["claims"]):
        held = sum(r["claims"][i]["held"] for r in summary["results"])
        rows.append({"claim": c["claim"], "text": c["text"], "held": f"{held}/{len(summary['results'])}",
                     "numbers": c["numbers"]})
    _emit(rows, as_json, f"claims ({out / 'report.md'})", [("claim", "Claim"), ("text", "What"), ("held", "Held"), ("numbers", "Numbers (first seed)")])


@app.command()
def merge(
    files: list[Path] = typer.Argument(..., metavar="SHARD", help="The shard files of one sharded command, all N of them."),
    store: Path = StoreOpt,
    out: Optional[Path] = typer.Option(None, "--out", help="For reproduce shards: where report.md and summary.json go (default: the shards' directory)."),
    lock_timeout: float = LockOpt,
    as_json: bool = JsonOpt,
) -> None:
    """Combine the shard files of `--shard I/N` runs into one store record (or reproduce's report)."""
    from dwl_cli.shards import merge as run

    res = run(files, store_path=store, out=out, lock_timeout=lock_timeout)
    if res["kind"] == "evaluation":
        _show_evaluation(res["record"], as_json)
    elif res["kind"] == "relearn":
        _show_relearn(res["record"], as_json)
    else:
        _show_claims(res["summary"], out or files[0].parent, as_json)


@app.command()
def plot(
    store: Path = StoreOpt,
    figure: str = typer.Option(..., "--figure", help="weights (Fig. 3), performance (Fig. 4), evaluation (Fig. 5), relearn (Fig. 6), or run."),
    out: Path = typer.Option(..., "--out", help="Output file: .png, .svg or .pdf."),
    run: Optional[int] = typer.Option(None, "--run", help="With --figure run: the run to draw."),
) -> None:
    """Draw a figure of the paper from the store, or one run on the track."""
    written = workflows.plot(store, figure=figure, out=out, run_id=run)
    typer.echo(str(written))


def main() -> None:
    """Entry point of the `dwl` script."""
    if os.environ.get("DWL_DEBUG"):
        app()
        return
    try:
        app()
    except DwlError as e:  # raised outside a command (e.g. while parsing)
        print(f"dwl: error: {e}", file=sys.stderr)
        sys.exit(e.exit_code)
    except Exception as e:  # noqa: BLE001 - the user sees one line, never a traceback
        print(f"dwl: internal error: {type(e).__name__}: {e} (set DWL_DEBUG=1 for a traceback; please report it)", file=sys.stderr)
        sys.exit(1)
