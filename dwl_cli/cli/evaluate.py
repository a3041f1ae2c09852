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
    from dwl_cli.app.evaluate import evaluate  # lazy: start-up time

    rec = evaluate(store, sources=sources, weights=weights, conditions=conditions, runs=runs, track=track, seed=seed, select=select,
                   workers=workers, scheduler=scheduler, shard=shard, shard_out=shard_out, lock_timeout=lock_timeout)
    (show_shard if "shard_file" in rec else show_evaluation)(rec, as_json)


def show_evaluation(rec: dict, as_json: bool) -> None:
    """An evaluation record (of `dwl evaluate` or `dwl merge`): one row per condition."""
    rows = [
        {"condition": c["name"], "sources": ",".join(c["sources"]), "weights": c["weights"], "n": c["n"],
         "success_rate": c["success_rate"], "distance_mean": c["distance"]["mean"], "distance_var": c["distance"]["var"],
         "distance_std": c["distance"]["std"], "speed_mean": c["mean_speed"]["mean"], "speed_var": c["mean_speed"]["var"],
         "speed_std": c["mean_speed"]["std"], "track": rec["track"], "record": rec["record"]}
        for c in rec["conditions"]
    ]
    emit_rows(rows, as_json, f"evaluation {rec['record']} on {rec['track']} ({rec['runs']} runs per condition, seed {rec['seed']}{_selection(rec)})",
              [("condition", "Condition"), ("weights", "Weights"), ("n", "Runs"), ("success_rate", "Success"),
               ("distance_mean", "Distance m"), ("distance_var", "var"), ("speed_mean", "Speed m/s"), ("speed_var", "var")])


def _selection(rec: dict) -> str:
    sel = rec.get("select", "step")
    return "" if sel == "step" else f", one source per {sel}" if sel == "run" else f", {sel} selection"
