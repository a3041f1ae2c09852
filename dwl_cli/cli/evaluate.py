"""`dwl evaluate`: test executions per condition, as a table or JSON Lines (over :mod:`dwl_cli.app.evaluate`)."""

from __future__ import annotations

from pathlib import Path

from dwl_cli.app.settings import EvaluateSettings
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
    option,
    show_shard,
    takes,
)


OPTIONS = {
    "sources": option("--sources", help="Comma-separated sources the policy may use (default: all)."),
    "weights": option("--weights", metavar="learned|equal|RECORD",
                      help="The store's learned weights, equal weights, or a weights record of `dwl weigh` (its number, or a method's name for its latest record; executed per step unless --select)."),
    "conditions": option("--conditions", help="'paper': each source alone, all equal, all learned (Fig. 5)."),
    "runs": option("--runs", help="Test executions per condition."),
    "track": option("--track", help="Evaluate on another track (a name in tracks/ or a path)."),
    "seed": SeedOpt,
    "select": option("--select", metavar="step|segment:N|run", show_default=False,
                     help="When the policy draws its source (default: as the store's weights were learned (its last practice run), else step)."),
    "deploy": option("--deploy", metavar="sampled|greedy",
                     help="At each draw: sample the source from p(z), or take the most probable one."),
    "workers": WorkersOpt,
    "scheduler": SchedulerOpt,
    "shard": ShardOpt,
    "shard_out": ShardOutOpt,
    "lock_timeout": LockOpt,
    "record": option("--record/--no-record",
                     help="Keep the evaluation as a store record (for `dwl plot --figure evaluation`); "
                          "--no-record only prints it and leaves the store as it was, byte for byte."),
}


@takes(EvaluateSettings, OPTIONS, store=(Path, StoreOpt), as_json=(bool, JsonOpt), quiet=(bool, QuietOpt))
def command(settings: EvaluateSettings, store: Path, as_json: bool, quiet: bool) -> None:
    """Test executions per condition (no data added): distance, speed, success (Fig. 5)."""
    from dwl_cli.app.evaluate import evaluate  # lazy: start-up time
    from dwl_cli.cli.progress import progress_bar  # lazy: start-up time

    with progress_bar("evaluating", quiet) as bar:
        rec = evaluate(store, settings, progress=bar.progress)
    (show_shard if "shard_file" in rec else show_evaluation)(rec, as_json)


def show_evaluation(rec: dict, as_json: bool) -> None:
    """An evaluation record (of `dwl evaluate` or `dwl merge`): one row per condition, each mean with its
    standard deviation (--json has the variances too)."""
    by_return = bool(rec["conditions"]) and all("return" in c for c in rec["conditions"])
    metrics = (("return", "return", "Return"), ("reward", "reward", "Reward")) if by_return else \
        (("distance", "distance", "Distance m"), ("mean_speed", "speed", "Speed m/s"))
    rows = [
        {"condition": c["name"], "sources": ",".join(c["sources"]), "weights": c["weights"], "n": c["n"],
         "success_rate": c["success_rate"],
         **{f"{name}_{stat}": c[key][stat] for key, name, _ in metrics for stat in ("mean", "var", "std")},
         "track": rec["track"], "record": rec["record"]}
        for c in rec["conditions"]
    ]
    number = "(not recorded)" if rec["record"] is None else rec["record"]
    emit_rows(rows, as_json, f"evaluation {number} on {rec['track'] or 'env ' + str(rec.get('env'))} ({rec['runs']} runs per condition, seed {rec['seed']}{_selection(rec)})",
              [("condition", "Condition"), ("weights", "Weights"), ("n", "Runs"), ("success_rate", "Success"),
               *((f"{name}_{stat}", *((title,) if stat == "mean" else ("± std", STD)))
                 for _, name, title in metrics for stat in ("mean", "std"))])


def _selection(rec: dict) -> str:
    sel = rec.get("select", "step")
    return "" if sel == "step" else f", one source per {sel}" if sel == "run" else f", {sel} selection"
