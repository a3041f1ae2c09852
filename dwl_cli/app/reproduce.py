"""`dwl reproduce`: the paper's Section V end to end, on the embedded defaults, with a report.

Per seed: one demonstration by the default profile, 23 practice runs with the
scripted advisor, Fig. 5's five conditions x 20 test runs, relearning x 50
executions (10 repeats); the four figures; and, for each claim of the paper,
its test over the seed's shared test runs (:mod:`dwl_cli.core.claims`).  With
several seeds, the report adds the same tests paired over seeds, with 95%
confidence intervals (summary.json's ``statistics``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from dwl_cli import store
from dwl_cli.app import parallel
from dwl_cli.app.common import parallel_options, shard_items
from dwl_cli.app.demonstrate import demonstrate, parse_bandwidth
from dwl_cli.app.evaluate import evaluate, evaluate_stores
from dwl_cli.app.plot import check_error_bars, plot
from dwl_cli.app.practice import practice
from dwl_cli.app.relearn import relearn_stores, relearn_weights
from dwl_cli.app.report import FIGURE_FILES, _json, report, summarize
from dwl_cli.core.claims import claims
from dwl_cli.core.models import to_json
from dwl_cli.errors import InputError
from dwl_cli.io import shards
from dwl_cli.io.loaders import load_profile, load_track

Progress = Callable[[str], None]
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
    error_bars: str = "std"  # of the figures: std, ci or var (dwl_cli.core.stats.ERROR_BARS)


LOCKSTEP_SEEDS = 8
"""Seeds whose evaluations and relearning step together in one batch (memory grows with the batch)."""


def _prepare_seed(out: Path, seed: int, settings: Settings, say: Progress) -> tuple[Path, list, list]:
    """A seed's store in ``out``: one demonstration and the practice runs (sequential by nature)."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "dwl.h5"
    if path.exists():
        raise InputError(f"{path}: exists already; reproduce writes a new experiment. Use another --out or remove it.")
    say(f"seed {seed}: demonstration ({settings.profile})")
    demo = [d for d in demonstrate(path, profile=settings.profile, runs=1, seed=seed, track=settings.track,
                                  retry_failed=DEMO_RETRIES, bandwidth=settings.bandwidth) if d.points]
    say(f"seed {seed}: {settings.practice_runs} practice runs")
    practised = practice(path, runs=settings.practice_runs, seed=seed, rule=settings.rule)
    return path, demo, practised


def _finish_seed(out: Path, seed: int, path: Path, demo: list, practice: list, evaluation: dict, relearn: dict,
                 error_bars: str = "std") -> dict:
    """A seed's figures, numbers and claims (and the bounds of its distance and speed: track length, v_max)."""
    for figure, name in FIGURE_FILES.items():
        plot(path, figure=figure, out=out / name, error_bars=error_bars)
    s = store.read_summary(path)
    length = s.track.length
    return {"seed": seed, "dir": str(out), "demo": demo[0].__dict__, "practice": [r.__dict__ for r in practice],
            "evaluation": evaluation, "relearn": relearn, "claims": claims(evaluation, relearn, length, s.robot.v_max),
            "track_length": float(length), "v_max": float(s.robot.v_max)}


def run_seed(out: Path, seed: int, settings: Settings, progress: Progress | None = None, workers: int = 1,
             scheduler: str | None = None) -> dict:
    """One seed's reproduction into ``out`` (a store and four figures); returns its numbers and claims.

    ``workers`` / ``scheduler`` spread its evaluation runs and relearning repeats.
    """
    say = progress or (lambda msg: None)
    path, demo, practice = _prepare_seed(out, seed, settings, say)
    say(f"seed {seed}: evaluation, 5 conditions x {settings.eval_runs} runs")
    evaluation = evaluate(path, conditions="paper", runs=settings.eval_runs, seed=seed, workers=workers,
                          scheduler=scheduler, shard=_NO_SHARD)
    say(f"seed {seed}: relearning, {settings.relearn_runs} runs x {settings.relearn_repeats} repeats")
    relearn = relearn_weights(path, runs=settings.relearn_runs, repeats=settings.relearn_repeats,
                                        seed=seed, rule=settings.rule, workers=workers, scheduler=scheduler,
                              shard=_NO_SHARD)
    return _finish_seed(out, seed, path, demo, practice, evaluation, relearn, settings.error_bars)


def run_seeds(dirs: list[Path], seeds: list[int], settings: Settings, progress: Progress | None = None) -> list[dict]:
    """Several seeds' reproductions: each seed's practice in turn, then the evaluations of up to
    :data:`LOCKSTEP_SEEDS` seeds stepped together as one batch, and their relearning likewise.
    Every number is the one :func:`run_seed` gives the seed alone."""
    say = progress or (lambda msg: None)
    results = []
    for k in range(0, len(seeds), LOCKSTEP_SEEDS):
        group, where = seeds[k : k + LOCKSTEP_SEEDS], dirs[k : k + LOCKSTEP_SEEDS]
        prepared = [_prepare_seed(d, s, settings, say) for d, s in zip(where, group)]
        paths = [p for p, _, _ in prepared]
        names = ", ".join(map(str, group))
        say(f"seeds {names}: evaluation, 5 conditions x {settings.eval_runs} runs each, in one batch")
        evaluations = evaluate_stores(paths, group, runs=settings.eval_runs)
        say(f"seeds {names}: relearning, {settings.relearn_runs} runs x {settings.relearn_repeats} repeats each, in one batch")
        relearns = relearn_stores(paths, group, runs=settings.relearn_runs, repeats=settings.relearn_repeats,
                                  rule=settings.rule)
        results += [_finish_seed(d, s, p, demo, prac, ev, rl, settings.error_bars)
                    for d, s, (p, demo, prac), ev, rl in zip(where, group, prepared, evaluations, relearns)]
    return results


def reproduce(out: Path, *, seed: int = 0, seeds: int = 1, settings: Settings = Settings(),
              progress: Progress | None = None, workers: int = 1, scheduler: str | None = None,
              shard: str | None = None, shard_out: Path | None = None) -> dict:
    """Section V for seeds ``seed .. seed + seeds - 1`` into ``out``; writes report.md and summary.json.

    Several seeds run in parallel over ``workers`` processes or a Dask ``scheduler``
    (whose workers must see ``out``); one seed spreads its evaluation and
    relearning instead.  With ``shard`` ("I/N", or a Slurm array's environment)
    only the I-th, (I+N)-th, ... seeds run, into ``out/seed-K``, and
    ``out/shard-I-of-N.json`` is written instead of the report (`dwl merge` makes it).
    """
    if seeds < 1:
        raise InputError(f"--seeds: expected at least 1, got {seeds}.")
    parse_bandwidth(settings.bandwidth)  # a bad --bandwidth is refused before any store is made
    check_error_bars(settings.error_bars)
    sh = parallel_options(workers, scheduler, shard, shard_out)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out: {out} is a file, expected a directory.")
    mine = shard_items(sh, range(seed, seed + seeds), "seeds") if sh else list(range(seed, seed + seeds))
    dirs = [out] if seeds == 1 and not sh else [out / f"seed-{s}" for s in mine]
    ends = [shard_out or out / f"{sh.tag}.json"] if sh else [out / "report.md", out / "summary.json"]
    taken = [p for p in [*(d / "dwl.h5" for d in dirs), *ends] if p.exists()]
    if taken:
        raise InputError(f"--out: {taken[0]} exists already; reproduce writes a new experiment. "
                         "Use another --out or remove the old one.")
    if sh and not Path(ends[0]).parent.is_dir() and Path(ends[0]).parent != out:
        raise InputError(f"--shard-out: directory {Path(ends[0]).parent} does not exist; create it or pick another.")
    if sh:
        params = {"settings": settings.__dict__, "seed": seed, "seeds": seeds, "track": to_json(load_track(settings.track)),
                  "profile": to_json(load_profile(settings.profile))}
    if len(mine) == 1:
        results = [run_seed(dirs[0], mine[0], settings, progress, workers, scheduler)]
    elif workers == 1 and scheduler is None:
        results = run_seeds(dirs, mine, settings, progress)
    else:
        say = progress or (lambda msg: None)
        say(f"seeds {', '.join(map(str, mine))} on {'the Dask scheduler' if scheduler else f'{workers} worker(s)'}")
        jobs = [(str(d.resolve()), s) for d, s in zip(dirs, mine)]
        results = [r for part in parallel.run_chunks(_run_seeds, jobs, workers, scheduler, args=(settings,)) for r in part]
        for r, d in zip(results, dirs):
            r["dir"] = str(d)  # as given, not where the worker ran it
    if sh:
        return shards.write(Path(ends[0]), "reproduce", sh, {}, params, json.loads(_json(results)))
    summary = summarize(settings.__dict__, results)
    (out / "summary.json").write_text(_json(summary))
    (out / "report.md").write_text(report(summary))
    return summary


def _run_seeds(settings: Settings, jobs: list[tuple[str, int]]) -> list[dict]:
    """Some seeds' reproductions (a chunk for :func:`dwl_cli.app.parallel.run_chunks`), stepped together."""
    return run_seeds([Path(d) for d, _ in jobs], [s for _, s in jobs], settings)


