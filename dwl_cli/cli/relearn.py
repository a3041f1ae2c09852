"""`dwl relearn-weights`: relearned weights per source, as a table or JSON Lines (over :mod:`dwl_cli.app.relearn`)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from dwl_cli.cli.common import (
    EtaOpt,
    GammaOpt,
    JsonOpt,
    LockOpt,
    QuietOpt,
    SchedulerOpt,
    STD,
    SeedOpt,
    ShardOpt,
    SelectOpt,
    ShardOutOpt,
    StoreOpt,
    UpdateOpt,
    WorkersOpt,
    emit_rows,
    show_shard,
)


def command(
    store: Path = StoreOpt,
    runs: int = typer.Option(50, "--runs", help="Executions per repeat."),
    repeats: int = typer.Option(10, "--repeats", help="Independent repeats from equal weights."),
    update: str = UpdateOpt,
    eta: Optional[float] = EtaOpt,
    select: Optional[str] = SelectOpt,
    gamma: Optional[float] = GammaOpt,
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
    from dwl_cli.app.relearn import relearn_weights  # lazy: start-up time
    from dwl_cli.cli.progress import progress_bar  # lazy: start-up time

    with progress_bar("relearning", quiet) as bar:
        rec = relearn_weights(store, runs=runs, repeats=repeats, seed=seed, rule=update, eta=eta, select=select,
                              gamma=gamma, save=save, workers=workers, scheduler=scheduler, shard=shard,
                              shard_out=shard_out, lock_timeout=lock_timeout, progress=bar.progress)
    (show_shard if "shard_file" in rec else show_relearn)(rec, as_json)


def show_relearn(rec: dict, as_json: bool) -> None:
    """A relearn record (of `dwl relearn-weights` or `dwl merge`): one row per source, its mean weight over the
    repeats with their standard deviation (--json has the variance too)."""
    runs, repeats = rec["runs"], rec["n_repeats"]
    rows = [{"source": n, "mean": m, "var": v, "std": s, "runs": runs, "repeats": repeats, "rule": rec["rule"],
             "ranking": ">".join(rec["ranking"]), "ranking_agreement": rec["ranking_agreement"], "saved": rec["saved"],
             "record": rec["record"]}
            for n, m, v, s in zip(rec["sources"], rec["mean"], rec["var"], rec["std"])]
    emit_rows(rows, as_json, f"relearned weights, record {rec['record']} ({runs} runs x {repeats} repeats, rule {rec['rule']}, {rec.get('select', 'step')}; "
              f"ranking {'>'.join(rec['ranking'])} in {rec['ranking_agreement']:.0%} of repeats)",
              [("source", "Source"), ("mean", "Mean weight"), ("std", "± std", STD)])
