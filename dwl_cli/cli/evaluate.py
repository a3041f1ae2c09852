"""`dwl evaluate`: test executions per condition, as a table or JSON Lines (over :mod:`dwl_cli.app.evaluate`)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from dwl_cli.cli.common import (
    JsonOpt,
    LockOpt,
    QuietOpt,
    SchedulerOpt,
    STD,
    SeedOpt,
    ShardOpt,
    ShardOutOpt,
    StoreOpt,
    WorkersOpt,
    emit_rows,
    show_shard,
)


def command(
    store: Path = StoreOpt,
    sources: Optional[str] = typer.Option(None, "--sources", help="Comma-separated sources the policy may use (default: all)."),
    weights: str = typer.Option("learned", "--weights", metavar="learned|equal|RECORD",
                                help="The store's learned weights, equal weights, or a weights record of `dwl weigh` (its number, or a method's name for its latest record; executed per step unless --select)."),
    conditions: Optional[str] = typer.Option(None, "--conditions", help="'paper': each source alone, all equal, all learned (Fig. 5)."),
    runs: int = typer.Option(20, "--runs", help="Test executions per condition."),
    track: Optional[str] = typer.Option(None, "--track", help="Evaluate on another track (a name in tracks/ or a path)."),
    seed: int = SeedOpt,
    select: Optional[str] = typer.Option(None, "--select", metavar="step|segment:N|run", show_default=False,
                                         help="When the policy draws its source (default: as the store's weights were learned (its last practice run), else step)."),
    deploy: str = typer.Option("sampled", "--deploy", metavar="sampled|greedy",
                               help="At each draw: sample the source from p(z), or take the most probable one."),
    workers: int = WorkersOpt,
    scheduler: Optional[str] = SchedulerOpt,
    shard: Optional[str] = ShardOpt,
    shard_out: Optional[Path] = ShardOutOpt,
    lock_timeout: float = LockOpt,
    record: bool = typer.Option(True, "--record/--no-record",
                                help="Keep the evaluation as a store record (for `dwl plot --figure evaluation`); "
                                     "--no-record only prints it and leaves the store as it was, byte for byte."),
    as_json: bool = JsonOpt,
    quiet: bool = QuietOpt,
) -> None:
    """Test executions per condition (no data added): distance, speed, success (Fig. 5)."""
    from dwl_cli.app.evaluate import evaluate  # lazy: start-up time
    from dwl_cli.cli.progress import progress_bar  # lazy: start-up time

    with progress_bar("evaluating", quiet) as bar:
        rec = evaluate(store, sources=sources, weights=weights, conditions=conditions, runs=runs, track=track, seed=seed,
                       select=select, deploy=deploy, workers=workers, scheduler=scheduler, shard=shard, shard_out=shard_out,
                       lock_timeout=lock_timeout, record=record, progress=bar.progress)
    (show_shard if "shard_file" in rec else show_evaluation)(rec, as_json)


def show_evaluation(rec: dict, as_json: bool) -> None:
    """An evaluation record (of `dwl evaluate` or `dwl merge`): one row per condition.

    The table shows each mean with its standard deviation over the runs (in the mean's unit; --json has the
    variances too): a variance of speeds is about 1e-5 (m/s)^2, nothing at the table's three decimals."""
    rows = [
        {"condition": c["name"], "sources": ",".join(c["sources"]), "weights": c["weights"], "n": c["n"],
         "success_rate": c["success_rate"], "distance_mean": c["distance"]["mean"], "distance_var": c["distance"]["var"],
         "distance_std": c["distance"]["std"], "speed_mean": c["mean_speed"]["mean"], "speed_var": c["mean_speed"]["var"],
         "speed_std": c["mean_speed"]["std"], "track": rec["track"], "record": rec["record"]}
        for c in rec["conditions"]
    ]
    number = "(not recorded)" if rec["record"] is None else rec["record"]
    emit_rows(rows, as_json, f"evaluation {number} on {rec['track']} ({rec['runs']} runs per condition, seed {rec['seed']}{_selection(rec)})",
              [("condition", "Condition"), ("weights", "Weights"), ("n", "Runs"), ("success_rate", "Success"),
               ("distance_mean", "Distance m"), ("distance_std", "± std", STD), ("speed_mean", "Speed m/s"),
               ("speed_std", "± std", STD)])


def _selection(rec: dict) -> str:
    sel = rec.get("select", "step")
    return "" if sel == "step" else f", one source per {sel}" if sel == "run" else f", {sel} selection"
