"""`dwl evaluate`: test executions per condition (paper Fig. 5), no data added; kept as a store record."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence, get_args

from dwl_cli import cancel, store
from dwl_cli.cancel import NOTHING
from dwl_cli.app import parallel
from dwl_cli.app.common import (
    Progress,
    check_count,
    check_sources,
    last_learning,
    parallel_options,
    record_log_weights,
    same_domain,
    settings_of,
    shard_plan,
    store_trust,
    weights_record,
)
from dwl_cli.app.settings import EvaluateSettings
from dwl_cli.experiments.evaluation import (
    Condition,
    EvaluationJob,
    WeightsKind,
    evaluate_chunk,
    evaluate_many,
    merge_evaluations,
    paper_conditions,
)
from dwl_cli.core.models import to_json
from dwl_cli.core.practice import Update
from dwl_cli.core.rules import RULES
from dwl_cli.core.selection import SourceSelection, parse_hold
from dwl_cli.core.domain import RacetrackDomain
from dwl_cli.app.common import domain_of
from dwl_cli.core.track import Track
from dwl_cli.core.values import naming
from dwl_cli.errors import DwlError, InputError
from dwl_cli.files import shards
from dwl_cli.files.loaders import load_track

WEIGHTS: tuple[str, ...] = tuple(w for w in get_args(WeightsKind) if w != "record")
"""``--weights``'s names: the store's learned weights, or equal weights (or else a weights record, `dwl weigh`)."""
CONDITIONS = ("paper",)
"""``--conditions``: the named sets of conditions (paper: Fig. 5's)."""


def _parse_sources(text: str) -> tuple[str, ...]:
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    if not names:
        raise InputError(f"--sources: expected a comma-separated list of source names, got '{text}'.")
    return names


@cancel.cooperative()  # Ctrl-C stops between runs and steps (dwl_cli.cancel)
def evaluate(path: Path, settings: EvaluateSettings | None = None, /, *, progress: Progress | None = None,
             **options: Any) -> dict:
    """Test executions (no data added) per condition, kept as a store record (``record=False``: only returned,
    its ``record`` None; with ``shard`` a shard file is written instead).

    ``settings``: an :class:`EvaluateSettings`, or its fields as keyword ``options``; ``progress`` is called
    with (runs done, runs).
    """
    settings = settings_of(EvaluateSettings, settings, options)
    cancel.saying(lambda n: "the evaluation record was kept" if n else NOTHING)
    runs, seed, deploy, shard_out = settings.runs, settings.seed, settings.deploy, settings.shard_out
    check_count(runs, "--runs")
    if deploy not in DEPLOY:
        raise InputError(f"--deploy: expected one of {', '.join(DEPLOY)}, got '{deploy}'.")
    sh = parallel_options(settings.workers, settings.scheduler, settings.shard, shard_out)
    # every part read from one snapshot: the weights record, the summary, how the weights were learned, the points
    with store.snapshot(path) as snap:
        given = None if settings.weights in WEIGHTS else weights_record(snap, settings.weights)
        s = snap.summary()
        if settings.select is not None:
            selection = check_selection(settings.select)
        elif given is not None:
            selection = check_selection(given[1].get("select", "step"))
        else:
            selection = learned_selection(snap)
        selection = selection.deployed(deploy == "greedy")
        points = snap.all_points()
        conds = _conditions(path, settings, points, given)
        env = (s.domain or {}).get("env_id") if s.track is None else None
        if env is not None and (settings.track or sh):
            why = "which has no track" if settings.track else "and an env store is evaluated in one process (no shards)"
            raise InputError(f"--{'track' if settings.track else 'shard'}: {path} is a store of env '{env}', {why}; "
                             "leave the option out.")
        test_track = load_track(settings.track) if settings.track else s.track
        domain = domain_of(s) if env is not None or not settings.track else RacetrackDomain(Track(test_track), s.robot)
        check_sources(points, tuple(dict.fromkeys(n for c in conds for n in c.sources)))
        indices, out = shard_plan(sh, runs, "runs", path, shard_out)
        job = EvaluationJob(s.policy, points, s.log_weights, seed, conds, selection,
                            trust=learned_trust(snap, s, points))
        results = merge_evaluations(parallel.run_chunks(evaluate_chunk, indices, settings.workers, settings.scheduler,
                                                        args=(job, domain), progress=progress))
        used = None if given is None else {"record": given[0], "method": given[1].get("method"),
                                           "oracle": bool(given[1].get("oracle")), "weights": given[1].get("weights")}
        if sh:
            params = {"seed": seed, "runs": runs, "track": to_json(test_track), "track_name": test_track.name,
                      "conditions": [{"name": c.name, "sources": list(c.sources), "weights": c.weights} for c in conds],
                      "learned_log_weights": s.log_weights, "select": selection.label, "deploy": deploy,
                      **({"weights_record": used} if used else {})}
            per_run = [{k: c[k] for k in ("name", "sources", "weights", "per_run")} for c in results]
            return shards.write(out, "evaluation", sh, shards.store_identity(s, points), params, per_run)
    record = _record(None if env else test_track.name, seed, runs, results, s.log_weights, selection.label, used, deploy)
    if env is not None:
        record = {**record, "env": env}
    return _save_evaluation(path, record, settings.lock_timeout) if settings.record else {**record, "record": None}


def _conditions(path: Path, settings: EvaluateSettings, points: dict, given: tuple[int, dict] | None) -> list[Condition]:
    with_data = [n for n, (o, _) in points.items() if len(o)]
    if not with_data:
        raise InputError(f"{path}: the store has no data points to evaluate. Run `dwl demonstrate` first.")
    if settings.conditions is not None:
        if settings.conditions not in CONDITIONS:
            raise InputError(f"--conditions: the only named set is 'paper', got '{settings.conditions}'.")
        return paper_conditions(with_data)
    names = _parse_sources(settings.sources) if settings.sources is not None else tuple(with_data)
    if given is not None:
        n, rec = given
        check_sources(points, names)
        return [Condition(f"{','.join(names)} (weights {n}: {rec.get('method')})", names, "record",
                          record_log_weights(n, rec, names))]
    label = ",".join(names) + ("" if len(names) == 1 else f" ({settings.weights})")
    return [Condition(label, names, settings.weights)]  # type: ignore[arg-type]


DEPLOY = ("sampled", "greedy")
"""``--deploy``'s values: each draw sampled from p(z), or the most probable source."""


def learned_selection(snap: store.Snapshot) -> SourceSelection:
    """The selection the store's weights were learned with (:func:`~dwl_cli.app.common.last_learning`), without exploration."""
    how, path = last_learning(snap), snap.path
    text = how["select"] if how else "step"
    try:
        return SourceSelection(parse_hold(text))
    except DwlError:
        raise InputError(f"{path}: {how['from'] if how else 'the store'} recorded select '{text}', expected step, "
                         "segment:N or run; give --select.") from None


def learned_trust(snap: store.Snapshot, s: store.StoreSummary, points: dict) -> object:
    """The state-dependent trust the store's last practice rule learned; None for a rule without one."""
    how = last_learning(snap)
    if not how or not how["from"].startswith("practice") or not getattr(RULES.get(how.get("rule")), "by_state", False):
        return None
    try:
        update = Update(how["rule"], float(how["eta"]), selection=SourceSelection(parse_hold(how["select"]), 0.0))
    except (DwlError, TypeError, ValueError):
        raise InputError(f"{snap.path}: {how['from']} recorded eta {how.get('eta')!r} and select {how.get('select')!r}, "
                         "which are not an update's; run `dwl check` on the store.") from None
    return store_trust(snap, s, update, tuple(points))


def check_selection(text: str) -> SourceSelection:
    """``--select`` (step, segment:N, run) as a selection without exploration."""
    with naming({"source selection": "--select"}):
        return SourceSelection(parse_hold(text))


def _record(track_name: str, seed: int, runs: int, results: list[dict], learned: dict[str, float],
            select: str = "step", weights_record: dict | None = None, deploy: str = "sampled") -> dict:
    return {"track": track_name, "seed": seed, "runs": runs, "select": select,
            **({"deploy": deploy} if deploy != "sampled" else {}), "conditions": results,
            "learned_log_weights": learned, **({"weights_record": weights_record} if weights_record else {})}


def _save_evaluation(path: Path, record: dict, lock_timeout: float) -> dict:
    record["record"] = store.transaction(path, lambda tx: tx.put_record("evaluation", record), timeout=lock_timeout)
    return record


def evaluate_stores(paths: Sequence[Path], seeds: Sequence[int], *, runs: int = 20,
                    lock_timeout: float = 30.0) -> list[dict]:
    """Fig. 5's conditions on several stores (one seed each) as one batch; each store gets :func:`evaluate`'s record."""
    with store.snapshots(paths) as snaps:
        loaded = same_domain(snaps)
        jobs = [paper_job(snap, points, seed) for snap, seed, (_, points) in zip(snaps, seeds, loaded)]
    s0 = loaded[0][0]
    results = evaluate_many(jobs, domain_of(s0), run_indices=range(runs))
    return [save_paper_evaluation(p, s, job, runs, res, lock_timeout) for p, (s, _), res, job in zip(paths, loaded, results, jobs)]


def paper_job(snap: store.Snapshot, points: dict, seed: int) -> EvaluationJob:
    """Fig. 5's conditions on a store (``points`` read from ``snap``), as `dwl evaluate --conditions paper` runs them."""
    with_data = [n for n, (o, _) in points.items() if len(o)]
    if not with_data:
        raise InputError(f"{snap.path}: the store has no data points to evaluate. Run `dwl demonstrate` first.")
    s = snap.summary()
    return EvaluationJob(s.policy, points, s.log_weights, seed, paper_conditions(with_data), learned_selection(snap),
                         trust=learned_trust(snap, s, points))


def save_paper_evaluation(path: Path, s: store.StoreSummary, job: EvaluationJob, runs: int, results: list[dict],
                          lock_timeout: float = 30.0) -> dict:
    """:func:`paper_job`'s results over runs 0..runs-1 kept as the store's evaluation record."""
    record = _record(s.track.name, job.seed, runs, results, s.log_weights, job.selection.label)
    return _save_evaluation(path, record, lock_timeout)
