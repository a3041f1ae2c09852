"""A benchmark whose answer is known: scenarios of sources of measured reliability (:data:`SCENARIOS`,
``*_sources``), the ground truth each source alone (:func:`ranking`), and each rule's weights scored against it."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from dwl_cli.experiments.evaluation import Condition, EvaluationJob, evaluate_many
from dwl_cli.core.domain import Domain
from dwl_cli.core.models import PolicyConfig, RobotConfig, TeacherProfile
from dwl_cli.core.policy import KernelPolicy
from dwl_cli.core.practice import Points, Update, adapt, check_credits, outcome_of, run_steps, trust_of
from dwl_cli.core.progress import Progress, scaled, stages
from dwl_cli.core.rollout import Batch, execute_batches
from dwl_cli.core.rules import get_rule
from dwl_cli.core.selection import STEP, SourceSelection, parse_hold
from dwl_cli.core.sim import BENCHMARK_RUNS
from dwl_cli.experiments.stats import describe, paired, tost
from dwl_cli.core.teachers import demonstrate_scripted
from dwl_cli.core.track import Track
from dwl_cli.core.types import Episode
from dwl_cli.core.values import BadValue
from dwl_cli.core.weights import normalized_weights

SCENARIOS: tuple[str, ...] = ("paper", "teachers", "corrupted", "regional", "complement")
"""``dwl reproduce --scenario``'s values (and ``all``)."""
TEACHERS: tuple[str, ...] = ("expert", "novice", "sloppy")
"""The teachers scenario's default profiles."""
EQUIVALENCE_MARGIN = 0.005
"""The margin (reward) of the TOST that must pass before two rows are said to do the same."""
CORRUPT_FRACTION = 0.2
CORRUPT_BLOCK = 15
CORRUPT_STREAM = 14
FULL_RUN_TRIES = 50
"""A source's demonstration is the first of this many runs of its teacher that completes the track."""
SLOW = 0.75
"""The regional scenario's clean source drives at this fraction of the good teacher's target speed."""
FLAG_LEFT, FLAG_RIGHT = 1.0, 0.0
"""The observation's border-side flag: the centre ray meets the left / the right border first (0.5: nothing in range)."""


# ---------------------------------------------------------------- scenarios
def full_demonstration(profile: TeacherProfile, track: Track, robot: RobotConfig, seed: int,
                       who: str = "teacher") -> Episode:
    """The first run of ``profile`` on ``seed`` that completes the track (else a :class:`BadValue` about ``who``)."""
    for start in range(0, FULL_RUN_TRIES, 10):
        for demo in demonstrate_scripted(profile, track, robot, seed, range(start, start + 10)):
            if demo.episode.outcome == "success":
                return demo.episode
    raise BadValue(who, f"profile '{profile.name}' completed none of runs 0-{FULL_RUN_TRIES - 1} of seed {seed} on "
                        f"track '{track.name}'; a scenario source needs a full run: expected a teacher that completes it.")


def teachers_sources(profiles: Mapping[str, TeacherProfile], track: Track, robot: RobotConfig, seed: int) -> Points:
    """``{name: (obs (n, 5), act (n, 2))}``: one full demonstration per profile."""
    if len(profiles) < 2:
        raise BadValue("teachers", f"the teachers scenario compares at least 2 teacher profiles, got {len(profiles)}.")
    out = {}
    for name, profile in profiles.items():
        ep = full_demonstration(profile, track, robot, seed, "teachers")
        out[name] = (ep.obs, ep.act)
    return out


def corrupt_turns(act: np.ndarray, rng: np.random.Generator, fraction: float = CORRUPT_FRACTION,
                  block: int = CORRUPT_BLOCK) -> tuple[np.ndarray, np.ndarray]:
    """(act' (n, 2), flipped (n,) bool): omega's sign flipped on blocks of ``block`` steps, each w.p. ``fraction``."""
    n = len(act)
    flipped = np.repeat(rng.random(-(-n // block)) < fraction, block)[:n]
    return flip_turns(act, flipped), flipped


def flip_turns(act: np.ndarray, where: np.ndarray) -> np.ndarray:
    """act (n, 2) with omega's sign flipped where ``where`` (n,) bool."""
    out = np.array(act, dtype=float)
    out[where, 1] = -out[where, 1]
    return out


def corrupted_sources(profile: TeacherProfile, track: Track, robot: RobotConfig, seed: int) -> Points:
    """``{"G": a full demonstration, "X": its corrupted copy}`` (generator [seed, CORRUPT_STREAM])."""
    ep = full_demonstration(profile, track, robot, seed, "good teacher")
    act, _ = corrupt_turns(ep.act, np.random.default_rng([seed, CORRUPT_STREAM]))
    return {"G": (ep.obs, ep.act), "X": (ep.obs.copy(), act)}


def regional_sources(profile: TeacherProfile, track: Track, robot: RobotConfig, seed: int) -> Points:
    """``{"X": omega flipped where the border flag is left, "S": clean at SLOW x the speed}``."""
    ep = full_demonstration(profile, track, robot, seed, "good teacher")
    slow = np.array(ep.act, dtype=float)
    slow[:, 0] *= SLOW
    return {"X": (ep.obs, flip_turns(ep.act, ep.obs[:, 4] == FLAG_LEFT)), "S": (ep.obs.copy(), slow)}


def complement_sources(profile: TeacherProfile, track: Track, robot: RobotConfig, seed: int) -> Points:
    """``{"A": omega flipped where the border flag is right, "B": flipped elsewhere}``."""
    ep = full_demonstration(profile, track, robot, seed, "good teacher")
    right = ep.obs[:, 4] == FLAG_RIGHT
    return {"A": (ep.obs, flip_turns(ep.act, right)), "B": (ep.obs.copy(), flip_turns(ep.act, ~right))}


# ---------------------------------------------------------------- ground truth and scores
def ranking(single: Mapping[str, Mapping[str, float]]) -> list[str]:
    """Source names best first: by success rate, then mean reward."""
    return sorted(single, key=lambda n: (-single[n]["success_rate"], -single[n]["reward"]))


def rank_correlation(weights: Sequence[float], order: Sequence[int]) -> float:
    """Spearman's rho of ``weights`` (m,) with the places ``order`` (0 best); for two sources, the sign; 0 if undefined."""
    w, quality = np.asarray(weights, dtype=float), -np.asarray(order, dtype=float)
    if len(w) == 2:
        return float(np.sign((w[0] - w[1]) * (quality[0] - quality[1])))
    if np.isnan(w).any() or np.ptp(w) == 0 or np.ptp(quality) == 0:
        return 0.0
    rho = np.corrcoef(np.column_stack((average_ranks(w), average_ranks(quality))), rowvar=False)[1, 0]
    return float(rho) if np.isfinite(rho) else 0.0  # scipy.stats.spearmanr's statistic, the same operations


def average_ranks(x: np.ndarray) -> np.ndarray:
    """Ranks 1..n of x (n,), ties given their mean rank (``scipy.stats.rankdata``): (n,) float64."""
    order = np.argsort(x, kind="stable")
    ranks = np.empty(len(x))
    xs = x[order]
    start = 0
    for end in range(1, len(x) + 1):
        if end == len(x) or xs[end] != xs[start]:
            ranks[order[start:end]] = 0.5 * (start + end + 1)
            start = end
    return ranks


def score_rule(names: Sequence[str], weights: Sequence[float], single: Mapping[str, Mapping[str, float]],
               learned: Mapping[str, float], equal: Mapping[str, float], learned_step: Mapping[str, float] | None = None,
               equal_step: Mapping[str, float] | None = None) -> dict:
    """One seed's scores of a rule's final ``weights`` (m,) over ``names`` against ``single`` (each source
    alone), ``learned`` / ``equal`` (in the rule's selection) and ``*_step`` (per step)."""
    best_first = ranking(single)
    order = [best_first.index(n) for n in names]
    w = np.asarray(weights, dtype=float)
    best = single[best_first[0]]["reward"]
    out = {"weights": dict(zip(names, map(float, w))), "rho": rank_correlation(w, order),
           "worst_lowest": _alone_at(w, names.index(best_first[-1]), np.min),
           "best_highest": _alone_at(w, names.index(best_first[0]), np.max),
           "learned": dict(learned), "equal": dict(equal),
           "d_reward": learned["reward"] - equal["reward"], "d_success": learned["success_rate"] - equal["success_rate"],
           "gap": (best - learned["reward"]) / best if best > 0 else 0.0}
    if learned_step is not None and equal_step is not None:
        out.update(learned_step=dict(learned_step), equal_step=dict(equal_step),
                   d_reward_step=learned_step["reward"] - equal_step["reward"],
                   gap_step=(best - learned_step["reward"]) / best if best > 0 else 0.0)
    return out


def _alone_at(w: np.ndarray, i: int, extreme) -> bool:
    """Whether w[i] is the ``extreme`` (np.min or np.max) of w and no other weight ties it."""
    return bool(w[i] == extreme(w) and np.sum(w == w[i]) == 1)


def rule_statistics(per_seed: Sequence[dict], m: int) -> dict:
    """A rule's :func:`score_rule` dicts over seeds (m sources): learned - equal paired over seeds, rho and gap described."""
    n = len(per_seed)
    get = lambda k: [float(s[k]) for s in per_seed]  # noqa: E731
    out = {"n_seeds": n, "sources": m, "rho": describe(get("rho"), -1.0, 1.0),
           "worst_lowest": sum(s["worst_lowest"] for s in per_seed), "best_highest": sum(s["best_highest"] for s in per_seed),
           "chance_lowest": 1.0 / m, "chance_rho": 0.0,
           "d_reward": paired(get("d_reward"), [0.0] * n, 1.0).as_dict(),
           "d_success": paired(get("d_success"), [0.0] * n, 1.0).as_dict(),
           "gap": describe(get("gap"))}
    if all("d_reward_step" in s for s in per_seed):
        out["d_reward_step"] = paired(get("d_reward_step"), [0.0] * n, 1.0).as_dict()
        out["gap_step"] = describe(get("gap_step"))
        # the learned weights in the rule's own selection against the paper's policy with equal weights
        learned = [s["learned"]["reward"] for s in per_seed]
        out["d_reward_vs_step_equal"] = paired(learned, [s["equal_step"]["reward"] for s in per_seed], 1.0).as_dict()
        out["d_success_vs_step_equal"] = paired([s["learned"]["success_rate"] for s in per_seed],
                                                [s["equal_step"]["success_rate"] for s in per_seed], 1.0).as_dict()
    if all("learned_greedy" in s and "equal_step" in s for s in per_seed):
        equal = [s["equal_step"]["reward"] for s in per_seed]
        for key, name in (("learned", "sampled"), ("learned_greedy", "greedy")):
            mine = [s[key]["reward"] for s in per_seed]
            out[f"deployed_{name}"] = {
                "reward": describe(mine, 0.0, 1.0),
                "success": describe([s[key]["success_rate"] for s in per_seed], 0.0, 1.0),
                "vs_step_equal": paired(mine, equal, 1.0).as_dict(),
                "tost_p": tost(mine, equal, EQUIVALENCE_MARGIN)}
        out["d_reward_greedy_vs_step_equal"] = out["deployed_greedy"]["vs_step_equal"]
        out["equal_step"] = {"reward": describe(equal, 0.0, 1.0),
                             "success": describe([s["equal_step"]["success_rate"] for s in per_seed], 0.0, 1.0)}
    out["rho_values"] = {f"{v:+.2f}": int(k) for v, k in zip(*np.unique(get("rho"), return_counts=True))}
    return out


# ---------------------------------------------------------------- the benchmark
@dataclass(frozen=True)
class ScenarioJob:
    """One seed of a scenario: the policy config, the sources' points and the seed."""

    config: PolicyConfig
    points: Points
    seed: int


@dataclass(frozen=True)
class Scoring:
    """Where weights are tested: the ``domain``, and each job's evaluation runs 0..eval_runs-1."""

    domain: Domain
    eval_runs: int


@dataclass(frozen=True)
class Learned:
    """Per job k and entry b: ``log_weights[k][b]`` (m,) as executed, ``weights[k][b]`` (m,) summing to 1, trusts."""

    log_weights: Sequence[Sequence[np.ndarray]]
    weights: Sequence[Sequence[Sequence[float]]]
    trusts: Sequence[Sequence[object]] | None = None


def practise_rules(jobs: Sequence[ScenarioJob], updates: Sequence[Update], domain: Domain,
                   runs: int, progress: Progress | None = None) -> list[list[dict]]:
    """Per job, per update: ``runs`` practice runs in ``domain`` from equal weights (no new data), run j of all
    in one batch."""
    for u in updates:
        check_credits(u, domain)
    policies = [KernelPolicy(job.config, job.points) for job in jobs]
    state = [[np.zeros(len(job.points)) for _ in updates] for job in jobs]
    history: list[list[list]] = [[[] for _ in updates] for _ in jobs]
    steps: list[list[list]] = [[[] for _ in updates] for _ in jobs]
    trust = [[trust_of(u, tuple(job.points), []) for u in updates] for job in jobs]
    for j in range(runs):
        batches = [Batch(policies[a], state[a][b], job.seed, [j], BENCHMARK_RUNS, u.selection,
                         lean=get_rule(u.rule).per_run, trust=trust[a][b])
                   for a, job in enumerate(jobs) for b, u in enumerate(updates)]
        done = execute_batches(batches, domain, scaled(progress, j, 1, runs))
        for k, ex in enumerate(done):
            a, b = divmod(k, len(updates))
            names = tuple(jobs[a].points)
            state[a][b] = adapt(names, state[a][b], ex[0], history[a][b], updates[b], domain)
            history[a][b].append(outcome_of(ex[0], names, updates[b].selection, domain))
            if trust[a][b] is not None:
                steps[a][b].append(run_steps(ex[0], jobs[a].config, domain))
                trust[a][b] = trust_of(updates[b], names, steps[a][b])
    return [[{"log_weights": state[a][b].tolist(), "final_weights": normalized_weights(state[a][b]).tolist(),
              "rewards": [o.reward for o in history[a][b]], "successes": [o.success for o in history[a][b]],
              "drivers": [o.driver for o in history[a][b]], "trust": trust[a][b]}
             for b in range(len(updates))] for a in range(len(jobs))]


def condition_means(result: dict) -> dict[str, float]:
    """An evaluated condition's success rate and mean reward."""
    return {"success_rate": float(result["success_rate"]),
            "reward": float(np.mean([r["reward"] for r in result["per_run"]]))}


Known = Mapping[str, Mapping]
"""A job's ground truth measured already on its evaluation runs: ``single`` (each source alone per step, by
name, or None) and ``equal`` (by hold: equal weights), as :func:`evaluate_weights` would measure them."""


def known_truth(evaluation: dict, names: Sequence[str], seed: int, eval_runs: int) -> Known | None:
    """What a Fig. 5 record measured of the ground truth of ``names`` on runs 0..eval_runs-1 (:data:`Known`), else None."""
    conds = evaluation.get("conditions", [])
    if evaluation.get("seed") != seed or evaluation.get("runs") != eval_runs or not conds or any(
            [r["run"] for r in c["per_run"]] != list(range(eval_runs)) for c in conds):
        return None
    hold = parse_hold(evaluation.get("select", "step"))
    by = {(tuple(c["sources"]), c["weights"]): c for c in conds}
    singles = [by.get(((n,), "equal")) for n in names]
    equal = by.get((tuple(names), "equal"))
    known = {"single": {n: condition_means(c) for n, c in zip(names, singles)} if hold == 1 and all(singles) else None,
             "equal": {hold: condition_means(equal)} if equal else {}}
    return known if known["single"] or known["equal"] else None


def evaluate_weights(jobs: Sequence[ScenarioJob], learned: Sequence[Sequence[np.ndarray]], selections: Sequence[SourceSelection],
                     scoring: Scoring, known: Sequence[Known | None] | None = None, progress: Progress | None = None,
                     trusts: Sequence[Sequence[object]] | None = None) -> tuple[list[dict], list[list[dict]]]:
    """(ground truth per job, means per job and entry) in one batch: each source alone and equal weights per
    holding (less ``known[k]``), and log-weights ``learned[k][b]`` (m,) deployed in ``selections[b]``."""
    holds = sorted({s.hold for s in selections} | {1})
    ev_jobs: list[EvaluationJob] = []
    keys: list[tuple] = []
    for k, job in enumerate(jobs):
        names = tuple(job.points)
        zero = {n: 0.0 for n in names}
        have = known[k] if known is not None else None
        if have is None or have.get("single") is None:
            ev_jobs.append(EvaluationJob(job.config, job.points, zero, job.seed,
                                         [Condition(n, (n,), "equal") for n in names]))
            keys.append((k, "single", None))
        for h in holds:
            if have is None or h not in have.get("equal", {}):
                ev_jobs.append(EvaluationJob(job.config, job.points, zero, job.seed,
                                             [Condition("equal", names, "equal")], SourceSelection(h)))
                keys.append((k, "equal", h))
    for k, (job, rows) in enumerate(zip(jobs, learned)):
        names = tuple(job.points)
        for b, (lw, sel) in enumerate(zip(rows, selections)):
            ev_jobs.append(EvaluationJob(job.config, job.points, dict(zip(names, map(float, lw))), job.seed,
                                         [Condition("learned", names, "learned")], sel.deployed(sel.greedy),
                                         trust=None if trusts is None else trusts[k][b]))
            keys.append((k, "learned", b))
    res = dict(zip(keys, evaluate_many(ev_jobs, scoring.domain, run_indices=range(scoring.eval_runs),
                                        progress=progress)))
    per_job, learned_out = [], []
    for k, job in enumerate(jobs):
        have = (known[k] if known is not None else None) or {}
        single = ({n: dict(have["single"][n]) for n in job.points} if (k, "single", None) not in res
                  else {c["name"]: condition_means(c) for c in res[(k, "single", None)]})
        equal = {h: dict(have["equal"][h]) if (k, "equal", h) not in res else condition_means(res[(k, "equal", h)][0])
                 for h in holds}
        per_job.append({"single": single, "equal": equal})
        learned_out.append([condition_means(res[(k, "learned", b)][0]) for b in range(len(learned[k]))])
    return per_job, learned_out


@dataclass(frozen=True)
class Entry:
    """What :func:`score_weights` scores: ``name``, deployed ``selection``, table ``meta``, ``group`` (rules or methods)."""

    name: str
    selection: SourceSelection
    meta: dict = field(default_factory=dict)
    group: str = "rules"


def rule_entry(u: Update) -> Entry:
    return Entry(u.rule, u.selection, {"select": u.selection.label, "gamma": u.selection.gamma, "eta": u.eta})


def benchmark(jobs: Sequence[ScenarioJob], updates: Sequence[Update], domain: Domain, *,
              practice_runs: int = 23, eval_runs: int = 10, progress: Progress | None = None) -> list[dict]:
    """Per job (seed): the ground truth and each rule's practised weights' scores (:func:`score_weights`) in ``domain``."""
    m = max((len(job.points) for job in jobs), default=1)
    practising, scoring = stages(progress, [practice_runs * len(updates),
                                            eval_runs * (m + 2 + 2 * len(updates))])  # executions per job
    practised = practise_rules(jobs, updates, domain, practice_runs, practising)
    out = score_weights(jobs, updates, practised_weights(practised), Scoring(domain, eval_runs), progress=scoring)
    return with_practice(out, updates, practised)


def practised_weights(practised: Sequence[Sequence[dict]]) -> Learned:
    return Learned([[np.asarray(p["log_weights"]) for p in row] for row in practised],
                   [[p["final_weights"] for p in row] for row in practised],
                   [[p.get("trust") for p in row] for row in practised])


def with_practice(out: list[dict], updates: Sequence[Update], practised: Sequence[Sequence[dict]]) -> list[dict]:
    for seed, prac in zip(out, practised):
        for u, p in zip(updates, prac):
            seed["rules"][u.rule].update(practice_rewards=p["rewards"], practice_successes=p["successes"],
                                         practice_drivers=p["drivers"])
    return out


def score_weights(jobs: Sequence[ScenarioJob], entries: Sequence[Entry | Update], learned: Learned, scoring: Scoring,
                  known: Sequence[Known | None] | None = None, progress: Progress | None = None) -> list[dict]:
    """Per job (seed): its ground truth and, per entry (an :class:`Entry` or a rule), :func:`score_rule` of
    its ``learned`` weights in its selection, sampled and greedy, and per step where it holds a source."""
    entries = [e if isinstance(e, Entry) else rule_entry(e) for e in entries]
    n = len(entries)
    selections = [e.selection for e in entries]
    step_eval = [b for b, s in enumerate(selections) if s.hold != 1]
    deploy = ([(b, s.deployed()) for b, s in enumerate(selections)] + [(b, s.deployed(True)) for b, s in enumerate(selections)]
              + [(b, STEP) for b in step_eval])
    all_learned = [[lw[b] for b, _ in deploy] for lw in learned.log_weights]
    trusts = learned.trusts
    all_trusts = None if trusts is None else [[tr[b] for b, _ in deploy] for tr in trusts]
    truth, learned_eval = evaluate_weights(jobs, all_learned, [d for _, d in deploy], scoring, known, progress, all_trusts)
    out = []
    for job, gt, w, ev in zip(jobs, truth, learned.weights, learned_eval):
        names = list(job.points)
        groups: dict[str, dict] = {"rules": {}}
        step_of = dict(zip(step_eval, ev[2 * n:]))
        for b, (e, wb) in enumerate(zip(entries, w)):
            own, greedy = ev[b], ev[n + b]
            step = step_of.get(b, own)
            scores = score_rule(names, wb, gt["single"], own, gt["equal"][e.selection.hold], step, gt["equal"][1])
            scores.update(learned_greedy=dict(greedy), d_reward_greedy_vs_step_equal=greedy["reward"] - gt["equal"][1]["reward"])
            groups.setdefault(e.group, {})[e.name] = {**dict(e.meta), **scores}
        out.append({"seed": job.seed, "sources": names, "bandwidth": job.config.bandwidth, "eval_runs": scoring.eval_runs,
                    "points": {n: int(len(o)) for n, (o, _) in job.points.items()},
                    "ground_truth": {"single": gt["single"], "ranking": ranking(gt["single"]),
                                     "equal": {SourceSelection(h).label: v for h, v in gt["equal"].items()}},
                    **groups})
    return out
