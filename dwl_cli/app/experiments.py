"""The paper's Section V and its figures: `dwl evaluate`, `dwl relearn-weights` and `dwl plot`."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from dwl_cli import store
from dwl_cli.app import parallel
from dwl_cli.core.models import to_json
from dwl_cli.core.track import Track
from dwl_cli.errors import InputError
from dwl_cli.io import shards
from dwl_cli.io.loaders import load_track


def _parse_sources(text: str) -> tuple[str, ...]:
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    if not names:
        raise InputError(f"--sources: expected a comma-separated list of source names, got '{text}'.")
    return names


def _shard_plan(sh, n: int, what: str, path: Path, shard_out: Path | None) -> tuple[list[int], Path | None]:
    """The indices 0..n-1 this process runs (a shard's share, or all) and the shard file to write (or None)."""
    if sh is None:
        return list(range(n)), None
    return sh.take(range(n), what), shards.check_out(shard_out or shards.default_out(path, sh))


def evaluate(
    path: Path,
    *,
    sources: str | None = None,
    weights: str = "learned",
    conditions: str | None = None,
    runs: int = 20,
    track: str | None = None,
    seed: int = 0,
    workers: int = 1,
    scheduler: str | None = None,
    shard: str | None = None,
    shard_out: Path | None = None,
    lock_timeout: float = 30.0,
) -> dict:
    """Test executions (no data added) per condition; the evaluation is kept as a store record.

    ``conditions='paper'`` runs Fig. 5's conditions; otherwise one condition of
    ``sources`` (default: all) with ``weights`` learned or equal.  The run indices
    are spread over ``workers`` processes or a Dask ``scheduler``; with ``shard``
    ("I/N", or a Slurm array's environment) only runs ``i % N == I`` run and a
    shard file is written instead of the record (:mod:`dwl_cli.shards`).
    """
    from dwl_cli.core.experiments import (
        Condition,
        check_sources,
        evaluate_chunk,
        merge_evaluations,
        paper_conditions,
    )

    if runs < 1:
        raise InputError(f"--runs: expected at least 1, got {runs}.")
    if weights not in ("learned", "equal"):
        raise InputError(f"--weights: expected learned or equal, got '{weights}'.")
    sh = shards.options(workers, scheduler, shard, shard_out)
    s = store.read_summary(path)
    points = store.read_all_points(path)
    with_data = [n for n, (o, _) in points.items() if len(o)]
    if not with_data:
        raise InputError(f"{path}: the store has no data points to evaluate. Run `dwl demonstrate` first.")
    if conditions is not None:
        if conditions != "paper":
            raise InputError(f"--conditions: the only named set is 'paper', got '{conditions}'.")
        conds = paper_conditions(with_data)
    else:
        names = _parse_sources(sources) if sources else tuple(with_data)
        label = ",".join(names) + ("" if len(names) == 1 else f" ({weights})")
        conds = [Condition(label, names, weights)]  # type: ignore[arg-type]
    test_track = load_track(track) if track else s.track
    check_sources(points, tuple(dict.fromkeys(n for c in conds for n in c.sources)))
    indices, out = _shard_plan(sh, runs, "runs", path, shard_out)
    job = (s.policy, points, s.log_weights, Track(test_track), s.robot, seed, conds)
    results = merge_evaluations(parallel.run_chunks(evaluate_chunk, indices, workers, scheduler, args=job))
    if sh:
        params = {"seed": seed, "runs": runs, "track": to_json(test_track), "track_name": test_track.name,
                  "conditions": [{"name": c.name, "sources": list(c.sources), "weights": c.weights} for c in conds],
                  "learned_log_weights": s.log_weights}
        per_run = [{k: c[k] for k in ("name", "sources", "weights", "per_run")} for c in results]
        return shards.write(out, "evaluation", sh, shards.store_identity(s, points), params, per_run)
    return _save_evaluation(path, test_track.name, seed, runs, results, s.log_weights, lock_timeout)


def _save_evaluation(path: Path, track_name: str, seed: int, runs: int, results: list[dict],
                     learned: dict[str, float], lock_timeout: float) -> dict:
    record = {"track": track_name, "seed": seed, "runs": runs, "conditions": results, "learned_log_weights": learned}
    with store.transaction(path, lock_timeout=lock_timeout) as tx:
        record["record"] = tx.put_record("evaluation", record)
    return record


def _same_domain(paths: Sequence[Path]) -> list[tuple[store.StoreSummary, dict]]:
    """Each store's summary and points; refuses stores of different tracks or robots (they cannot step together)."""
    out = [(store.read_summary(p), store.read_all_points(p)) for p in paths]
    for p, (s, _) in zip(paths, out):
        if (s.track, s.robot) != (out[0][0].track, out[0][0].robot):
            raise InputError(f"{p}: its track or robot differs from {paths[0]}'s; evaluate them separately.")
    return out


def evaluate_stores(paths: Sequence[Path], seeds: Sequence[int], *, runs: int = 20,
                    lock_timeout: float = 30.0) -> list[dict]:
    """Fig. 5's conditions on several stores (one seed each) at once: all their runs step together as one batch.

    Each store gets the record :func:`evaluate` with ``conditions='paper'`` would give it, number for number.
    """
    from dwl_cli.core.experiments import EvaluationJob, evaluate_many, paper_conditions

    loaded = _same_domain(paths)
    jobs = []
    for p, seed, (s, points) in zip(paths, seeds, loaded):
        with_data = [n for n, (o, _) in points.items() if len(o)]
        if not with_data:
            raise InputError(f"{p}: the store has no data points to evaluate. Run `dwl demonstrate` first.")
        jobs.append(EvaluationJob(s.policy, points, s.log_weights, seed, paper_conditions(with_data)))
    s0 = loaded[0][0]
    results = evaluate_many(jobs, Track(s0.track), s0.robot, run_indices=range(runs))
    return [_save_evaluation(p, s0.track.name, seed, runs, res, s.log_weights, lock_timeout)
            for p, seed, (s, _), res in zip(paths, seeds, loaded, results)]


def relearn_weights(
    path: Path,
    *,
    runs: int = 50,
    repeats: int = 10,
    seed: int = 0,
    rule: str = "paper",
    eta: float = 1.0,
    save: bool = False,
    workers: int = 1,
    scheduler: str | None = None,
    shard: str | None = None,
    shard_out: Path | None = None,
    lock_timeout: float = 30.0,
) -> dict:
    """Relearn the weights from the store's data with equal initial weights and no new data.

    Kept as a store record; with ``save`` the mean relearned weights become the
    store's weights.  The repeats are spread over ``workers`` / a Dask
    ``scheduler``; with ``shard`` only repeats ``r % N == I`` run, into a shard
    file (``save`` then happens at `dwl merge`).
    """
    from dwl_cli.core.experiments import merge_relearn, relearn_chunk
    from dwl_cli.core.practice import Update

    if runs < 1 or repeats < 1:
        raise InputError(f"--runs and --repeats: expected at least 1, got {runs} and {repeats}.")
    update = Update(rule=rule, eta=eta)  # type: ignore[arg-type]
    sh = shards.options(workers, scheduler, shard, shard_out)
    s = store.read_summary(path)
    points = store.read_all_points(path)
    if not any(len(o) for o, _ in points.values()):
        raise InputError("relearn-weights: the store has no data points.")
    indices, out = _shard_plan(sh, repeats, "repeats", path, shard_out)
    job = (s.policy, points, Track(s.track), s.robot, seed, runs, update)
    record = merge_relearn(parallel.run_chunks(relearn_chunk, indices, workers, scheduler, args=job))
    if sh:
        params = {"seed": seed, "runs": runs, "repeats": repeats, "rule": rule, "eta": eta, "save": save}
        results = {k: record[k] for k in ("sources", "repeats", "final_weights", "rewards", "trajectory")}
        return shards.write(out, "relearn", sh, shards.store_identity(s, points), params, results)
    return _save_relearn(path, record, save, lock_timeout)


def _save_relearn(path: Path, record: dict, save: bool, lock_timeout: float) -> dict:
    with store.transaction(path, lock_timeout=lock_timeout) as tx:
        if save:
            tx.set_log_weights({n: float(np.log(max(w, 1e-300))) for n, w in zip(record["sources"], record["mean"])})
        record["saved"] = save
        record["record"] = tx.put_record("relearn", record)
    return record


def relearn_stores(paths: Sequence[Path], seeds: Sequence[int], *, runs: int = 50, repeats: int = 10,
                   rule: str = "paper", eta: float = 1.0, lock_timeout: float = 30.0) -> list[dict]:
    """:func:`relearn_weights` on several stores (one seed each) at once: run j of every repeat of every
    store steps together.  Each store gets the record relearn_weights would give it, number for number."""
    from dwl_cli.core.experiments import RelearnJob, relearn_many
    from dwl_cli.core.practice import Update

    if runs < 1 or repeats < 1:
        raise InputError(f"--runs and --repeats: expected at least 1, got {runs} and {repeats}.")
    update = Update(rule=rule, eta=eta)  # type: ignore[arg-type]
    loaded = _same_domain(paths)
    jobs = [RelearnJob(s.policy, points, seed, range(repeats)) for seed, (s, points) in zip(seeds, loaded)]
    s0 = loaded[0][0]
    records = relearn_many(jobs, Track(s0.track), s0.robot, runs=runs, update=update)
    return [_save_relearn(p, rec, False, lock_timeout) for p, rec in zip(paths, records)]


# ---------------------------------------------------------------- figures
def practice_history(path: Path) -> list[dict]:
    """Per practice run: weights after it (normalized), each source's data share, distance, mean speed."""
    from dwl_cli.core.weights import normalized_weights

    s = store.read_summary(path)
    origins = store.read_origins(path)
    practice_runs = [r for r in s.runs if r.kind == "practice"]
    out = []
    for r in practice_runs:
        t = store.read_run(path, r.run_id)
        w = normalized_weights(np.asarray(t.log_weights_after))
        counts = {n: int(np.sum(o <= r.run_id)) for n, o in origins.items()}
        total = sum(counts.values()) or 1
        out.append({"run": r.run_id, "weights": dict(zip(t.source_names, map(float, w))),
                    "share": {n: c / total for n, c in counts.items() if c}, "distance": r.distance,
                    "mean_speed": r.mean_speed, "outcome": r.outcome})
    return out


FIGURES = ("weights", "performance", "evaluation", "relearn", "run")


def plot(path: Path, *, figure: str, out: Path, run_id: int | None = None) -> Path:
    """Draw one of the paper's figures (or one run on the track) from the store into ``out``."""
    from dwl_cli.io import figures as plots

    if figure not in FIGURES:
        raise InputError(f"--figure: expected one of {', '.join(FIGURES)}, got '{figure}'.")
    plots.check_out(Path(out))
    if figure in ("weights", "performance"):
        history = practice_history(path)
        if not history:
            raise InputError(f"{path}: no practice runs yet; figure '{figure}' needs `dwl practice` first.")
        (plots.plot_weights if figure == "weights" else plots.plot_performance)(history, Path(out))
    elif figure in ("evaluation", "relearn"):
        records = store.read_records(path, figure)
        if not records:
            cmd = "evaluate" if figure == "evaluation" else "relearn-weights"
            raise InputError(f"{path}: no {figure} record yet; figure '{figure}' needs `dwl {cmd}` first.")
        (plots.plot_evaluation if figure == "evaluation" else plots.plot_relearn)(records[-1], Path(out))
    else:
        if run_id is None:
            raise InputError("--figure run needs --run ID.")
        trace = store.read_run(path, run_id)
        plots.plot_run(Track(store.read_summary(path).track), trace, Path(out))
    return Path(out)
