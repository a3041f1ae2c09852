"""The weighting methods (:mod:`dwl_cli.experiments.weighing`) scored beside the DWL rules on the benchmark.

Each method weighs the rules' sources; its weights run per step on the same test runs and are scored by
:func:`~dwl_cli.experiments.benchmark.score_rule`.  Cost: ``evaluation_runs`` a method spends on its own
estimates, ``practice_runs`` a rule's while it learns, ``seconds`` its arithmetic plus its runs at the
batch's mean time per run."""

from __future__ import annotations

from dataclasses import dataclass, replace
from time import perf_counter
from typing import Mapping, Sequence

import numpy as np

from dwl_cli.experiments.benchmark import (
    Entry,
    Known,
    Learned,
    ScenarioJob,
    Scoring,
    evaluate_weights,
    score_weights,
)
from dwl_cli.core.selection import STEP, SourceSelection
from dwl_cli.experiments.weighing import Method, SourceData, WeighInput
from dwl_cli.experiments.weighing.values import (
    ValueJob,
    measure_values,
    subset_label,
    subsets_needed,
)


def skipped_reason(method: Method, names: Sequence[str], trusted: str | None, force: bool) -> str | None:
    """Why ``method`` cannot weigh ``names`` (None: it can)."""
    if method.needs.trusted and trusted is None:
        return "needs a trusted source; this scenario has none"
    if method.max_sources is not None and len(names) > method.max_sources and not force:
        return f"{len(names)} sources > {method.max_sources} without --force"
    return None


@dataclass(frozen=True)
class Weighing:
    """The methods scored and, per job k, the sources' ``data[k]`` and ``trusted[k]`` source; ``force``: past max_sources."""

    methods: Sequence[Method]
    data: Sequence[Mapping[str, SourceData]]
    trusted: Sequence[str | None]
    force: bool = False


def weigh_jobs(jobs: Sequence[ScenarioJob], weighing: Weighing, singles: Sequence[Mapping[str, Mapping[str, float]]],
               scoring: Scoring, truth_seconds_per_run: float | None = None) -> list[dict[str, dict]]:
    """Per job, per method: ``weights`` (m,), ``detail``, ``oracle``, ``family``, ``needs`` and ``cost``
    (``singles[k]``: job k's sources alone, the oracle's input)."""
    methods, data, trusted = weighing.methods, weighing.data, weighing.trusted
    domain, runs = scoring.domain, scoring.eval_runs
    vjobs = [ValueJob(job.config, job.points, job.seed, subsets_needed(methods, list(job.points))) for job in jobs]
    start = perf_counter()
    values = measure_values(vjobs, domain, runs)
    n_value_runs = sum(len(v.subsets) for v in vjobs) * runs
    per_run = (perf_counter() - start) / n_value_runs if n_value_runs else None
    out = []
    for k, job in enumerate(jobs):
        names = tuple(job.points)
        mine = {}
        inp = WeighInput(names, data[k], job.config, tuple(map(float, domain.act_scale)),
                         values={s: v["u"] for s, v in values[k].items()}, singles=singles[k], trusted=trusted[k])
        for m in methods:
            t0 = perf_counter()
            res = m.fn(inp)
            seconds = perf_counter() - t0
            own = len(m.subsets(names)) * runs
            oracle_runs = len(names) * runs if m.needs.singles else 0
            seconds += own * (per_run or 0.0) + oracle_runs * (truth_seconds_per_run or 0.0)
            detail = dict(res.detail)
            if own:
                detail["subset_values"] = {subset_label(s, names): values[k][s] for s in m.subsets(names)}
            mine[m.name] = {"weights": [float(x) for x in res.weights], "detail": detail, "oracle": m.oracle,
                            "family": m.family, "needs": m.needs.text(),
                            "cost": {"evaluation_runs": own + oracle_runs, "practice_runs": 0,
                                     "runs_are": "test runs (oracle)" if oracle_runs else "weighing runs" if own else "none",
                                     "seconds": float(seconds)}}
        out.append(mine)
    return out


def score_with_methods(jobs: Sequence[ScenarioJob], rules: Sequence[Entry], learned: Learned, weighing: Weighing,
                       scoring: Scoring, *, known: Sequence[Known | None] | None = None) -> list[dict]:
    """:func:`~dwl_cli.experiments.benchmark.score_weights` of the rules' ``learned`` weights and each method's:
    per seed ``rules`` as without methods, and ``methods`` (or ``{"skipped": reason}``, decided from job 0)."""
    methods, trusted = weighing.methods, weighing.trusted
    names0 = list(jobs[0].points)
    skipped = {m.name: r for m in methods if (r := skipped_reason(m, names0, trusted[0], weighing.force)) is not None}
    run = [m for m in methods if m.name not in skipped]
    selections: list[SourceSelection] = [e.selection for e in rules] + [STEP]
    start = perf_counter()
    truth, _ = evaluate_weights(jobs, [[] for _ in jobs], selections, scoring, known)
    truth_runs = _truth_runs(jobs, selections, known) * scoring.eval_runs
    weighed = weigh_jobs(jobs, replace(weighing, methods=run), [t["single"] for t in truth], scoring,
                         (perf_counter() - start) / truth_runs if truth_runs else None)
    entries = list(rules) + [Entry(m.name, STEP, {"select": STEP.label}, group="methods") for m in run]
    lw = [list(r) + [_log(w[m.name]["weights"]) for m in run] for r, w in zip(learned.log_weights, weighed)]
    ws = [list(r) + [w[m.name]["weights"] for m in run] for r, w in zip(learned.weights, weighed)]
    tr = None if learned.trusts is None else [list(t) + [None] * len(run) for t in learned.trusts]
    out = score_weights(jobs, entries, Learned(lw, ws, tr), scoring, truth)
    for seed, w in zip(out, weighed):
        got = seed.setdefault("methods", {})
        for m in methods:
            got[m.name] = ({"skipped": skipped[m.name]} if m.name in skipped else
                           {**got[m.name], **{k: v for k, v in w[m.name].items() if k != "weights"}})
    return out


def _truth_runs(jobs: Sequence[ScenarioJob], selections: Sequence[SourceSelection], known: Sequence[Known | None] | None) -> int:
    """The ground truth's conditions :func:`~dwl_cli.experiments.benchmark.evaluate_weights` executes."""
    holds = {s.hold for s in selections} | {1}
    n = 0
    for k, job in enumerate(jobs):
        have = (known[k] if known is not None else None) or {}
        n += (len(job.points) if have.get("single") is None else 0) + sum(h not in have.get("equal", {}) for h in holds)
    return n


def _log(weights: Sequence[float]) -> np.ndarray:
    """Log-weights (m,) of weights: -inf for 0."""
    w = np.asarray(weights, dtype=float)
    with np.errstate(divide="ignore"):
        return np.log(w)
