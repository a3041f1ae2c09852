"""`dwl reproduce`: the paper's Section V end to end, with its claims as a table (over :mod:`dwl_cli.app.reproduce`)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.console import Console

from dwl_cli.cli.common import (
    JsonOpt,
    QuietOpt,
    SchedulerOpt,
    SeedOpt,
    ShardOpt,
    UpdateOpt,
    WorkersOpt,
    emit_rows,
    show_shard,
)
from dwl_cli.cli.plot import ErrorBarsOpt


def command(
    out: Path = typer.Option(Path("results"), "--out", help="Directory for the store(s), figures, report.md and summary.json."),
    seed: int = SeedOpt,
    seeds: int = typer.Option(1, "--seeds", help="Repeat the whole experiment over this many seeds (seed, seed+1, ...)."),
    update: str = UpdateOpt,
    profile: str = typer.Option("novice", "--profile", help="Teacher profile of the demonstration."),
    track: str = typer.Option("paper", "--track", help="Track (a name in tracks/ or a path)."),
    practice_runs: int = typer.Option(23, "--practice-runs", min=1, help="Practice runs (paper: 23)."),
    eval_runs: int = typer.Option(20, "--eval-runs", min=2, help="Test runs per condition (paper: 20)."),
    relearn_runs: int = typer.Option(50, "--relearn-runs", min=1, help="Relearning executions (paper: 50)."),
    relearn_repeats: int = typer.Option(10, "--relearn-repeats", min=1, help="Relearning repeats."),
    bandwidth: str = typer.Option("auto", "--bandwidth", metavar="auto|H", help="Kernel bandwidth h of each seed's store: auto (cross-validation on its demonstration) or a number."),
    error_bars: str = ErrorBarsOpt,
    workers: int = WorkersOpt,
    scheduler: Optional[str] = SchedulerOpt,
    shard: Optional[str] = ShardOpt,
    shard_out: Optional[Path] = typer.Option(None, "--shard-out", help="The shard file to write (default: <out>/shard-I-of-N.json)."),
    quiet: bool = QuietOpt,
    as_json: bool = JsonOpt,
) -> None:
    """The paper's Section V end to end on the embedded defaults: store, figures and report.md."""
    from dwl_cli.app.reproduce import Settings, reproduce  # lazy: start-up time

    console = Console(stderr=True)
    say = None if quiet else (lambda msg: console.print(f"[dim]dwl reproduce:[/dim] {msg}"))
    settings = Settings(profile=profile, track=track, practice_runs=practice_runs, eval_runs=eval_runs,
                        relearn_runs=relearn_runs, relearn_repeats=relearn_repeats, rule=update,
                        error_bars=error_bars, bandwidth=bandwidth)
    summary = reproduce(out, seed=seed, seeds=seeds, settings=settings, progress=say, workers=workers,
                        scheduler=scheduler, shard=shard, shard_out=shard_out)
    if "shard_file" in summary:
        show_shard(summary, as_json)
    else:
        show_claims(summary, out, as_json)


def show_claims(summary: dict, out: Path, as_json: bool) -> None:
    """The paper's claims (of `dwl reproduce` or `dwl merge`): whether each held, over the seeds."""
    rows, across = [], summary.get("statistics", {})
    for i, c in enumerate(summary["results"][0]["claims"]):
        held = sum(r["claims"][i]["held"] for r in summary["results"])
        verdict = across.get(c["claim"], {}).get("held")
        rows.append({"claim": c["claim"], "text": c["text"], "held": f"{held}/{len(summary['results'])}",
                     "across": "n/a" if verdict is None else "yes" if verdict else "no", "numbers": c["numbers"]})
    emit_rows(rows, as_json, f"claims ({out / 'report.md'})", [("claim", "Claim"), ("text", "What"), ("held", "Held per seed"),
                                                              ("across", "Held across seeds"), ("numbers", "Numbers (first seed)")])
