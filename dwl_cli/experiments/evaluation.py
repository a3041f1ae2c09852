"""The paper's Section V experiments as pure functions: evaluation conditions (Fig. 5) and relearning (Fig. 6).

Run ``i`` draws its numbers from (seed, namespace, i) (:mod:`dwl_cli.core.sim`), so every condition meets
the same noise and a result does not depend on batching or sharding.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, replace
from typing import Literal, Mapping, Sequence

import numpy as np

from dwl_cli.core.domain import Domain, RacetrackDomain
from dwl_cli.core.models import PolicyConfig
from dwl_cli.core.policy import KernelPolicy
from dwl_cli.core.practice import Points, Update, adapt, check_credits, outcome_of, run_steps, trust_of
from dwl_cli.core.progress import Progress, scaled, stages
from dwl_cli.core.rules import get_rule
from dwl_cli.core.rollout import Batch, execute_batches
from dwl_cli.core.selection import STEP, SourceSelection
from dwl_cli.core.sim import EVALUATION_RUNS, RELEARN_RUNS
from dwl_cli.core.values import BadValue
from dwl_cli.core.weights import normalized_weights

WeightsKind = Literal["learned", "equal", "record"]


@dataclass(frozen=True)
class Condition:
    """The sources the policy may use, with the learned, equal or (``record``) ``given`` log-weights
    ((source, log w) pairs of a `dwl weigh` record, -inf for weight 0)."""

    name: str
    sources: tuple[str, ...]
    weights: WeightsKind
    given: tuple[tuple[str, float], ...] | None = None

    def log_weight(self, source: str, learned: Mapping[str, float]) -> float:
        if source not in self.sources:
            return -np.inf
        if self.weights == "record":
            return dict(self.given or ())[source]
        return learned[source] if self.weights == "learned" else 0.0


def paper_conditions(names: Sequence[str]) -> list[Condition]:
    """Fig. 5's conditions: each source alone, all equal, all learned."""
    out = [Condition(n, (n,), "equal") for n in names]
    return out + [Condition("all-equal", tuple(names), "equal"), Condition("all-learned", tuple(names), "learned")]


def summary_stats(x: Sequence[float]) -> dict[str, float]:
    a = np.asarray(x, dtype=float)
    var = float(a.var(ddof=1)) if a.size > 1 else 0.0
    return {"mean": float(a.mean()), "var": var, "std": float(np.sqrt(var))}


def check_sources(points: Points, sources: Sequence[str]) -> None:
    for s in sources:
        if s not in points:
            raise BadValue("sources", f"no source '{s}' in the store (it has {', '.join(points) or 'none'}).")
        if not len(points[s][0]):
            raise BadValue("sources", f"source '{s}' has no data points yet.")


@dataclass(frozen=True)
class EvaluationJob:
    """What one store's evaluation runs: its policy, points and learned log-weights, the conditions, the
    selection they run with, the namespace of the runs (:mod:`dwl_cli.core.sim`) and the state-dependent
    ``trust`` of the ``learned`` condition (:mod:`dwl_cli.core.rules.local`; None: none)."""

    config: PolicyConfig
    points: Points
    learned: dict[str, float]
    seed: int
    conditions: Sequence[Condition]
    selection: SourceSelection = STEP
    namespace: int = EVALUATION_RUNS
    trust: object = None


def evaluate(job: EvaluationJob, domain: Domain, *, run_indices: Sequence[int],
             progress: Progress | None = None) -> list[dict]:
    """Execute every condition of ``job`` in ``domain`` once per run index, as one batch; per condition its
    runs and statistics."""
    return evaluate_many([job], domain, run_indices=run_indices, progress=progress)[0]


def evaluate_many(jobs: Sequence[EvaluationJob], domain: Domain, *,
                  run_indices: Sequence[int], progress: Progress | None = None) -> list[list[dict]]:
    """:func:`evaluate` for several stores (seeds) at once, as one batch."""
    return evaluate_runs(jobs, [run_indices] * len(jobs), domain, progress)


def evaluate_runs(jobs: Sequence[EvaluationJob], run_indices: Sequence[Sequence[int]], domain: Domain,
                  progress: Progress | None = None) -> list[list[dict]]:
    """:func:`evaluate_many` with ``run_indices[k]`` for ``jobs[k]``."""
    batches = []
    for job, ix in zip(jobs, run_indices):
        names = tuple(dict.fromkeys(s for c in job.conditions for s in c.sources))
        check_sources(job.points, names)
        policy = KernelPolicy(job.config, {s: job.points[s] for s in names})
        rows, indices, trust = [], [], []
        for cond in job.conditions:
            lw = [cond.log_weight(s, job.learned) for s in names]
            rows += [lw] * len(ix)
            indices += list(ix)
            trust += [job.trust if cond.weights == "learned" else None] * len(ix)
        batches.append(Batch(policy, np.array(rows), job.seed, indices, job.namespace, job.selection, lean=True,
                             trust=trust if job.trust is not None else None))
    return [_evaluation_results(job.conditions, ix, runs)
            for job, ix, runs in zip(jobs, run_indices, execute_batches(batches, domain, progress))]


def _evaluation_results(conditions: Sequence[Condition], run_indices: Sequence[int], runs: list) -> list[dict]:
    results = []
    for c, cond in enumerate(conditions):
        mine = runs[c * len(run_indices) : (c + 1) * len(run_indices)]
        per_run = [
            {"run": int(i), "outcome": ex.episode.outcome, "steps": ex.episode.steps, "distance": ex.episode.distance,
             "mean_speed": ex.episode.mean_speed, "reward": ex.episode.reward,
             **({} if ex.episode.ret is None else {"ret": ex.episode.ret})}
            for i, ex in zip(run_indices, mine)
        ]
        results.append({"name": cond.name, "sources": list(cond.sources), "weights": cond.weights, "per_run": per_run})
    return [with_stats(r) for r in results]


def with_stats(result: dict) -> dict:
    """A condition's result with n, success rate and distance / speed statistics of its runs; runs that all
    have a return (``ret``, a domain's other than the racetrack) add return and reward statistics."""
    runs = sorted(result["per_run"], key=lambda r: r["run"])
    returns = [r["ret"] for r in runs if r.get("ret") is not None]
    by_return = {"return": summary_stats(returns), "reward": summary_stats([r["reward"] for r in runs])} \
        if runs and len(returns) == len(runs) else {}
    return {
        **result, "per_run": runs, "n": len(runs),
        "success_rate": float(np.mean([r["outcome"] == "success" for r in runs])),
        "distance": summary_stats([r["distance"] for r in runs]),
        "mean_speed": summary_stats([r["mean_speed"] for r in runs]),
        **by_return,
    }


@dataclass(frozen=True)
class RelearnJob:
    """What one store's relearning runs: its policy, points, seed and repeat indices."""

    config: PolicyConfig
    points: Points
    seed: int
    repeats: Sequence[int]


def relearn(job: RelearnJob, domain: Domain, *, runs: int, update: Update = Update(),
            progress: Progress | None = None) -> dict:
    """Relearn the weights from equal ones over ``runs`` executions in ``domain``, once per repeat of ``job``:
    the sources, each repeat's final normalized weights and rewards, and :func:`relearn_stats`."""
    return relearn_many([job], domain, runs=runs, update=update, progress=progress)[0]


def relearn_many(jobs: Sequence[RelearnJob], domain: Domain, *, runs: int,
                 update: Update = Update(), progress: Progress | None = None) -> list[dict]:
    """:func:`relearn` for several stores (seeds) at once: run j of every repeat is one batch."""
    return relearn_tasks([(job, update) for job in jobs], domain, runs=runs, progress=progress)


def relearn_tasks(tasks: Sequence[tuple[RelearnJob, Update]], domain: Domain, *,
                  runs: int, progress: Progress | None = None) -> list[dict]:
    """:func:`relearn` of several (store, update) pairs at once, one record each, with the numbers each
    gives alone; pairs of one store (the same config and points objects) share its policy."""
    states, policies = [], {}
    for _, update in tasks:
        check_credits(update, domain)
    for job, update in tasks:
        names = tuple(n for n, (o, _) in job.points.items() if len(o))
        if not names:
            raise BadValue("sources", "no source has data points.")
        key = (id(job.config), id(job.points))
        if key not in policies:
            policies[key] = KernelPolicy(job.config, {n: job.points[n] for n in names})
        lw = np.zeros((len(job.repeats), len(names)))
        states.append((names, policies[key], lw, [[] for _ in job.repeats], [normalized_rows(lw)]))
    # a rule whose weights depend on the state: each repeat's trust, from its own runs' steps
    steps = [[[] for _ in job.repeats] for job, _ in tasks]
    trusts = [[trust_of(u, names, []) for _ in job.repeats] for (job, u), (names, *_) in zip(tasks, states)]
    for j in range(runs):
        batches = [Batch(policy, lw, job.seed, [r * runs + j for r in job.repeats], RELEARN_RUNS, update.selection,
                         lean=get_rule(update.rule).per_run, trust=tr if tr[0] is not None else None)
                   for (job, update), (_, policy, lw, _, _), tr in zip(tasks, states, trusts)]
        executed = execute_batches(batches, domain, scaled(progress, j, 1, runs))
        for (job, update), (names, _, lw, history, trajectory), ex, st, tr in zip(tasks, states, executed, steps, trusts):
            for b, e in enumerate(ex):
                lw[b] = adapt(names, lw[b], e, history[b], update, domain)
                history[b].append(outcome_of(e, names, update.selection, domain))
                if tr[b] is not None:
                    st[b].append(run_steps(e, job.config, domain))
                    tr[b] = trust_of(update, names, st[b])
            trajectory.append(normalized_rows(lw))
    return [relearn_stats({
        "sources": list(names), "runs": runs, "seed": job.seed, "rule": update.rule, "eta": update.eta,
        "select": update.selection.label, "gamma": update.selection.gamma,
        "repeats": [int(r) for r in job.repeats], "final_weights": normalized_rows(lw).tolist(),
        "rewards": [[o.reward for o in h] for h in history], "trajectory": np.stack(trajectory, axis=1).tolist(),
    }) for (job, update), (names, _, lw, history, trajectory) in zip(tasks, states)]


def normalized_rows(lw: np.ndarray) -> np.ndarray:
    """Each row of log-weights (R, m) as weights summing to 1 (R, m)."""
    return np.array([normalized_weights(row) for row in lw])


def relearn_stats(record: dict) -> dict:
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
def evaluate_chunk(job: EvaluationJob, domain: Domain, run_indices: Sequence[int],
                   progress: Progress | None = None) -> list[dict]:
    """:func:`evaluate` over some run indices, positionally (for :func:`dwl_cli.app.parallel.run_chunks`)."""
    return evaluate(job, domain, run_indices=run_indices, progress=progress)


def merge_evaluations(parts: Sequence[Sequence[dict]]) -> list[dict]:
    """Per condition, the runs of every part in run order with their statistics: one :func:`evaluate`'s."""
    out = []
    for c, cond in enumerate(parts[0]):
        if any(part[c]["name"] != cond["name"] for part in parts):
            raise ValueError(f"condition {c} is not '{cond['name']}' in every part")
        per_run = [r for part in parts for r in part[c]["per_run"]]
        out.append(with_stats({k: cond[k] for k in ("name", "sources", "weights")} | {"per_run": per_run}))
    return out


def relearn_chunk(job: RelearnJob, domain: Domain, runs: int, update: Update,
                  repeats: Sequence[int], progress: Progress | None = None) -> dict:
    """:func:`relearn` of ``job`` over some of its repeats, positionally (for :func:`dwl_cli.app.parallel.run_chunks`)."""
    return relearn(replace(job, repeats=repeats), domain, runs=runs, update=update, progress=progress)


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


# ---------------------------------------------------------------- a store's Fig. 5 and Fig. 6 work, in chunks
@dataclass(frozen=True)
class StoreWork:
    """One store's evaluation (on runs 0..eval_runs-1) and relearnings (``tasks``: (job, update)), to be split
    into chunks."""

    evaluation: EvaluationJob
    eval_runs: int
    tasks: tuple[tuple[RelearnJob, Update], ...]


WorkItem = tuple[int, int, int]
"""(store, task, index): task -1 is the evaluation (index: a run), task t >= 0 ``tasks[t]`` (index: a repeat)."""


def work_items(works: Sequence[StoreWork]) -> list[WorkItem]:
    """Every evaluation run and relearning repeat of ``works``, per store the cheaper tasks first (so that a
    chunk of near-equal weight splits at most the dearest task)."""
    items = []
    for w, work in enumerate(works):
        items += [(w, -1, i) for i in range(work.eval_runs)]
        order = sorted(range(len(work.tasks)), key=lambda t: _per_step(work, t))
        for t in order:
            items += [(w, t, r) for r in work.tasks[t][0].repeats]
    return items


def work_weights(works: Sequence[StoreWork], items: Sequence[WorkItem], runs: int) -> list[float]:
    """Each item's estimated cost, in episodes x sources predicted per step."""
    out = []
    for w, t, _ in items:
        work = works[w]
        if t < 0:
            hold = work.evaluation.selection.hold
            out.append(float(sum(len(c.sources) if hold == 1 else 1 for c in work.evaluation.conditions)))
        else:
            out.append(float(runs * _per_step(work, t)))
    return out


def _per_step(work: StoreWork, t: int) -> int:
    job, update = work.tasks[t]
    m = sum(1 for o, _ in job.points.values() if len(o))
    return 1 if get_rule(update.rule).per_run and update.selection.hold != 1 else m


def work_chunk(works: Sequence[StoreWork], domain: Domain, runs: int,
               items: Sequence[WorkItem], progress: Progress | None = None
               ) -> tuple[dict[int, list[dict]], dict[tuple[int, int], dict]]:
    """Some of ``works``' items (for :func:`dwl_cli.app.parallel.run_chunks`): the evaluations by store and the
    relearn records by (store, task)."""
    runs_of: dict[int, list[int]] = {}
    reps_of: dict[tuple[int, int], list[int]] = {}
    for w, t, i in items:
        (runs_of.setdefault(w, []) if t < 0 else reps_of.setdefault((w, t), [])).append(i)
    weights = work_weights(works, items, runs)
    evaluating, relearning = stages(progress, [sum(x for x, (_, t, _) in zip(weights, items) if t < 0),
                                               sum(x for x, (_, t, _) in zip(weights, items) if t >= 0)])
    evaluated = dict(zip(runs_of, evaluate_runs([works[w].evaluation for w in runs_of], list(runs_of.values()),
                                                domain, evaluating))) if runs_of else {}
    tasks = []
    for (w, t), reps in reps_of.items():
        job, update = works[w].tasks[t]
        tasks.append((RelearnJob(job.config, job.points, job.seed, reps), update))
    return evaluated, dict(zip(reps_of, relearn_tasks(tasks, domain, runs=runs, progress=relearning)))


def merge_work(works: Sequence[StoreWork], parts: Sequence[tuple[dict, dict]]) -> list[tuple[list[dict], list[dict]]]:
    """Per store, its evaluation and its tasks' relearn records merged from the chunks' ``parts`` (in chunk order)."""
    out = []
    for w, work in enumerate(works):
        evaluation = merge_evaluations([p[0][w] for p in parts if w in p[0]])
        records = [merge_relearn([p[1][(w, t)] for p in parts if (w, t) in p[1]]) for t in range(len(work.tasks))]
        out.append((evaluation, records))
    return out


@dataclass(frozen=True)
class Shortened:
    """``domain`` with its runs cut at ``steps`` steps (its other attributes, such as step credits, its own)."""

    domain: Domain
    steps: int

    def __getattr__(self, name: str):
        if name in ("domain", "steps"):  # not set yet (while unpickling)
            raise AttributeError(name)
        return getattr(self.domain, name)

    def run(self, driver, rngs, max_steps: int | None = None, progress: Progress | None = None) -> list:
        return self.domain.run(driver, rngs, self.steps, progress)


def warm_up(domain: Domain) -> None:
    """Two steps of a toy relearning and evaluation in ``domain``: loads the compiled loops before a worker's work."""
    rng = np.random.default_rng(0)
    if isinstance(domain, RacetrackDomain):
        config = PolicyConfig(bandwidth=0.05)
        short: Domain = RacetrackDomain(domain.track, domain.robot.model_copy(
            update={"time_limit": 2 * domain.robot.dt}))
    else:
        space = domain.observation
        finite = np.isfinite(space.low) & np.isfinite(space.high) & (space.high > space.low)
        config = PolicyConfig(obs_low=tuple(map(float, np.where(finite, space.low, 0.0))),
                              obs_high=tuple(map(float, np.where(finite, space.high, 1.0))), bandwidth=0.05)
        short = Shortened(domain, 2)
    low, high = np.asarray(config.obs_low), np.asarray(config.obs_high)
    q = domain.action.dim
    points = {n: (low + rng.random((8, len(low))) * (high - low), rng.random((8, q))) for n in ("a", "b")}
    job = RelearnJob(config, points, 0, [0])
    relearn_tasks([(job, Update())], short, runs=1)
    evaluate(EvaluationJob(job.config, points, {"a": 0.0, "b": 0.0}, 0, paper_conditions(["a", "b"])), short,
             run_indices=[0])
