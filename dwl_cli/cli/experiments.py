"""Commands of the paper's Section V: evaluate, relearn-weights, reproduce, merge, plot."""

from __future__ import annotations

import json
import sys
from enum import Enum
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console

from dwl_cli import app as workflows
from dwl_cli.cli.common import (
    EtaOpt,
    JsonOpt,
    LockOpt,
    QuietOpt,
    SchedulerOpt,
    SeedOpt,
    ShardOpt,
    ShardOutOpt,
    StoreOpt,
    UpdateOpt,
    UpdateRule,
    WorkersOpt,
    app,
    emit_rows,
)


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
    quiet: bool = QuietOpt,
) -> None:
    """Test executions per condition (no data added): distance, speed, success (Fig. 5)."""
    del quiet  # one batch, no progress to hide; taken so that scripts can pass -q to every command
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
    emit_rows(rows, as_json, f"evaluation {rec['record']} on {rec['track']} ({rec['runs']} runs per condition, seed {rec['seed']})",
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
    emit_rows(rows, as_json, f"relearned weights, record {rec['record']} ({runs} runs x {repeats} repeats, rule {rec['rule']}; "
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
    from dwl_cli.app.reproduce import Settings
    from dwl_cli.app.reproduce import reproduce as run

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
    emit_rows(rows, as_json, f"claims ({out / 'report.md'})", [("claim", "Claim"), ("text", "What"), ("held", "Held"), ("numbers", "Numbers (first seed)")])


@app.command()
def merge(
    files: list[Path] = typer.Argument(..., metavar="SHARD", help="The shard files of one sharded command, all N of them."),
    store: Path = StoreOpt,
    out: Optional[Path] = typer.Option(None, "--out", help="For reproduce shards: where report.md and summary.json go (default: the shards' directory)."),
    lock_timeout: float = LockOpt,
    as_json: bool = JsonOpt,
    quiet: bool = QuietOpt,
) -> None:
    """Combine the shard files of `--shard I/N` runs into one store record (or reproduce's report)."""
    del quiet  # no progress to hide; taken so that scripts can pass -q to every command
    from dwl_cli.app.merge import merge as run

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
    as_json: bool = JsonOpt,
    quiet: bool = QuietOpt,
) -> None:
    """Draw a figure of the paper from the store, or one run on the track."""
    del quiet  # no progress to hide; taken so that scripts can pass -q to every command
    written = workflows.plot(store, figure=figure, out=out, run_id=run)
    if as_json:
        sys.stdout.write(json.dumps({"figure": figure, "run": run, "out": str(written)}) + "\n")
        return
    typer.echo(str(written))
