"""The paper's Section V experiments as pure functions: evaluation conditions and relearning.

* :func:`evaluate`: test executions with a subset of the sources and learned or
  equal weights, adding no data (Fig. 5).  Every condition runs the same run
  indices, so the conditions meet the same noise (common random numbers).
* :func:`relearn`: from the final data and equal weights, no new data, the
  weights learned over ``runs`` executions, repeated ``repeats`` times (Fig. 6).
  The repeats are stepped together as one batch, each with its own weights.

Run ``i`` draws its numbers from (seed, namespace, i) with the namespaces of
:mod:`dwl_cli.core.sim`, so a result does not depend on batching or sharding.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Literal, Sequence

import numpy as np

from dwl_cli.core.models import PolicyConfig, RobotConfig
from dwl_cli.core.policy import KernelPolicy
from dwl_cli.core.practice import Points, Update, adapt, outcome_of
from dwl_cli.core.rules import get_rule
from dwl_cli.core.rollout import Batch, execute_batches
from dwl_cli.core.selection import STEP, SourceSelection
from dwl_cli.core.sim import EVALUATION_RUNS, RELEARN_RUNS
from dwl_cli.core.track import Track
from dwl_cli.core.values import BadValue
from dwl_cli.core.weights import normalized_weights

WeightsKind = Literal["learned", "equal"]


@dataclass(frozen=True)
class Condition:
    """An evaluation condition: which sources the policy may use, with which weights."""

    name: str
    sources: tuple[str, ...]
    weights: WeightsKind


def paper_conditions(names: Sequence[str]) -> list[Condition]:
    """Fig. 5's conditions: each source alone, all with equal weights, all with learned weights."""
    out = [Condition(n, (n,), "equal") for n in names]
    return out + [Condition("all-equal", tuple(names), "equal"), Condition("all-learned", tuple(names), "learned")]


def summary_stats(x: Sequence[float]) -> dict[str, float]:
    """Mean, sample variance and standard deviation (0 for a single value)."""
    a = np.asarray(x, dtype=float)
    var = float(a.var(ddof=1)) if a.size > 1 else 0.0
    return {"mean": float(a.mean()), "var": var, "std": float(np.sqrt(var))}


def check_sources(points: Points, sources: Sequence[str]) -> None:
    """Refuse an unknown source or one without data: a :class:`BadValue` about the ``sources``."""
    for s in sources:
        if s not in points:
            raise BadValue("sources", f"no source '{s}' in the store (it has {', '.join(points) or 'none'}).")
        if not len(points[s][0]):
            raise BadValue("sources", f"source '{s}' has no data points yet.")


@dataclass(frozen=True)
class EvaluationJob:
    """One store's evaluation: its policy config, points, learned log-weights, seed, conditions and the
    source selection every condition runs with (the paper's, per step, unless told)."""

    config: PolicyConfig
    points: Points
    learned: dict[str, float]
    seed: int
    conditions: Sequence[Condition]
    selection: SourceSelection = STEP


def evaluate(
    config: PolicyConfig,
    points: Points,
    learned: dict[str, float],
    track: Track,
    robot: RobotConfig,
    *,
    seed: int,
    conditions: Sequence[Condition],
    run_indices: Sequence[int],
    selection: SourceSelection = STEP,
) -> list[dict]:
    """Execute every condition once per run index; per condition its runs and statistics.

    All conditions are stepped together as one batch over the union of their
    sources: a condition's rows give the sources it may not use weight 0
    (log w = -inf), which selects exactly as a policy of its own sources would.
    """
    job = EvaluationJob(config, points, learned, seed, conditions, selection)
    return evaluate_many([job], track, robot, run_indices=run_indices)[0]


def evaluate_many(jobs: Sequence[EvaluationJob], track: Track, robot: RobotConfig, *,
                  run_indices: Sequence[int]) -> list[list[dict]]:
    """:func:`evaluate` for several stores (seeds) at once, all their runs stepped together as one batch."""
    batches = []
    for job in jobs:
        names = tuple(dict.fromkeys(s for c in job.conditions for s in c.sources))
        check_sources(job.points, names)
        policy = KernelPolicy(job.config, {s: job.points[s] for s in names})
        rows, indices = [], []
        for cond in job.conditions:
            lw = [(job.learned[s] if cond.weights == "learned" else 0.0) if s in cond.sources else -np.inf
                  for s in names]
            rows += [lw] * len(run_indices)
            indices += list(run_indices)
        batches.append(Batch(policy, np.array(rows), job.seed, indices, EVALUATION_RUNS, job.selection, lean=True))
    return [_evaluation_results(job.conditions, run_indices, runs)
            for job, runs in zip(jobs, execute_batches(batches, track, robot))]


def _evaluation_results(conditions: Sequence[Condition], run_indices: Sequence[int], runs: list) -> list[dict]:
    results = []
    for c, cond in enumerate(conditions):
        mine = runs[c * len(run_indices) : (c + 1) * len(run_indices)]
        per_run = [
            {"run": int(i), "outcome": ex.episode.outcome, "steps": ex.episode.steps, "distance": ex.episode.distance,
             "mean_speed": ex.episode.mean_speed, "reward": ex.episode.reward}
            for i, ex in zip(run_indices, mine)
        ]
        results.append({"name": cond.name, "sources": list(cond.sources), "weights": cond.weights, "per_run": per_run})
    return [with_stats(r) for r in results]


def with_stats(result: dict) -> dict:
    """A condition's result with n, success rate and distance / speed statistics from its runs."""
    runs = sorted(result["per_run"], key=lambda r: r["run"])
    return {
        **result, "per_run": runs, "n": len(runs),
        "success_rate": float(np.mean([r["outcome"] == "success" for r in runs])),
        "distance": summary_stats([r["distance"] for r in runs]),
        "mean_speed": summary_stats([r["mean_speed"] for r in runs]),
    }


@dataclass(frozen=True)
class RelearnJob:
    """One store's relearning: its policy config, points, seed and repeat indices."""

    config: PolicyConfig
    points: Points
    seed: int
    repeats: Sequence[int]


def relearn(
    config: PolicyConfig,
    points: Points,
    track: Track,
    robot: RobotConfig,
    *,
    seed: int,
    runs: int,
    repeats: Sequence[int],
    update: Update = Update(),
) -> dict:
    """Relearn the weights from equal ones over ``runs`` executions, once per repeat index.

    Returns the source names, each repeat's final normalized weights and reward
    history, and the statistics over the repeats (:func:`relearn_stats`).
    """
    return relearn_many([RelearnJob(config, points, seed, repeats)], track, robot, runs=runs, update=update)[0]


def relearn_many(jobs: Sequence[RelearnJob], track: Track, robot: RobotConfig, *, runs: int,
                 update: Update = Update()) -> list[dict]:
    """:func:`relearn` for several stores (seeds) at once: run j of every repeat of every store is one batch."""
    states = []
    for job in jobs:
        names = tuple(n for n, (o, _) in job.points.items() if len(o))
        if not names:
            raise BadValue("sources", "no source has data points.")
        policy = KernelPolicy(job.config, {n: job.points[n] for n in names})
        lw = np.zeros((len(job.repeats), len(names)))
        states.append((names, policy, lw, [[] for _ in job.repeats], [normalized_rows(lw)]))
    for j in range(runs):
        batches = [Batch(policy, lw, job.seed, [r * runs + j for r in job.repeats], RELEARN_RUNS, update.selection,
                         lean=get_rule(update.rule).per_run)
                   for job, (_, policy, lw, _, _) in zip(jobs, states)]
        for (names, _, lw, history, trajectory), ex in zip(states, execute_batches(batches, track, robot)):
            for b, e in enumerate(ex):
                lw[b] = adapt(names, lw[b], e, history[b], update)
                history[b].append(outcome_of(e, names, update.selection))
            trajectory.append(normalized_rows(lw))
    return [relearn_stats({
        "sources": list(names), "runs": runs, "seed": job.seed, "rule": update.rule, "eta": update.eta,
        "select": update.selection.label, "gamma": update.selection.gamma,
        "repeats": [int(r) for r in job.repeats], "final_weights": normalized_rows(lw).tolist(),
        "rewards": [[o.reward for o in h] for h in history], "trajectory": np.stack(trajectory, axis=1).tolist(),
    }) for job, (names, _, lw, history, trajectory) in zip(jobs, states)]


def normalized_rows(lw: np.ndarray) -> np.ndarray:
    """Each row of log-weights (R, m) as weights summing to 1."""
    return np.array([normalized_weights(row) for row in lw])


def relearn_stats(record: dict) -> dict:
    """Mean, variance and ranking agreement of the final weights over the repeats."""
    w = np.asarray(record["final_weights"], dtype=float)
    names = record["sources"]
    ranks = [tuple(names[i] for i in np.argsort(-row, kind="stable")) for row in w]
    modal, count = Counter(ranks).most_common(1)[0]
    ddof = 1 if len(w) > 1 else 0
    return {
        **record, "n_repeats": int(len(w)), "mean": w.mean(axis=0).tolist(), "var": w.var(axis=0, ddof=ddof).tolist(),
        "std": w.std(axis=0, ddof=ddof).tolist(), "ranking": list(modal), "ranking_agreement": count / len(w),
    }


# ---------------------------------------------------------------- chunks (dwl_cli.app.parallel) and their merge
def evaluate_chunk(config: PolicyConfig, points: Points, learned: dict[str, float], track: Track, robot: RobotConfig,
                   seed: int, conditions: Sequence[Condition], selection: SourceSelection,
                   run_indices: Sequence[int]) -> list[dict]:
    """:func:`evaluate` over some run indices, positionally (for :func:`dwl_cli.app.parallel.run_chunks`)."""
    return evaluate(config, points, learned, track, robot, seed=seed, conditions=conditions, run_indices=run_indices,
                    selection=selection)


def merge_evaluations(parts: Sequence[Sequence[dict]]) -> list[dict]:
    """Per condition, the runs of every part together (in run order) with their statistics recomputed.

    Bit-identical to one :func:`evaluate` over all the run indices: each run's
    numbers do not depend on the batch, and the statistics see them in run order.
    """
    out = []
    for c, cond in enumerate(parts[0]):
        if any(part[c]["name"] != cond["name"] for part in parts):
            raise ValueError(f"condition {c} is not '{cond['name']}' in every part")
        per_run = [r for part in parts for r in part[c]["per_run"]]
        out.append(with_stats({k: cond[k] for k in ("name", "sources", "weights")} | {"per_run": per_run}))
    return out


def relearn_chunk(config: PolicyConfig, points: Points, track: Track, robot: RobotConfig, seed: int, runs: int,
                  update: Update, repeats: Sequence[int]) -> dict:
    """:func:`relearn` over some repeat indices, positionally (for :func:`dwl_cli.app.parallel.run_chunks`)."""
    return relearn(config, points, track, robot, seed=seed, runs=runs, repeats=repeats, update=update)


def merge_relearn(parts: Sequence[dict]) -> dict:
    """The repeats of every part together (in repeat order) with :func:`relearn_stats` recomputed."""
    first = parts[0]
    if any(part["sources"] != first["sources"] for part in parts):
        raise ValueError("the parts relearned different sources")
    rows = sorted((row for part in parts for row in zip(part["repeats"], part["final_weights"], part["rewards"],
                                                        part["trajectory"], strict=True)), key=lambda row: row[0])
    base = {k: first[k] for k in ("sources", "runs", "seed", "rule", "eta", "select", "gamma") if k in first}
    return relearn_stats({**base, "repeats": [int(r[0]) for r in rows], "final_weights": [r[1] for r in rows],
                          "rewards": [r[2] for r in rows], "trajectory": [r[3] for r in rows]})
