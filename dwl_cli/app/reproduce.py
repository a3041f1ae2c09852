"""`dwl reproduce`: the paper's Section V per seed (store, figures, claims), then the ``--scenario`` benchmarks;
report.md and summary.json."""

from __future__ import annotations

import json
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

from dwl_cli import cancel, store
from dwl_cli.app import parallel
from dwl_cli.app.common import Phases, check_count, check_update, parallel_options, same_domain, settings_of, shard_items, source_data
from dwl_cli.app.common import parse_bandwidth
from dwl_cli.app.demonstrate import demonstrate
from dwl_cli.app.evaluate import paper_job, save_paper_evaluation
from dwl_cli.app.plot import check_error_bars, plot
from dwl_cli.app.practice import practice
from dwl_cli.app.relearn import save_relearn
from dwl_cli.app.report import FIGURE_FILES, _json, report, summarize
from dwl_cli.app.scenarios import (
    Compared,
    PaperSeed,
    ScenarioSources,
    check_methods,
    check_rules,
    check_scenarios,
    check_teachers,
    paper_rules,
    run_scenario,
)
from dwl_cli.app.settings import ReproduceSettings
from dwl_cli.experiments.claims import claims
from dwl_cli.experiments.benchmark import Scoring
from dwl_cli.experiments.evaluation import RelearnJob, StoreWork, merge_work, warm_up, work_chunk, work_items, work_weights
from dwl_cli.experiments.weighing import METHODS
from dwl_cli.core.models import RobotConfig, to_json
from dwl_cli.core.practice import Update
from dwl_cli.core.rules import RECOMMENDED, RULES
from dwl_cli.core.domain import RacetrackDomain
from dwl_cli.core.track import Track
from dwl_cli.errors import InputError, WorkError
from dwl_cli.files import shards
from dwl_cli.files.fs import publish
from dwl_cli.files.loaders import load_profile, load_track

DEMO_RETRIES = 10  # a teacher redoes a demonstration that went off the track
_NO_SHARD = shards.NONE  # a seed's own evaluation and relearning are never sharded


def _names(text: str | Sequence[str] | None, every: Sequence[str] | None = None) -> tuple[str, ...]:
    """Comma-separated names (or a sequence of them); ``all`` is ``every`` where given."""
    if text is None:
        return ()
    if not isinstance(text, str):
        return tuple(text)
    if every is not None and text.strip() == "all":
        return tuple(every)
    return tuple(t.strip() for t in text.split(",") if t.strip())


def scenario_text(s: ReproduceSettings) -> str:
    """``--scenario`` as given, or its default: paper, or with ``--env`` all (every scenario but paper)."""
    return s.scenario if s.scenario is not None else "all" if s.env else "paper"


def scenarios_of(s: ReproduceSettings) -> tuple[str, ...]:
    asked = check_scenarios(scenario_text(s))
    return tuple(x for x in asked if x != "paper") if s.env and "all" in scenario_text(s) else asked


def rules_of(s: ReproduceSettings) -> tuple[str, ...]:
    """``--rules``, or :func:`default_rules` (with ``--env``, those that need no step credits)."""
    if s.rules is not None:
        return _names(s.rules, RULES)
    rules = default_rules(scenario_text(s), s.update)
    return tuple(r for r in rules if not getattr(RULES[r], "by_state", False)) if s.env else rules


def methods_of(s: ReproduceSettings) -> tuple[str, ...]:
    return _names(s.methods, METHODS)


def teachers_of(s: ReproduceSettings) -> tuple[str, ...]:
    return _names(s.teachers)


def own_update(s: ReproduceSettings) -> Update:
    """The reproduction's own update (``--update``, ``--select``, ``--gamma``)."""
    return check_update(s.update, None, "mean", s.select, s.gamma)


def recorded(s: ReproduceSettings) -> dict[str, Any]:
    """summary.json's ``settings``: what the experiment ran (not how it was spread over processes); with
    ``--env``, the env's benchmark in place of the racetrack's track, profiles and teachers."""
    out = {"profile": s.profile, "track": s.track, "practice_runs": s.practice_runs, "eval_runs": s.evaluate_runs,
           "relearn_runs": s.relearn_runs, "relearn_repeats": s.relearn_repeats, "rule": s.update,
           "bandwidth": s.bandwidth, "error_bars": s.error_bars, "scenario": scenario_text(s), "rules": rules_of(s),
           "teachers": teachers_of(s), "good_teacher": s.good_teacher, "scenario_eval_runs": s.scenario_evaluate_runs,
           "select": s.select, "gamma": s.gamma, "methods": methods_of(s), "force_methods": s.force_methods}
    if s.env:
        for key in ("profile", "track", "good_teacher"):
            del out[key]
        out.update(env_benchmark(s).settings(), teachers=tuple(env_benchmark(s).teachers))
    return out


def check_settings(s: ReproduceSettings) -> None:
    """Refuse bad settings before anything is written (an InputError naming the option)."""
    check_count(s.seeds, "--seeds")
    parse_bandwidth(s.bandwidth)
    check_error_bars(s.error_bars)
    if not s.env:
        load_track(s.track)
        load_profile(s.profile)
        refuse_env_options(s)
    scenarios = scenarios_of(s)
    own_update(s)
    check_rules(rules_of(s))
    methods = check_methods(methods_of(s))
    if s.env:
        check_env_settings(s, scenarios)
    teachers = teachers_of(s) if not s.env else tuple(env_benchmark(s).teachers)
    if "teachers" in scenarios:
        if not s.env:
            check_teachers(teachers)
        for m in methods:
            if m.max_sources is not None and len(teachers) > m.max_sources and not s.force_methods:
                raise InputError(f"--methods: {m.name} takes at most {m.max_sources} sources (its runs double with each "
                                 f"source); the teachers scenario has {len(teachers)} (--teachers). Give --force-methods "
                                 f"to run it anyway, or leave {m.name} out.")
    if "corrupted" in scenarios and not s.env:
        load_profile(s.good_teacher)
    check_count(s.scenario_evaluate_runs, "--scenario-evaluate-runs", least=2)
    check_count(s.evaluate_runs, "--evaluate-runs", least=2)  # a standard deviation needs two runs
    for n, option in ((s.practice_runs, "--practice-runs"), (s.relearn_runs, "--relearn-runs"),
                      (s.relearn_repeats, "--relearn-repeats")):
        check_count(n, option)


ENV_OPTIONS = ("env_kwargs", "expert", "return_bounds", "success_return")


def refuse_env_options(s: ReproduceSettings) -> None:
    given = [f"--{n.replace('_', '-')}" for n in ENV_OPTIONS if getattr(s, n) is not None]
    if given:
        raise InputError(f"{', '.join(given)}: given without --env; they describe a Gymnasium env's benchmark. "
                         "Give --env ID, or leave them out.")


def check_env_settings(s: ReproduceSettings, scenarios: Sequence[str]) -> None:
    """With ``--env``: no paper scenario, no rule that needs the racetrack's step credits; the env's benchmark
    made (its expert loaded, its env made)."""
    if "paper" in scenarios:
        raise InputError("--scenario: paper is Section V on the racetrack; with --env give teachers, corrupted, "
                         "regional, complement or all (every one of these).")
    credits = [r for r in rules_of(s) if getattr(RULES[r], "by_state", False)]
    if credits:
        raise InputError(f"--rules: {credits[0]} credits each step by the racetrack's speed and failures, and a "
                         "Gymnasium env gives no step credits; leave it out with --env.")
    env_benchmark(s)


def env_benchmark(s: ReproduceSettings) -> Any:
    """The :class:`~dwl_cli.envs.benchmarks.EnvBenchmark` of ``--env`` (and its options), cached per settings."""
    from dwl_cli.app.env_benchmark import benchmark_of  # lazy: start-up time (gymnasium)

    return benchmark_of(s.env, s.env_kwargs, s.expert, s.return_bounds, s.success_return)


def default_rules(scenario: str, update: str) -> tuple[str, ...]:
    """``--rules`` left out: every rule, or for the paper scenario alone ``update`` and the recommended rule."""
    try:
        alone = check_scenarios(scenario) == ("paper",)
    except InputError:
        return tuple(RULES)  # the bad --scenario is refused by check_settings
    return tuple(dict.fromkeys([update, RECOMMENDED])) if alone else tuple(RULES)


@dataclass(frozen=True)
class _Prepared:
    """A seed's store after its practice: its ``path``, the demonstration's and the practice runs' rows."""

    path: Path
    demo: list
    practice: list


LOCKSTEP_SEEDS = 8
"""Seeds whose evaluations and relearning step together in one batch (memory grows with the batch)."""


def _prepare_seed(out: Path, seed: int, settings: ReproduceSettings, say: Phases,
                  demonstrated: Callable[[], None]) -> _Prepared:
    """A seed's store in ``out``: one demonstration, ``demonstrated()``, then the practice runs."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "store"
    if path.exists():
        raise InputError(f"{path}: exists already; reproduce writes a new experiment. Use another --out or remove it.")
    bar = say(f"seed {seed}: demonstration ({settings.profile})")
    demo = [d for d in demonstrate(path, profile=settings.profile, runs=1, seed=seed, track=settings.track,
                                  retry_failed=DEMO_RETRIES, bandwidth=settings.bandwidth, progress=bar) if d.points]
    demonstrated()
    bar = say(f"seed {seed}: {settings.practice_runs} practice runs")
    practised = practice(path, runs=settings.practice_runs, seed=seed, update=settings.update, select=settings.select,
                         gamma=settings.gamma, progress=bar)
    return _Prepared(path, demo, practised)


def _finish_seed(out: Path, seed: int, prepared: _Prepared, evaluation: dict, relearn: dict, error_bars: str,
                 s: store.StoreSummary) -> dict:
    """A seed's figures, numbers and claims (``s``: its store's summary)."""
    for figure, name in FIGURE_FILES.items():
        plot(prepared.path, figure=figure, out=out / name, error_bars=error_bars)
    length = s.track.length
    return {"seed": seed, "dir": str(out), "demo": prepared.demo[0].__dict__,
            "practice": [r.as_json() for r in prepared.practice], "evaluation": evaluation, "relearn": relearn,
            "claims": claims(evaluation, relearn, length, s.robot.v_max),
            "track_length": float(length), "v_max": float(s.robot.v_max)}


def run_seed(out: Path, seed: int, settings: ReproduceSettings, progress: Phases | None = None) -> dict:
    """One seed's reproduction into ``out`` and its scenarios; with ``settings.workers`` local helpers start
    after the demonstration if a core is spare (:meth:`~dwl_cli.app.parallel.Helpers.pays`)."""
    say = progress or (lambda msg: None)
    workers, scheduler = settings.workers, settings.scheduler
    if "paper" not in scenarios_of(settings):
        return _with_scenarios([{"seed": seed, "dir": str(out)}], [seed], settings, say, None)[0]
    if workers == 1 or scheduler is not None:
        return _paper_group([out], [seed], settings, say, workers, scheduler)[0]
    meter = parallel.CpuMeter()
    with ExitStack() as stack:
        def start() -> parallel.Helpers | None:  # after the demonstration: it shows whether a core is spare
            if not meter.spare(workers):
                return None
            track = Track(load_track(settings.track))  # the store's: demonstrate made it for this track
            return stack.enter_context(parallel.Helpers(workers - 1, (warm_up, (RacetrackDomain(track, RobotConfig()),))))
        return _paper_group([out], [seed], settings, say, workers, None, start)[0]


def run_seeds(dirs: list[Path], seeds: list[int], settings: ReproduceSettings, progress: Phases | None = None) -> list[dict]:
    """Several seeds' reproductions, up to :data:`LOCKSTEP_SEEDS` stepped together (the numbers :func:`run_seed` gives)."""
    say = progress or (lambda msg: None)
    results = []
    for k in range(0, len(seeds), LOCKSTEP_SEEDS):
        group, where = seeds[k : k + LOCKSTEP_SEEDS], dirs[k : k + LOCKSTEP_SEEDS]
        if "paper" not in scenarios_of(settings):
            results += _with_scenarios([{"seed": s, "dir": str(d)} for d, s in zip(where, group)], group, settings,
                                       say, None)
            continue
        results += _paper_group(where, group, settings, say)
    return results


def _paper_group(dirs: list[Path], seeds: list[int], settings: ReproduceSettings, say: Phases, workers: int = 1,
                 scheduler: str | None = None,
                 start_helpers: Callable[[], parallel.Helpers | None] | None = None) -> list[dict]:
    """Some seeds' demonstrations and practice; then their Fig. 5 runs and relearning with each rule in one
    batch; then the figures and the scenarios."""
    helpers: list[parallel.Helpers | None] = []

    def demonstrated() -> None:
        if start_helpers is not None and not helpers:
            helpers.append(start_helpers())

    prepared = [_prepare_seed(d, s, settings, say, demonstrated) for d, s in zip(dirs, seeds)]
    paths = [p.path for p in prepared]
    own, updates = own_update(settings), check_rules(rules_of(settings))
    relearned = [own, *(u for u in updates if u != own)]  # Fig. 6's update first, then the other rules'
    with store.snapshots(paths) as snaps:  # each store read once, after its practice, as one version
        loaded = same_domain(snaps)
        works = [StoreWork(paper_job(snap, points, seed), settings.evaluate_runs,
                           tuple((RelearnJob(s.policy, points, seed, range(settings.relearn_repeats)), u) for u in relearned))
                 for snap, seed, (s, points) in zip(snaps, seeds, loaded)]
        sources = [source_data(snap, points) if methods_of(settings) else None for snap, (_, points) in zip(snaps, loaded)]
    names = ", ".join(map(str, seeds))
    helper = helpers[0] if helpers else None
    share = helper is not None and helper.pays()  # decided once: ready, and a core spare for it meanwhile
    where = (f" shared with {helper.count} helper process(es)" if share else
             " in this process (no spare core for a helper)" if start_helpers is not None else
             " on the Dask scheduler" if scheduler else "")
    bar = say(f"seed{'s' if len(seeds) > 1 else ''} {names}: evaluation, 5 conditions x {settings.evaluate_runs} runs; "
              f"relearning, {settings.relearn_runs} runs x {settings.relearn_repeats} repeats, with each of "
              f"{len(relearned)} rules{where}")
    s0 = loaded[0][0]
    track = Track(s0.track)
    items = work_items(works)
    args, weights = (works, RacetrackDomain(track, s0.robot), settings.relearn_runs), work_weights(works, items, settings.relearn_runs)
    if share:
        parts = helper.run(work_chunk, items, args, weights, progress=bar)
    else:  # one chunk here, or a scheduler's (the helpers, if any, were not worth it)
        parts = parallel.run_chunks(work_chunk, items, 1 if start_helpers else workers, scheduler, args, weights=weights,
                                    progress=bar)
    bar = say(f"seed{'s' if len(seeds) > 1 else ''} {names}: records and figures")
    if bar is not None:
        bar(0, len(seeds))
    done, paper = [], []
    for d, seed, prep, (s, points), work, data, (ev, records) in zip(dirs, seeds, prepared, loaded, works,
                                                                      sources, merge_work(works, parts)):
        evaluation = save_paper_evaluation(prep.path, s, work.evaluation, settings.evaluate_runs, ev)
        relearn = save_relearn(prep.path, records[0])
        done.append(_finish_seed(d, seed, prep, evaluation, relearn, settings.error_bars, s))
        if bar is not None:
            bar(len(done), len(seeds))
        by_rule = {u.rule: records[relearned.index(u)] for u in updates}
        paper.append(PaperSeed(s.policy, points, seed, by_rule, evaluation, data))
    return _with_scenarios(done, seeds, settings, say, paper, track, s0.robot)


def _with_scenarios(results: list[dict], seeds: list[int], settings: ReproduceSettings, say: Phases,
                    paper: list[PaperSeed] | None, paper_track: Track | None = None,
                    robot: RobotConfig | None = None) -> list[dict]:
    """The seeds' results with each scenario's scores (``paper``: the paper scenario's stores)."""
    updates, methods = check_rules(rules_of(settings)), check_methods(methods_of(settings))
    compared = Compared(updates, methods, settings.force_methods)
    names = ", ".join(map(str, seeds))
    also = f" and {len(methods)} weighting methods" if methods else ""
    for r in results:
        r["scenarios"] = {}
    if paper is not None:
        bar = say(f"seeds {names}: paper scenario, scoring each of {len(updates)} rules{also}")
        per_seed = paper_rules(paper, compared, Scoring(RacetrackDomain(paper_track, robot), settings.evaluate_runs),
                               settings.relearn_runs, settings.relearn_repeats, progress=bar)
        for r, x in zip(results, per_seed):
            r["scenarios"]["paper"] = x
    scenarios = scenarios_of(settings)
    if settings.env:
        bench = env_benchmark(settings)
        sources = ScenarioSources({}, "expert", parse_bandwidth(settings.bandwidth), bench)
        domain = bench.domain()
    else:
        teachers = check_teachers(teachers_of(settings)) if "teachers" in scenarios else {}
        sources = ScenarioSources(teachers, settings.good_teacher, parse_bandwidth(settings.bandwidth))
        domain = RacetrackDomain(Track(load_track(settings.track)), robot or RobotConfig())
    for scenario in (s for s in scenarios if s != "paper"):
        bar = say(f"seeds {names}: {scenario} scenario, {len(updates)} rules x {settings.practice_runs} practice runs{also}")
        per_seed = run_scenario(scenario, seeds, compared, sources, Scoring(domain, settings.scenario_evaluate_runs),
                                settings.practice_runs, progress=bar)
        for r, x in zip(results, per_seed):
            r["scenarios"][scenario] = x
    return results


@cancel.cooperative()  # Ctrl-C stops between runs and steps (dwl_cli.cancel)
def reproduce(out: Path, settings: ReproduceSettings | None = None, /, *, progress: Phases | None = None,
              **options: Any) -> dict:
    """Section V for seeds ``seed .. seed + seeds - 1`` into ``out``; writes report.md and summary.json.

    ``settings``: a :class:`ReproduceSettings`, or its fields as keyword ``options``; ``progress(message)`` announces
    each phase and returns its progress callback, or None.  An experiment in ``out`` is refused unless ``force``.
    With ``shard`` ("I/N") only every N-th seed runs, into ``out/seed-K``, and a shard file replaces the report."""
    settings = settings_of(ReproduceSettings, settings, options)
    seed, seeds, workers, scheduler = settings.seed, settings.seeds, settings.workers, settings.scheduler
    check_settings(settings)  # bad settings are refused before any store is made
    sh = parallel_options(workers, scheduler, settings.shard, settings.shard_out)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out: {out} is a file, expected a directory.")
    mine = shard_items(sh, range(seed, seed + seeds), "seeds") if sh else list(range(seed, seed + seeds))
    dirs = [out] if seeds == 1 and not sh else [out / f"seed-{s}" for s in mine]
    ends = [settings.shard_out or out / f"{sh.tag}.json"] if sh else [out / "report.md", out / "summary.json"]
    scenarios = scenarios_of(settings)
    stores = [d / "store" for d in dirs] if "paper" in scenarios else []
    taken = [p for p in [*stores, *ends] if p.exists()]
    if taken and not settings.force:
        raise InputError(f"--out: {taken[0]} exists already; reproduce writes a new experiment. "
                         "Use another --out, remove the old one, or pass --force to replace it.")
    if sh and not Path(ends[0]).parent.is_dir() and Path(ends[0]).parent != out:
        raise InputError(f"--shard-out: directory {Path(ends[0]).parent} does not exist; create it or pick another.")
    if sh and settings.env:
        params = {"settings": recorded(settings), "seed": seed, "seeds": seeds}
    elif sh:
        params = {"settings": recorded(settings), "seed": seed, "seeds": seeds,
                  "track": to_json(load_track(settings.track)), "profile": to_json(load_profile(settings.profile)),
                  **({"teachers": {n: to_json(load_profile(n)) for n in teachers_of(settings)}}
                     if "teachers" in scenarios else {}),
                  **({"good_teacher": to_json(load_profile(settings.good_teacher))}
                     if "corrupted" in scenarios else {})}
    cancel.saying(lambda n: _left(out, bool(taken)))
    if taken:
        _remove_experiment(stores, ends, dirs)
    if len(mine) == 1:
        results = [run_seed(dirs[0], mine[0], settings, progress)]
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
    summary = summarize(recorded(settings), results)
    publish(out / "summary.json", _json(summary).encode(), "the summary")  # whole or not at all; OSError: one line
    publish(out / "report.md", report(summary).encode(), "the report")
    return summary


def _left(out: Path, removed: bool) -> str:
    """What an interrupted reproduce leaves in ``out`` (``removed``: --force removed the old experiment first)."""
    if out.is_dir() and any(out.iterdir()):
        return f"what the unfinished experiment wrote to {out} was kept (no report.md); `--force` starts it again"
    return "the old experiment was removed (--force); nothing new was written" if removed else "nothing was written"


def _remove_experiment(stores: list[Path], ends: list[Path], dirs: list[Path]) -> None:
    """``--force``: the stores (only dwl stores), the report, summary or shard file and the figures."""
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


def _run_seeds(settings: ReproduceSettings, jobs: list[tuple[str, int]]) -> list[dict]:
    """Some seeds' reproductions (a chunk for :func:`dwl_cli.app.parallel.run_chunks`), stepped together."""
    return run_seeds([Path(d) for d, _ in jobs], [s for _, s in jobs], settings)
