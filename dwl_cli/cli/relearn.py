"""`dwl relearn-weights`: relearned weights per source, as a table or JSON Lines (over :mod:`dwl_cli.app.relearn`)."""

from __future__ import annotations

from pathlib import Path

from dwl_cli.app.settings import RelearnSettings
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
    option,
    show_shard,
    takes,
)


OPTIONS = {
    "runs": option("--runs", help="Executions per repeat."),
    "repeats": option("--repeats", help="Independent repeats from equal weights."),
    "update": UpdateOpt,
    "eta": EtaOpt,
    "select": SelectOpt,
    "gamma": GammaOpt,
    "save": option("--save", help="Make the mean relearned weights the store's weights."),
    "seed": SeedOpt,
    "workers": WorkersOpt,
    "scheduler": SchedulerOpt,
    "shard": ShardOpt,
    "shard_out": ShardOutOpt,
    "lock_timeout": LockOpt,
}


@takes(RelearnSettings, OPTIONS, store=(Path, StoreOpt), as_json=(bool, JsonOpt), quiet=(bool, QuietOpt))
def command(settings: RelearnSettings, store: Path, as_json: bool, quiet: bool) -> None:
    """Relearn the weights from the final data and equal weights, adding no data (Fig. 6)."""
    from dwl_cli.app.relearn import relearn_weights  # lazy: start-up time
    from dwl_cli.cli.progress import progress_bar  # lazy: start-up time

    with progress_bar("relearning", quiet) as bar:
        rec = relearn_weights(store, settings, progress=bar.progress)
    (show_shard if "shard_file" in rec else show_relearn)(rec, as_json)


def show_relearn(rec: dict, as_json: bool) -> None:
    """A relearn record (of `dwl relearn-weights` or `dwl merge`): one row per source, its mean weight over the
    repeats with their standard deviation (--json has the variance too).  Two rankings, which can differ: the
    modal one (the most common ranking among the repeats, in ``ranking_agreement`` of them) and the order of
    the mean weights."""
    runs, repeats = rec["runs"], rec["n_repeats"]
    by_mean = ">".join(n for _, n in sorted(zip(rec["mean"], rec["sources"]), key=lambda x: -x[0]))
    rows = [{"source": n, "mean": m, "var": v, "std": s, "runs": runs, "repeats": repeats, "rule": rec["rule"],
             "modal_ranking": ">".join(rec["ranking"]), "ranking_agreement": rec["ranking_agreement"],
             "mean_ranking": by_mean, "saved": rec["saved"], "record": rec["record"]}
            for n, m, v, s in zip(rec["sources"], rec["mean"], rec["var"], rec["std"])]
    emit_rows(rows, as_json, f"relearned weights, record {rec['record']} ({runs} runs x {repeats} repeats, rule {rec['rule']}, {rec.get('select', 'step')}; "
              f"modal ranking {'>'.join(rec['ranking'])} in {rec['ranking_agreement']:.0%} of repeats)",
              [("source", "Source"), ("mean", "Mean weight"), ("std", "± std", STD)])
