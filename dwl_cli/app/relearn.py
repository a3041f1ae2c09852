"""`dwl relearn-weights`: relearn the weights from the final data and equal weights, adding no data (Fig. 6)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

from dwl_cli import cancel, store
from dwl_cli.cancel import NOTHING
from dwl_cli.app import parallel
from dwl_cli.app.common import domain_of
from dwl_cli.app.common import (
    Progress,
    check_count,
    check_update,
    last_run_id,
    parallel_options,
    same_domain,
    settings_of,
    shard_plan,
)
from dwl_cli.app.settings import RelearnSettings
from dwl_cli.experiments.evaluation import (
    RelearnJob,
    merge_relearn,
    relearn_chunk,
    relearn_many,
)
from dwl_cli.core.practice import Update
from dwl_cli.core.weights import mean_log_weights
from dwl_cli.errors import InputError
from dwl_cli.files import shards


@cancel.cooperative()  # Ctrl-C stops between runs and steps (dwl_cli.cancel)
def relearn_weights(path: Path, settings: RelearnSettings | None = None, /, *, progress: Progress | None = None,
                    **options: Any) -> dict:
    """Relearn the weights from the store's data with equal initial weights and no new data, kept as a store
    record (with ``save`` its mean weights become the store's).

    ``settings``: a :class:`RelearnSettings`, or its fields as keyword ``options``; ``progress`` is called with
    (runs done, runs).  With ``shard`` a shard file is written instead (``save`` then happens at `dwl merge`).
    """
    settings = settings_of(RelearnSettings, settings, options)
    cancel.saying(lambda n: "the relearn record was kept" if n else NOTHING)
    runs, repeats, seed, shard_out = settings.runs, settings.repeats, settings.seed, settings.shard_out
    update = _check(runs, repeats, settings)
    sh = parallel_options(settings.workers, settings.scheduler, settings.shard, shard_out)
    with store.snapshot(path) as snap:
        s, points = snap.summary(), snap.all_points()
    if not any(len(o) for o, _ in points.values()):
        raise InputError("relearn-weights: the store has no data points.")
    if sh and s.track is None:
        raise InputError(f"--shard: {path} is a store of env '{(s.domain or {}).get('env_id')}', and an env store is "
                         "relearned in one process (no shards); leave the option out.")
    indices, out = shard_plan(sh, repeats, "repeats", path, shard_out)
    args = (RelearnJob(s.policy, points, seed, range(repeats)), domain_of(s), runs, update)
    record = merge_relearn(parallel.run_chunks(relearn_chunk, indices, settings.workers, settings.scheduler, args=args,
                                               progress=progress))
    if sh:
        params = {"seed": seed, "runs": runs, "repeats": repeats, "rule": settings.update, "eta": update.eta,
                  "select": update.selection.label, "gamma": update.selection.gamma, "save": settings.save}
        results = {k: record[k] for k in ("sources", "repeats", "final_weights", "rewards", "trajectory")}
        return shards.write(out, "relearn", sh, shards.store_identity(s, points), params, results)
    return save_relearn(path, record, settings.save, settings.lock_timeout)


def _check(runs: int, repeats: int, settings: RelearnSettings) -> Update:
    """Check ``--runs`` and ``--repeats``; the update of ``--update``, ``--eta``, ``--select`` and ``--gamma``."""
    if runs < 1 or repeats < 1:
        raise InputError(f"--runs and --repeats: expected at least 1, got {runs} and {repeats}.")
    check_count(runs, "--runs")
    check_count(repeats, "--repeats")
    return check_update(settings.update, settings.eta, select=settings.select, gamma=settings.gamma)


def save_relearn(path: Path, record: dict, save: bool = False, lock_timeout: float = 30.0) -> dict:
    """The relearn ``record`` kept as a store record (with ``save``, its mean weights become the store's)."""
    def change(tx: store.Transaction) -> dict:
        if save:
            tx.set_log_weights(mean_log_weights(record["sources"], record["mean"]))
            record["after_run"] = last_run_id(tx.summary)
        record["saved"] = save
        record["record"] = tx.put_record("relearn", record)
        return record

    return store.transaction(path, change, timeout=lock_timeout)


def relearn_stores(paths: Sequence[Path], seeds: Sequence[int], settings: RelearnSettings | None = None, /,
                   **options: Any) -> list[dict]:
    """:func:`relearn_weights` on several stores (one seed each, not ``settings.seed``) at once, number for number;
    run j of every repeat of every store steps together."""
    settings = settings_of(RelearnSettings, settings, options)
    update = _check(settings.runs, settings.repeats, settings)
    with store.snapshots(paths) as snaps:
        loaded = same_domain(snaps)
    jobs = [RelearnJob(s.policy, points, seed, range(settings.repeats)) for seed, (s, points) in zip(seeds, loaded)]
    s0 = loaded[0][0]
    records = relearn_many(jobs, domain_of(s0), runs=settings.runs, update=update)
    return [save_relearn(p, rec, False, settings.lock_timeout) for p, rec in zip(paths, records)]
