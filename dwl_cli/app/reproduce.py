"""`dwl reproduce`: the paper's Section V end to end, on the embedded defaults, with a report.

Per seed: one demonstration by the default profile, 23 practice runs with the
scripted advisor, Fig. 5's five conditions x 20 test runs, relearning x 50
executions (10 repeats); the four figures; and, for each claim of the paper,
its test over the seed's shared test runs (:mod:`dwl_cli.experiments.claims`).  With
several seeds, the report adds the same tests paired over seeds, with 95%
confidence intervals (summary.json's ``statistics``).
"""

from __future__ import annotations

import json
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from dwl_cli import cancel, store
from dwl_cli.app import parallel
from dwl_cli.app.common import Phases, check_count, check_update, parallel_options, same_domain, shard_items, source_data
from dwl_cli.app.common import parse_bandwidth
from dwl_cli.app.demonstrate import demonstrate
from dwl_cli.app.evaluate import paper_job, save_paper_evaluation
from dwl_cli.app.plot import check_error_bars, plot
from dwl_cli.app.practice import practice
from dwl_cli.app.relearn import save_relearn
from dwl_cli.app.report import FIGURE_FILES, _json, report, summarize
from dwl_cli.app.scenarios import (
    check_methods,
    check_rules,
    check_scenarios,
    check_teachers,
    paper_rules,
    run_scenario,
)
from dwl_cli.experiments.claims import claims
from dwl_cli.experiments.benchmark import TEACHERS
from dwl_cli.experiments.evaluation import RelearnJob, StoreWork, merge_work, warm_up, work_chunk, work_items, work_weights
from dwl_cli.core.models import RobotConfig, to_json
from dwl_cli.core.practice import Update
from dwl_cli.core.rules import RECOMMENDED, RULES
from dwl_cli.core.track import Track
from dwl_cli.errors import InputError, WorkError
from dwl_cli.files import shards
from dwl_cli.files.fs import publish
from dwl_cli.files.loaders import load_profile, load_track

DEMO_RETRIES = 10  # a teacher redoes a demonstration that went off the track
_NO_SHARD = shards.NONE  # a seed's own evaluation and relearning are never sharded


@dataclass(frozen=True)
class Settings:
    """What one reproduction runs (the paper's numbers by default)."""

    profile: str = "novice"
    track: str = "paper"
    practice_runs: int = 23
    eval_runs: int = 20
    relearn_runs: int = 50
    relearn_repeats: int = 10
    rule: str = "paper"
    bandwidth: str | float = "auto"  # h of each seed's new store: "auto" (cross-validation) or a number
    error_bars: str = "std"  # of the figures: std, ci or var (dwl_cli.experiments.stats.ERROR_BARS)
    scenario: str = "paper"  # paper, teachers, corrupted, all (or several, comma-separated)
    rules: tuple[str, ...] | None = None  # the rules compared in every scenario (None: default_rules)
    teachers: tuple[str, ...] = TEACHERS  # the teachers scenario's profiles, one source each
    good_teacher: str = "expert"  # the corrupted scenario's good source G
    scenario_eval_runs: int = 50  # evaluation runs per condition in the scenarios but paper
    select: str | None = None  # the reproduction's source selection (None: the rule's own)
    gamma: float | None = None
    methods: tuple[str, ...] = ()  # the weighting methods compared beside the rules (dwl_cli.experiments.weighing)
    force_methods: bool = False  # let a method past its most sources (shapley beyond 4): --force-methods

    def __post_init__(self) -> None:
        if self.rules is None:
            object.__setattr__(self, "rules", default_rules(self.scenario, self.rule))
        else:
            object.__setattr__(self, "rules", tuple(self.rules))
        object.__setattr__(self, "methods", tuple(self.methods))

    @property
    def scenarios(self) -> tuple[str, ...]:
        return check_scenarios(self.scenario)

    @property
    def update(self) -> Update:
        """The reproduction's own update (``--update``, ``--select``, ``--gamma``)."""
        return check_update(self.rule, None, "mean", self.select, self.gamma)

    def check(self) -> None:
        """Refuse bad settings before anything is written (an InputError naming the option)."""
        parse_bandwidth(self.bandwidth)
        check_error_bars(self.error_bars)
        load_track(self.track)
        load_profile(self.profile)
        scenarios = self.scenarios
        self.update  # noqa: B018 (checks --update, --select, --gamma)
        check_rules(self.rules)
        methods = check_methods(self.methods)
        if "teachers" in scenarios:
            check_teachers(self.teachers)
            for m in methods:
                if m.max_sources is not None and len(self.teachers) > m.max_sources and not self.force_methods:
                    raise InputError(f"--methods: {m.name} takes at most {m.max_sources} sources (its runs double with each "
                                     f"source); the teachers scenario has {len(self.teachers)} (--teachers). Give --force-methods "
                                     f"to run it anyway, or leave {m.name} out.")
        if "corrupted" in scenarios:
            load_profile(self.good_teacher)
        check_count(self.scenario_eval_runs, "--scenario-eval-runs", least=2)
        for n, option in ((self.practice_runs, "--practice-runs"), (self.eval_runs, "--eval-runs"),
                          (self.relearn_runs, "--relearn-runs"), (self.relearn_repeats, "--relearn-repeats")):
            check_count(n, option)


def default_rules(scenario: str, rule: str) -> tuple[str, ...]:
    """``--rules`` left out: every rule when teachers or corrupted runs; for the paper scenario alone (the
    default reproduction, which relearns once per rule) the reproduction's rule and the recommended one."""
    try:
        alone = check_scenarios(scenario) == ("paper",)
    except InputError:
        return tuple(RULES)  # the bad --scenario is refused by Settings.check
    return tuple(dict.fromkeys([rule, RECOMMENDED])) if alone else tuple(RULES)


LOCKSTEP_SEEDS = 8
"""Seeds whose evaluations and relearning step together in one batch (memory grows with the batch)."""


def _prepare_seed(out: Path, seed: int, settings: Settings, say: Phases,
                  demonstrated: Callable[[], None] | None = None) -> tuple[Path, list, list]:
    """A seed's store in ``out``: one demonstration and the practice runs (sequential by nature);
    ``demonstrated()`` is called between them."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "store"
    if path.exists():
        raise InputError(f"{path}: exists already; reproduce writes a new experiment. Use another --out or remove it.")
    bar = say(f"seed {seed}: demonstration ({settings.profile})")
    demo = [d for d in demonstrate(path, profile=settings.profile, runs=1, seed=seed, track=settings.track,
                                  retry_failed=DEMO_RETRIES, bandwidth=settings.bandwidth, progress=bar) if d.points]
    if demonstrated is not None:
        demonstrated()
    bar = say(f"seed {seed}: {settings.practice_runs} practice runs")
    practised = practice(path, runs=settings.practice_runs, seed=seed, update=settings.rule, select=settings.select,
                         gamma=settings.gamma, progress=bar)
    return path, demo, practised


def _finish_seed(out: Path, seed: int, path: Path, demo: list, practice: list, evaluation: dict, relearn: dict,
                 error_bars: str, s: store.StoreSummary) -> dict:
    """A seed's figures, numbers and claims (and the bounds of its distance and speed: track length, v_max;
    ``s`` its store's summary)."""
    for figure, name in FIGURE_FILES.items():
        plot(path, figure=figure, out=out / name, error_bars=error_bars)
    length = s.track.length
    return {"seed": seed, "dir": str(out), "demo": demo[0].__dict__, "practice": [r.__dict__ for r in practice],
            "evaluation": evaluation, "relearn": relearn, "claims": claims(evaluation, relearn, length, s.robot.v_max),
            "track_length": float(length), "v_max": float(s.robot.v_max)}


def run_seed(out: Path, seed: int, settings: Settings, progress: Phases | None = None, workers: int = 1,
             scheduler: str | None = None) -> dict:
    """One seed's reproduction into ``out`` (a store and four figures) and its scenarios; returns its
    numbers, claims and, per scenario, each rule's scores.

    ``workers`` / ``scheduler`` spread its evaluation runs and relearning repeats.  Local workers: if a core
    was spare during the demonstration, ``workers - 1`` processes are started then (their start-up overlaps
    the practice) and share that work with this one if they are ready for it and a core was spare meanwhile
    (:meth:`~dwl_cli.app.parallel.Helpers.pays`); else this process does it all, as with one worker.
    """
    say = progress or (lambda msg: None)
    if "paper" not in settings.scenarios:
        return _with_scenarios({"seed": seed, "dir": str(out)}, [seed], settings, say, None)[0]
    if workers == 1 or scheduler is not None:
        return _paper_group([out], [seed], settings, say, workers, scheduler)[0]
    meter = parallel.CpuMeter()
    with ExitStack() as stack:
        def start() -> parallel.Helpers | None:  # after the demonstration: it shows whether a core is spare
            if not meter.spare(workers):
                return None
            track = Track(load_track(settings.track))  # the store's: demonstrate made it for this track
            return stack.enter_context(parallel.Helpers(workers - 1, (warm_up, (track, RobotConfig()))))
        return _paper_group([out], [seed], settings, say, workers, None, start)[0]


def run_seeds(dirs: list[Path], seeds: list[int], settings: Settings, progress: Phases | None = None) -> list[dict]:
    """Several seeds' reproductions: each seed's practice in turn, then the evaluations of up to
    :data:`LOCKSTEP_SEEDS` seeds stepped together as one batch, and their relearning likewise; then
    the scenarios, the seeds' executions again stepped together.
    Every number is the one :func:`run_seed` gives the seed alone."""
    say = progress or (lambda msg: None)
    results = []
    for k in range(0, len(seeds), LOCKSTEP_SEEDS):
        group, where = seeds[k : k + LOCKSTEP_SEEDS], dirs[k : k + LOCKSTEP_SEEDS]
        if "paper" not in settings.scenarios:
            results += _with_scenarios([{"seed": s, "dir": str(d)} for d, s in zip(where, group)], group, settings,
                                       say, None)
            continue
        results += _paper_group(where, group, settings, say)
    return results


def _paper_group(dirs: list[Path], seeds: list[int], settings: Settings, say: Phases, workers: int = 1,
               scheduler: str | None = None,
               start_helpers: Callable[[], parallel.Helpers | None] | None = None) -> list[dict]:
    """Some seeds' reproductions, the paper scenario with them: each seed's demonstration and practice in turn;
    then every seed's Fig. 5 evaluation runs (one batch) and its relearning with the reproduction's rule
    (Fig. 6) and with every other rule the paper scenario scores (one lockstep), spread over ``workers`` /
    ``scheduler`` / the helpers ``start_helpers`` gives after the first demonstration; then the figures, and the
    paper scenario's scores, which take the Fig. 5 runs that are their own ground truth's
    (:func:`dwl_cli.experiments.benchmark.known_truth`)."""
    helpers: list[parallel.Helpers | None] = []

    def demonstrated() -> None:
        if start_helpers is not None and not helpers:
            helpers.append(start_helpers())

    prepared = [_prepare_seed(d, s, settings, say, demonstrated) for d, s in zip(dirs, seeds)]
    paths = [p for p, _, _ in prepared]
    own, updates = settings.update, check_rules(settings.rules)
    relearned = [own, *(u for u in updates if u != own)]  # Fig. 6's update first, then the other rules'
    with store.snapshots(paths) as snaps:  # each store read once, after its practice, as one version
        loaded = same_domain(snaps)
        works = [StoreWork(paper_job(snap, points, seed), settings.eval_runs,
                           tuple((RelearnJob(s.policy, points, seed, range(settings.relearn_repeats)), u) for u in relearned))
                 for snap, seed, (s, points) in zip(snaps, seeds, loaded)]
        sources = [source_data(snap, points) if settings.methods else None for snap, (_, points) in zip(snaps, loaded)]
    names = ", ".join(map(str, seeds))
    helper = helpers[0] if helpers else None
    share = helper is not None and helper.pays()  # decided once: ready, and a core spare for it meanwhile
    where = (f" shared with {helper.count} helper process(es)" if share else
             " in this process (no spare core for a helper)" if start_helpers is not None else
             " on the Dask scheduler" if scheduler else "")
    bar = say(f"seed{'s' if len(seeds) > 1 else ''} {names}: evaluation, 5 conditions x {settings.eval_runs} runs; "
              f"relearning, {settings.relearn_runs} runs x {settings.relearn_repeats} repeats, with each of "
              f"{len(relearned)} rules{where}")
    s0 = loaded[0][0]
    track = Track(s0.track)
    items = work_items(works)
    args, weights = (works, track, s0.robot, settings.relearn_runs), work_weights(works, items, settings.relearn_runs)
    if share:
        parts = helper.run(work_chunk, items, args, weights, progress=bar)
    else:  # one chunk here, or a scheduler's (the helpers, if any, were not worth it)
        parts = parallel.run_chunks(work_chunk, items, 1 if start_helpers else workers, scheduler, args, weights=weights,
                                    progress=bar)
    bar = say(f"seed{'s' if len(seeds) > 1 else ''} {names}: records and figures")
    if bar is not None:
        bar(0, len(seeds))
    done, paper = [], []
    for d, seed, (path, demo, prac), (s, points), work, data, (ev, records) in zip(dirs, seeds, prepared, loaded, works,
                                                                                sources, merge_work(works, parts)):
        evaluation = save_paper_evaluation(path, s, work.evaluation, settings.eval_runs, ev)
        relearn = save_relearn(path, records[0])
        done.append(_finish_seed(d, seed, path, demo, prac, evaluation, relearn, settings.error_bars, s))
        if bar is not None:
            bar(len(done), len(seeds))
        by_rule = {u.rule: records[relearned.index(u)] for u in updates}
        paper.append(((s.policy, points, seed), by_rule, evaluation, data))
    return _with_scenarios(done, seeds, settings, say, paper, track, s0.robot)


def _with_scenarios(results: dict | list[dict], seeds: list[int], settings: Settings, say: Phases,
                    paper: list[tuple[tuple, dict, dict]] | None, paper_track: Track | None = None,
                    robot: RobotConfig | None = None) -> list[dict]:
    """The seeds' results with ``scenarios``: per scenario, the seed's ground truth and each rule's scores.

    ``paper`` (the paper scenario): per seed, its store's (config, points, seed), the relearn record of each
    rule of ``settings.rules`` by name, its Fig. 5 evaluation record and (with ``settings.methods``) its sources'
    :class:`~dwl_cli.experiments.weighing.SourceData`; ``paper_track`` and ``robot`` the stores'.
    """
    results = [results] if isinstance(results, dict) else results
    track = Track(load_track(settings.track))
    updates, methods = check_rules(settings.rules), check_methods(settings.methods)
    names = ", ".join(map(str, seeds))
    also = f" and {len(methods)} weighting methods" if methods else ""
    for r in results:
        r["scenarios"] = {}
    if paper is not None:
        bar = say(f"seeds {names}: paper scenario, scoring each of {len(updates)} rules{also}")
        per_seed = paper_rules([job for job, _, _, _ in paper], paper_track, robot, updates,
                               runs=settings.relearn_runs, repeats=settings.relearn_repeats,
                               eval_runs=settings.eval_runs,
                               reuse={u.rule: [rules[u.rule] for _, rules, _, _ in paper] for u in updates},
                               evaluations=[ev for _, _, ev, _ in paper], methods=methods,
                               data=[d for _, _, _, d in paper], force=settings.force_methods, progress=bar)
        for r, x in zip(results, per_seed):
            r["scenarios"]["paper"] = x
    robot = robot or RobotConfig()
    teachers = check_teachers(settings.teachers) if "teachers" in settings.scenarios else {}
    for scenario in (s for s in settings.scenarios if s != "paper"):
        bar = say(f"seeds {names}: {scenario} scenario, {len(updates)} rules x {settings.practice_runs} practice runs{also}")
        per_seed = run_scenario(scenario, seeds, track, robot, updates, teachers=teachers,
                                good_teacher=settings.good_teacher, bandwidth=settings.bandwidth,
                                practice_runs=settings.practice_runs, eval_runs=settings.scenario_eval_runs,
                                methods=methods, force=settings.force_methods, progress=bar)
        for r, x in zip(results, per_seed):
            r["scenarios"][scenario] = x
    return results


@cancel.cooperative()  # Ctrl-C stops between runs and steps (dwl_cli.cancel)
def reproduce(out: Path, *, seed: int = 0, seeds: int = 1, settings: Settings = Settings(),
              progress: Phases | None = None, workers: int = 1, scheduler: str | None = None,
              shard: str | None = None, shard_out: Path | None = None, force: bool = False) -> dict:
    """Section V for seeds ``seed .. seed + seeds - 1`` into ``out``; writes report.md and summary.json.

    An experiment already in ``out`` (a store, report.md, summary.json or a shard file where this one
    writes its own) is refused, unless ``force``: then it is deleted first, with its figures (a store only
    if it is a dwl store), once the settings have been checked.

    Several seeds run in parallel over ``workers`` processes or a Dask ``scheduler``
    (whose workers must see ``out``); one seed spreads its evaluation and
    relearning instead.  With ``shard`` ("I/N", or a Slurm array's environment)
    only the I-th, (I+N)-th, ... seeds run, into ``out/seed-K``, and
    ``out/shard-I-of-N.json`` is written instead of the report (`dwl merge` makes it).
    ``progress(message)`` announces each phase (a seed's demonstration, its practice, the evaluation and
    relearning, the figures, each scenario) and returns that phase's progress callback, or None
    (:data:`~dwl_cli.app.common.Phases`).
    """
    check_count(seeds, "--seeds")
    settings.check()  # bad settings are refused before any store is made
    sh = parallel_options(workers, scheduler, shard, shard_out)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out: {out} is a file, expected a directory.")
    mine = shard_items(sh, range(seed, seed + seeds), "seeds") if sh else list(range(seed, seed + seeds))
    dirs = [out] if seeds == 1 and not sh else [out / f"seed-{s}" for s in mine]
    ends = [shard_out or out / f"{sh.tag}.json"] if sh else [out / "report.md", out / "summary.json"]
    stores = [d / "store" for d in dirs] if "paper" in settings.scenarios else []
    taken = [p for p in [*stores, *ends] if p.exists()]
    if taken and not force:
        raise InputError(f"--out: {taken[0]} exists already; reproduce writes a new experiment. "
                         "Use another --out, remove the old one, or pass --force to replace it.")
    if sh and not Path(ends[0]).parent.is_dir() and Path(ends[0]).parent != out:
        raise InputError(f"--shard-out: directory {Path(ends[0]).parent} does not exist; create it or pick another.")
    if sh:
        params = {"settings": settings.__dict__, "seed": seed, "seeds": seeds, "track": to_json(load_track(settings.track)),
                  "profile": to_json(load_profile(settings.profile)),
                  **({"teachers": {n: to_json(load_profile(n)) for n in settings.teachers}}
                     if "teachers" in settings.scenarios else {}),
                  **({"good_teacher": to_json(load_profile(settings.good_teacher))}
                     if "corrupted" in settings.scenarios else {})}
    if taken:
        _remove_experiment(stores, ends, dirs)
    if len(mine) == 1:
        results = [run_seed(dirs[0], mine[0], settings, progress, workers, scheduler)]
    elif workers == 1 and scheduler is None:
        results = run_seeds(dirs, mine, settings, progress)
    else:
        say = progress or (lambda msg: None)
        bar = say(f"seeds {', '.join(map(str, mine))} on {'the Dask scheduler' if scheduler else f'{workers} worker(s)'}")
        jobs = [(str(d.resolve()), s) for d, s in zip(dirs, mine)]
        results = [r for part in parallel.run_chunks(_run_seeds, jobs, workers, scheduler, args=(settings,), progress=bar)
                   for r in part]
        for r, d in zip(results, dirs):
            r["dir"] = str(d)  # as given, not where the worker ran it
    out.mkdir(parents=True, exist_ok=True)
    if sh:
        return shards.write(Path(ends[0]), "reproduce", sh, {}, params, json.loads(_json(results)))
    summary = summarize(settings.__dict__, results)
    publish(out / "summary.json", _json(summary).encode(), "the summary")  # whole or not at all; OSError: one line
    publish(out / "report.md", report(summary).encode(), "the report")
    return summary


def _remove_experiment(stores: list[Path], ends: list[Path], dirs: list[Path]) -> None:
    """``--force``: the stores (each only if it is a dwl store), the report, summary or shard file and the figures
    where this reproduction writes its own."""
    for p in stores:
        if p.exists():
            store.remove(p)
    for p in [*ends, *(d / name for d in dirs for name in FIGURE_FILES.values())]:
        try:
            if p.is_file() or p.is_symlink():
                p.unlink()
        except OSError as e:
            raise WorkError(f"--force: cannot remove {p} ({e.strerror}); the new experiment was not started. "
                            "Remove it yourself, or use another --out.") from None


def _run_seeds(settings: Settings, jobs: list[tuple[str, int]]) -> list[dict]:
    """Some seeds' reproductions (a chunk for :func:`dwl_cli.app.parallel.run_chunks`), stepped together."""
    return run_seeds([Path(d) for d, _ in jobs], [s for _, s in jobs], settings)


