"""`dwl relearn-weights`: relearn the weights from the final data and equal weights, adding no data (Fig. 6).

:func:`relearn_weights` is one store's relearning (spread over workers, a Dask scheduler or shards);
:func:`relearn_stores` steps several stores' relearning together (`dwl reproduce --seeds`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from dwl_cli import cancel, store
from dwl_cli.app import parallel
from dwl_cli.app.common import (
    Progress,
    check_count,
    check_update,
    last_run_id,
    parallel_options,
    same_domain,
    shard_plan,
)
from dwl_cli.experiments.evaluation import (
    RelearnJob,
    merge_relearn,
    relearn_chunk,
    relearn_many,
)
from dwl_cli.core.track import Track
from dwl_cli.core.weights import mean_log_weights
from dwl_cli.errors import InputError
from dwl_cli.files import shards


@cancel.cooperative()  # Ctrl-C stops between runs and steps (dwl_cli.cancel)
def relearn_weights(
    path: Path,
    *,
    runs: int = 50,
    repeats: int = 10,
    seed: int = 0,
    rule: str = "paper",
    eta: float | None = None,
    select: str | None = None,
    gamma: float | None = None,
    save: bool = False,
    workers: int = 1,
    scheduler: str | None = None,
    shard: str | None = None,
    shard_out: Path | None = None,
    lock_timeout: float = 30.0,
    progress: Progress | None = None,
) -> dict:
    """Relearn the weights from the store's data with equal initial weights and no new data.

    Kept as a store record; with ``save`` the mean relearned weights become the
    store's weights.  The repeats are spread over ``workers`` / a Dask
    ``scheduler``; with ``shard`` only repeats ``r % N == I`` run, into a shard
    file (``save`` then happens at `dwl merge`).  ``progress(done, total)`` as the repeats' runs go on.
    """
    if runs < 1 or repeats < 1:
        raise InputError(f"--runs and --repeats: expected at least 1, got {runs} and {repeats}.")
    check_count(runs, "--runs")
    check_count(repeats, "--repeats")
    update = check_update(rule, eta, select=select, gamma=gamma)
    sh = parallel_options(workers, scheduler, shard, shard_out)
    with store.snapshot(path) as snap:
        s, points = snap.summary(), snap.all_points()
    if not any(len(o) for o, _ in points.values()):
        raise InputError("relearn-weights: the store has no data points.")
    indices, out = shard_plan(sh, repeats, "repeats", path, shard_out)
    job = (s.policy, points, Track(s.track), s.robot, seed, runs, update)
    record = merge_relearn(parallel.run_chunks(relearn_chunk, indices, workers, scheduler, args=job, progress=progress))
    if sh:
        params = {"seed": seed, "runs": runs, "repeats": repeats, "rule": rule, "eta": update.eta,
                  "select": update.selection.label, "gamma": update.selection.gamma, "save": save}
        results = {k: record[k] for k in ("sources", "repeats", "final_weights", "rewards", "trajectory")}
        return shards.write(out, "relearn", sh, shards.store_identity(s, points), params, results)
    return save_relearn(path, record, save, lock_timeout)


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


def relearn_stores(paths: Sequence[Path], seeds: Sequence[int], *, runs: int = 50, repeats: int = 10,
                   rule: str = "paper", eta: float | None = None, select: str | None = None,
                   gamma: float | None = None, lock_timeout: float = 30.0) -> list[dict]:
    """:func:`relearn_weights` on several stores (one seed each) at once: run j of every repeat of every
    store steps together.  Each store gets the record relearn_weights would give it, number for number."""
    if runs < 1 or repeats < 1:
        raise InputError(f"--runs and --repeats: expected at least 1, got {runs} and {repeats}.")
    check_count(runs, "--runs")
    check_count(repeats, "--repeats")
    update = check_update(rule, eta, select=select, gamma=gamma)
    with store.snapshots(paths) as snaps:
        loaded = same_domain(snaps)
    jobs = [RelearnJob(s.policy, points, seed, range(repeats)) for seed, (s, points) in zip(seeds, loaded)]
    s0 = loaded[0][0]
    records = relearn_many(jobs, Track(s0.track), s0.robot, runs=runs, update=update)
    return [save_relearn(p, rec, False, lock_timeout) for p, rec in zip(paths, records)]
