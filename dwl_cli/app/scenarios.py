"""`dwl reproduce --scenario`: the rules (and weighting methods) compared on the benchmark whose answer is known.

In ``paper`` each rule relearns the weights from the reproduction's store; in the others it practises from
equal weights on sources built per seed.  Per-seed results do not depend on which seeds ran together."""

from __future__ import annotations

from dataclasses import dataclass, field
from time import perf_counter
from typing import Any, Mapping, Sequence

import numpy as np

from dwl_cli.app.common import Progress, check_update, store_trusted
from dwl_cli.app.demonstrate import choose_policy
from dwl_cli.experiments import benchmark as bench
from dwl_cli.experiments import comparison
from dwl_cli.core.bandwidth import CVData, standardized_policy
from dwl_cli.core.domain import Domain
from dwl_cli.experiments.evaluation import RelearnJob, relearn_tasks
from dwl_cli.core.models import PolicyConfig, RobotConfig, TeacherProfile
from dwl_cli.core.practice import Update
from dwl_cli.core.progress import stages
from dwl_cli.core.rules import RULES
from dwl_cli.experiments.stats import describe, paired, ranking_chance_level
from dwl_cli.experiments.weighing import METHODS, Method, SourceData
from dwl_cli.errors import InputError
from dwl_cli.files.loaders import load_profile

CHOICES: tuple[str, ...] = (*bench.SCENARIOS, "all")
"""``--scenario``'s values."""


def check_scenarios(text: str) -> tuple[str, ...]:
    """``--scenario``: names from :data:`CHOICES`, comma-separated -> the scenarios, in their order."""
    asked = [t.strip() for t in str(text).split(",") if t.strip()]
    bad = [t for t in asked if t not in CHOICES]
    if bad or not asked:
        raise InputError(f"--scenario: expected one of {', '.join(CHOICES)} (or several, comma-separated), "
                         f"got '{bad[0] if bad else text}'.")
    return bench.SCENARIOS if "all" in asked else tuple(s for s in bench.SCENARIOS if s in asked)


def check_rules(names: Sequence[str]) -> tuple[Update, ...]:
    """``--rules``: the rules compared, each with its own eta and selection; refuses an unknown or repeated one."""
    if not names:
        raise InputError(f"--rules: expected one or more of {', '.join(RULES)}, got none.")
    if len(set(names)) != len(names):
        raise InputError(f"--rules: a rule is named twice in '{','.join(names)}'; name each once.")
    out = []
    for n in names:
        if n not in RULES:
            raise InputError(f"--rules: expected rules among {', '.join(RULES)}, got '{n}'.")
        out.append(check_update(n))
    return tuple(out)


def check_methods(names: Sequence[str]) -> tuple[Method, ...]:
    """``--methods``: the weighting methods; refuses an unknown or repeated one."""
    if len(set(names)) != len(names):
        raise InputError(f"--methods: a method is named twice in '{','.join(names)}'; name each once.")
    bad = [n for n in names if n not in METHODS]
    if bad:
        raise InputError(f"--methods: expected methods among {', '.join(METHODS)} (or all), got '{bad[0]}'.")
    return tuple(METHODS[n] for n in names)


def check_teachers(names: Sequence[str]) -> dict:
    """``--teachers``: at least two distinct profiles (names in teachers/ or paths), loaded."""
    if len(names) < 2:
        raise InputError(f"--teachers: the teachers scenario compares at least 2 teacher profiles as separate "
                         f"sources, got {len(names)} ({','.join(names) or 'none'}). Give two or more, e.g. "
                         f"--teachers {','.join(bench.TEACHERS)}.")
    sources = [source_name(n) for n in names]
    if len(set(sources)) != len(sources):
        twice = next(s for s in sources if sources.count(s) > 1)
        raise InputError(f"--teachers: two profiles in '{','.join(names)}' would both be source '{twice}'; "
                         "each source is one teacher (rename a profile file).")
    return {n: load_profile(n) for n in names}


def source_name(profile: str) -> str:
    """A teacher profile's source name: its file stem for a path (``teachers/my.toml`` -> ``my``)."""
    stem = profile.replace("\\", "/").rsplit("/", 1)[-1]
    return stem.rsplit(".", 1)[0] if stem.endswith(".toml") else stem


def _config(robot: RobotConfig, bandwidth: float | None, points: dict) -> PolicyConfig:
    """The scenario's policy: h given, or (None) cross-validated on ``points``' demonstrations (one run each)."""
    return choose_policy(robot, bandwidth, {n: CVData(*p) for n, p in points.items()})


@dataclass(frozen=True)
class ScenarioSources:
    """What a scenario's sources are made from: the ``teachers`` profiles, the ``good_teacher``, the ``bandwidth``
    (h, or None: cross-validated; :func:`dwl_cli.app.common.parse_bandwidth` of ``--bandwidth``), or an ``env``."""

    teachers: Mapping[str, TeacherProfile]
    good_teacher: str
    bandwidth: float | None = None
    env: Any = None
    """An env's :class:`~dwl_cli.envs.benchmarks.EnvBenchmark`: its scenarios' sources instead of the racetrack's."""


@dataclass(frozen=True)
class Compared:
    """What a scenario compares: the update rules and the weighting methods (``force``: past max_sources)."""

    updates: Sequence[Update]
    methods: Sequence[Method] = ()
    force: bool = False


@dataclass(frozen=True)
class PaperSeed:
    """One seed's store for :func:`paper_rules`: config, points, seed, the relearn records made already by
    rule, its Fig. 5 ``evaluation`` record and its sources' ``data``."""

    config: PolicyConfig
    points: dict
    seed: int
    relearned: Mapping[str, dict] = field(default_factory=dict)
    evaluation: dict | None = None
    data: Mapping[str, SourceData] | None = None


def scenario_jobs(scenario: str, seeds: Sequence[int], domain: Domain, sources: ScenarioSources,
                  progress: Progress | None = None) -> list[bench.ScenarioJob]:
    """Per seed, the sources of ``scenario`` (not paper) in ``domain`` and their policy config."""
    if sources.env is not None:
        return env_jobs(scenario, seeds, domain, sources, progress)
    track, robot = domain.track, domain.robot
    jobs = []
    for k, seed in enumerate(seeds):
        if scenario == "teachers":
            pts = bench.teachers_sources({source_name(n): v for n, v in sources.teachers.items()}, track, robot, seed)
            cv_points = pts
        else:
            make = {"corrupted": bench.corrupted_sources, "regional": bench.regional_sources,
                    "complement": bench.complement_sources}[scenario]
            profile = load_profile(sources.good_teacher)
            pts = make(profile, track, robot, seed)
            # every source is the good teacher's demonstration with other actions: h is chosen on that demonstration
            clean = bench.full_demonstration(profile, track, robot, seed, "good teacher")
            cv_points = {"clean": (clean.obs, clean.act)}
        jobs.append(bench.ScenarioJob(_config(robot, sources.bandwidth, cv_points), pts, seed))
        if progress is not None:
            progress(k + 1, len(seeds))
    return jobs


def env_jobs(scenario: str, seeds: Sequence[int], domain: Domain, sources: ScenarioSources,
             progress: Progress | None = None) -> list[bench.ScenarioJob]:
    """Per seed, the env scenario's sources (:func:`dwl_cli.envs.benchmarks.scenario_points`) and a standardized
    policy: h ``sources.bandwidth`` or cross-validated on every source's points (teachers) or the expert's."""
    from dwl_cli.envs.benchmarks import expert_points, scenario_points  # lazy: start-up time (gymnasium)

    jobs = []
    for k, seed in enumerate(seeds):
        pts = scenario_points(scenario, sources.env, domain, seed)
        cv = pts if scenario == "teachers" else {"clean": expert_points(sources.env, domain, seed)}
        config = standardized_policy({n: CVData(o, a) for n, (o, a) in cv.items()}, domain.act_scale, sources.bandwidth)
        jobs.append(bench.ScenarioJob(config, pts, seed))
        if progress is not None:
            progress(k + 1, len(seeds))
    return jobs


def run_scenario(scenario: str, seeds: Sequence[int], compared: Compared, sources: ScenarioSources,
                 scoring: bench.Scoring, practice_runs: int, progress: Progress | None = None) -> list[dict]:
    """Per seed, ``scenario``'s ground truth and each rule's (and method's) scores and cost."""
    updates = compared.updates
    building, running = stages(progress, [1, 4])
    jobs = scenario_jobs(scenario, seeds, scoring.domain, sources, progress=building)
    if not compared.methods:
        return bench.benchmark(jobs, updates, scoring.domain, practice_runs=practice_runs, eval_runs=scoring.eval_runs,
                               progress=running)
    start = perf_counter()
    practised = bench.practise_rules(jobs, updates, scoring.domain, practice_runs, running)
    seconds = (perf_counter() - start) / (len(jobs) * len(updates))
    data = [{n: SourceData(o, a, "teacher") for n, (o, a) in job.points.items()} for job in jobs]
    trusted = [scenario_trusted(scenario, list(job.points), sources.good_teacher if sources.env is None else "expert")
               for job in jobs]
    weighing = comparison.Weighing(compared.methods, data, trusted, compared.force)
    out = comparison.score_with_methods(jobs, [bench.rule_entry(u) for u in updates], bench.practised_weights(practised),
                                        weighing, scoring)
    return _with_rule_cost(bench.with_practice(out, updates, practised), updates, practice_runs, "practice runs", seconds)


def scenario_trusted(scenario: str, names: Sequence[str], good_teacher: str) -> str | None:
    """The trusted source a method such as ``dwbc`` is given: G in corrupted, the good teacher if a teacher."""
    if scenario == "corrupted":
        return "G"
    if scenario in ("regional", "complement"):
        return None  # no source is clean everywhere
    name = source_name(good_teacher)
    return name if name in names else None


def _with_rule_cost(per_seed: list[dict], updates: Sequence[Update], runs: int, what: str,
                    seconds: float | None) -> list[dict]:
    """Each rule's cost beside the methods': no evaluation runs, ``runs`` executions while it learns (``what``)."""
    for seed in per_seed:
        for u in updates:
            seed["rules"][u.rule]["cost"] = {"evaluation_runs": 0, "practice_runs": runs, "runs_are": what,
                                             "seconds": seconds}
    return per_seed


def paper_rules(stores: Sequence[PaperSeed], compared: Compared, scoring: bench.Scoring, runs: int, repeats: int,
                progress: Progress | None = None) -> list[dict]:
    """Per store: each rule's relearning (runs x repeats, unless every store has it), its mean weights scored
    against the ground truth (taken from Fig. 5's runs where they are its own), and its ranking agreement."""
    eval_runs, updates = scoring.eval_runs, compared.updates
    withdata = [(st.config, {n: v for n, v in st.points.items() if len(v[0])}, st.seed) for st in stores]
    jobs = [RelearnJob(cfg, pts, seed, range(repeats)) for cfg, pts, seed in withdata]
    records = {u.rule: [st.relearned[u.rule] for st in stores] if all(u.rule in st.relearned for st in stores) else None
               for u in updates}
    todo = [u for u in updates if records[u.rule] is None]
    m = max((len(pts) for _, pts, _ in withdata), default=1)
    relearning, scoring_bar = stages(progress, [runs * repeats * len(todo), eval_runs * (m + 2 + 2 * len(updates))])
    done = relearn_tasks([(job, u) for u in todo for job in jobs], scoring.domain, runs=runs,
                         progress=relearning) if todo else []
    for b, u in enumerate(todo):
        records[u.rule] = done[b * len(jobs) : (b + 1) * len(jobs)]
    sjobs = [bench.ScenarioJob(cfg, pts, seed) for cfg, pts, seed in withdata]
    known = [None if st.evaluation is None else bench.known_truth(st.evaluation, list(pts), seed, eval_runs)
             for st, (_, pts, seed) in zip(stores, withdata)]
    means = [[records[u.rule][k]["mean"] for u in updates] for k in range(len(sjobs))]
    learned = bench.Learned([[np.log(np.maximum(w, 1e-300)) for w in row] for row in means], means)
    if compared.methods:
        mine = [{n: st.data[n] for n in pts} for st, (_, pts, _) in zip(stores, withdata)]
        trusted = [store_trusted({n: d[n].kind for n in d}) for d in mine]
        weighing = comparison.Weighing(compared.methods, mine, trusted, compared.force)
        out = comparison.score_with_methods(sjobs, [bench.rule_entry(u) for u in updates], learned, weighing, scoring,
                                            known=known)
        _with_rule_cost(out, updates, runs * repeats, "relearning runs", None)
    else:
        out = bench.score_weights(sjobs, updates, learned, scoring, known, progress=scoring_bar)
    for k, seed in enumerate(out):
        for u in updates:
            rec = records[u.rule][k]
            m = len(rec["sources"])
            seed["rules"][u.rule].update(ranking=rec["ranking"], ranking_agreement=rec["ranking_agreement"],
                                         chance=ranking_chance_level(m, rec["n_repeats"]) if m > 1 else 1.0,
                                         relearn_std=rec["std"])
    return out


def rule_statistics(per_seed: Sequence[dict], rules: Sequence[str], group: str = "rules") -> dict[str, dict]:
    """Per rule (or method, ``group`` "methods"): :func:`dwl_cli.experiments.benchmark.rule_statistics` over
    one scenario's seeds, with the ranking agreement and mean cost where recorded."""
    out = {}
    for rule in rules:
        present = [s[group][rule] for s in per_seed if rule in s.get(group, {})]
        rows = [r for r in present if "skipped" not in r]
        if not rows:
            if present:
                out[rule] = {"skipped": present[0]["skipped"], "n_seeds": len(present)}
            continue
        m = min(len(s["sources"]) for s in per_seed)
        st = bench.rule_statistics(rows, m)
        if all("ranking_agreement" in r for r in rows):
            st["ranking_agreement"] = describe([r["ranking_agreement"] for r in rows], 0.0, 1.0)
            st["chance"] = float(np.mean([r["chance"] for r in rows]))
            st["agreement_minus_chance"] = paired([r["ranking_agreement"] for r in rows],
                                                  [r["chance"] for r in rows], 1.0).as_dict()
        st["select"] = rows[0]["select"]
        st["eta"] = rows[0].get("eta")
        st["gamma"] = rows[0].get("gamma")
        if all("cost" in r for r in rows):
            st["cost"] = _mean_cost([r["cost"] for r in rows])
        for key in ("oracle", "family", "needs"):
            if key in rows[0]:
                st[key] = rows[0][key]
        out[rule] = st
    return out


def _mean_cost(costs: Sequence[dict]) -> dict:
    secs = [c["seconds"] for c in costs if c.get("seconds") is not None]
    return {"evaluation_runs": float(np.mean([c["evaluation_runs"] for c in costs])),
            "practice_runs": float(np.mean([c["practice_runs"] for c in costs])), "runs_are": costs[0]["runs_are"],
            "seconds": float(np.mean(secs)) if len(secs) == len(costs) else None}


def ground_truth_table(per_seed: Sequence[dict]) -> dict[str, dict]:
    """Per source: mean success rate and reward over seeds, and in how many seeds it was best / worst."""
    names = list(dict.fromkeys(n for s in per_seed for n in s["sources"]))
    out = {}
    for n in names:
        rows = [s for s in per_seed if n in s["ground_truth"]["single"]]
        succ = [s["ground_truth"]["single"][n]["success_rate"] for s in rows]
        runs = [s.get("eval_runs") for s in rows]
        out[n] = {"seeds": len(rows),
                  "success_rate": float(np.mean(succ)),
                  "reward": float(np.mean([s["ground_truth"]["single"][n]["reward"] for s in rows])),
                  "reward_ci": describe([s["ground_truth"]["single"][n]["reward"] for s in rows], 0.0, 1.0),
                  "runs": int(sum(runs)) if None not in runs else None,
                  "successes": int(round(sum(x * r for x, r in zip(succ, runs)))) if None not in runs else None,
                  "best_in": sum(s["ground_truth"]["ranking"][0] == n for s in rows),
                  "worst_in": sum(s["ground_truth"]["ranking"][-1] == n for s in rows)}
    for label in dict.fromkeys(k for s in per_seed for k in s["ground_truth"]["equal"]):
        rows = [s["ground_truth"]["equal"][label] for s in per_seed if label in s["ground_truth"]["equal"]]
        out[f"equal ({label})"] = {"seeds": len(rows), "success_rate": float(np.mean([r["success_rate"] for r in rows])),
                                   "reward": float(np.mean([r["reward"] for r in rows])), "best_in": None, "worst_in": None}
    return out
