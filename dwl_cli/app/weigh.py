"""`dwl weigh --method NAME`: source weights by a weighting method of :mod:`dwl_cli.experiments.weighing`,
kept as a ``weights`` record (the store's own weights are not changed); `dwl evaluate --weights RECORD`
executes them.

The record: ``method``, ``family``, ``summary``, ``oracle``, ``needs``; ``sources`` and ``weights`` (name ->
weight, summing to 1); ``detail``; ``seed``, ``runs``, ``trusted``; ``cost``; ``select`` ("step");
``after_run`` and ``points`` per source.
"""

from __future__ import annotations

from pathlib import Path
from time import perf_counter
from typing import Any

from dwl_cli import cancel, store
from dwl_cli.cancel import NOTHING
from dwl_cli.app.common import check_count, domain_of, last_run_id, settings_of, source_data, store_trusted
from dwl_cli.app.settings import WeighSettings
from dwl_cli.experiments.benchmark import condition_means
from dwl_cli.experiments.evaluation import Condition, EvaluationJob, evaluate
from dwl_cli.core.progress import Progress, stages
from dwl_cli.core.values import naming
from dwl_cli.experiments.weighing import WeighInput, get_method
from dwl_cli.experiments.weighing.values import ValueJob, measure_values, subset_label
from dwl_cli.errors import InputError
from dwl_cli.store.schema import WEIGHTS_RECORD


@cancel.cooperative()  # Ctrl-C stops between runs and steps, never inside the commit (dwl_cli.cancel)
def weigh(path: Path, settings: WeighSettings | None = None, /, *, progress: Progress | None = None,
          **options: Any) -> dict:
    """Weigh the store's sources with ``method`` and keep the result as a ``weights`` record (module docstring).

    ``settings``: a :class:`WeighSettings`, or its fields as keyword ``options``.  Bad input is refused before
    any run.  ``progress(done, total)``: the evaluation runs of the methods that execute, then the method's own work.
    """
    settings = settings_of(WeighSettings, settings, options)
    method, runs, seed, force = settings.method, settings.runs, settings.seed, settings.force
    with naming({"weighting method": "--method"}):
        m = get_method(method)
    with store.snapshot(path) as snap:  # the summary, points and their origins of one version
        s = snap.summary()
        points = {n: v for n, v in snap.all_points().items() if len(v[0])}
        if not points:
            raise InputError(f"{path}: the store has no data points to weigh. Run `dwl demonstrate` first.")
        names = tuple(points)
        if m.max_sources is not None and len(names) > m.max_sources and not force:
            raise InputError(f"--method {m.name}: exact over all 2^m - 1 subsets, at most {m.max_sources} sources "
                             f"without --force; {path} has {len(names)} sources with data ({', '.join(names)}). Give "
                             f"--force (it costs {(2 ** len(names) - 1)} x --runs evaluation runs) or use leave-one-out.")
        data = source_data(snap, points)
    who = _trusted(path, m.name, settings.trusted, {n: d.kind for n, d in data.items()}) if m.needs.trusted else None
    executes = m.needs.singles or m.needs.subsets is not None
    if executes:
        check_count(runs, "--runs")
    domain = domain_of(s)
    start = perf_counter()
    values, singles, measured = None, None, {}
    running, own = stages(progress, [m.evaluation_runs(len(names), runs) if executes else 0, 1])
    if m.needs.subsets is not None:
        subsets = m.subsets(names)
        got = measure_values([ValueJob(s.policy, points, seed, subsets)], domain, runs, running)[0]
        values = {k: v["u"] for k, v in got.items()}
        measured = {subset_label(k, names): v for k, v in got.items()}
    if m.needs.singles:
        job = EvaluationJob(s.policy, points, {n: 0.0 for n in names}, seed, [Condition(n, (n,), "equal") for n in names])
        res = evaluate(job, domain, run_indices=range(runs), progress=running)
        singles = {c["name"]: condition_means(c) for c in res}
    inp = WeighInput(names, data, s.policy, tuple(map(float, domain.act_scale)), values, singles, who, own)
    out = m.fn(inp)
    if own:
        own(1, 1)
    seconds = perf_counter() - start
    detail = {**out.detail, **({"subset_values": measured} if measured else {})}
    record = {"method": m.name, "family": m.family, "summary": m.summary, "oracle": m.oracle, "needs": m.needs.text(),
              "sources": list(names), "weights": {n: float(w) for n, w in zip(names, out.weights)}, "detail": detail,
              "seed": seed if executes else None, "runs": runs if executes else None, "trusted": who, "select": "step",
              "cost": {"evaluation_runs": m.evaluation_runs(len(names), runs) if executes else 0,
                       "runs_are": "test runs of --seed (oracle)" if m.needs.singles else
                                   "weighing runs of --seed" if executes else "none",
                       "seconds": float(seconds)},
              "after_run": last_run_id(s), "points": {n: int(len(points[n][0])) for n in names}}
    cancel.saying(lambda n: "the weights record was kept" if n else NOTHING)
    record["record"] = store.transaction(path, lambda tx: tx.put_record(WEIGHTS_RECORD, record),
                                         timeout=settings.lock_timeout)
    return record


def _trusted(path: Path, method: str, given: str | None, kinds: dict[str, str]) -> str:
    if given is not None:
        if given not in kinds:
            raise InputError(f"--trusted: no source '{given}' with data in {path} (it has {', '.join(kinds)}).")
        return given
    found = store_trusted(kinds)
    if found is None:
        teachers = [n for n, k in kinds.items() if k == "teacher"]
        has = f"{len(teachers)} teacher-kind sources ({', '.join(teachers)})" if teachers else "no teacher-kind source"
        raise InputError(f"--method {method}: needs a trusted source and {path} has {has}; give --trusted NAME "
                         f"(one of {', '.join(kinds)}).")
    return found
