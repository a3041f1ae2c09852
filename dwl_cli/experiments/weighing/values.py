"""The value u(S) of subsets of the sources, for the methods that need executions: runs 0..R-1 of the
seed's weighing namespace (:data:`~dwl_cli.core.sim.WEIGHING_RUNS`, never the test runs), all in one batch."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

from dwl_cli.experiments.benchmark import condition_means
from dwl_cli.experiments.evaluation import Condition, EvaluationJob, evaluate_many
from dwl_cli.core.domain import Domain
from dwl_cli.core.models import PolicyConfig
from dwl_cli.core.practice import Points
from dwl_cli.core.progress import Progress
from dwl_cli.core.selection import STEP
from dwl_cli.core.sim import WEIGHING_RUNS
from dwl_cli.experiments.weighing.base import Method, utility


@dataclass(frozen=True)
class ValueJob:
    """One seed's subsets to value: its policy config, points, seed and the subsets."""

    config: PolicyConfig
    points: Points
    seed: int
    subsets: Sequence[frozenset]


def subsets_needed(methods: Sequence[Method], names: Sequence[str]) -> list[frozenset]:
    """The union of the subsets the ``methods`` value, smallest first, then in the names' order."""
    order = {n: i for i, n in enumerate(names)}
    found = {s for m in methods for s in m.subsets(names)}
    return sorted(found, key=lambda s: (len(s), sorted(order[n] for n in s)))


def subset_label(subset: frozenset, names: Sequence[str]) -> str:
    """``A,B``: a subset's names in the order of ``names``."""
    return ",".join(n for n in names if n in subset)


def measure_values(jobs: Sequence[ValueJob], domain: Domain, runs: int,
                   progress: Progress | None = None) -> list[dict[frozenset, dict]]:
    """Per job, per subset, executed in ``domain``: ``u``, ``success_rate``, ``reward`` and ``runs``; ``progress(runs done, runs)``."""
    ev_jobs = []
    for job in jobs:
        names = tuple(job.points)
        conds = [Condition(subset_label(s, names), tuple(n for n in names if n in s), "equal") for s in job.subsets]
        ev_jobs.append(EvaluationJob(job.config, job.points, {n: 0.0 for n in names}, job.seed, conds, STEP, WEIGHING_RUNS))
    live = [k for k, j in enumerate(ev_jobs) if j.conditions]
    res = evaluate_many([ev_jobs[k] for k in live], domain, run_indices=range(runs), progress=progress) if live else []
    out: list[dict[frozenset, dict]] = [{} for _ in jobs]
    for k, results in zip(live, res):
        for s, r in zip(jobs[k].subsets, results):
            means = condition_means(r)
            out[k][s] = {"u": utility(means["success_rate"], means["reward"]), **means, "runs": len(r["per_run"])}
    return out
