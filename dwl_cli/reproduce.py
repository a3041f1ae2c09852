"""`dwl reproduce`: the paper's Section V end to end, on the embedded defaults, with a report.

Per seed: one demonstration by the default profile, 23 practice runs with the
scripted advisor, Fig. 5's five conditions x 20 test runs, relearning x 50
executions (10 repeats); the four figures; and, for each claim of the paper,
whether it held here and with which numbers.  With several seeds, the report
adds the claims' hit rates and means with 95% confidence intervals across seeds.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from scipy import stats

from dwl_cli import parallel, shards, store, workflows
from dwl_cli.config import load_profile, load_track, to_json
from dwl_cli.errors import InputError

Progress = Callable[[str], None]
DEMO_RETRIES = 10  # a teacher redoes a demonstration that went off the track
_NO_SHARD = shards.NONE  # a seed's own evaluation and relearning are never sharded
FIGURE_FILES = {"weights": "fig3-weights.png", "performance": "fig4-performance.png",
                "evaluation": "fig5-evaluation.png", "relearn": "fig6-relearn.png"}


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


def claims(evaluation: dict, relearn: dict, length: float) -> list[dict]:
    """The paper's four claims checked on one seed's evaluation and relearn records."""
    conds = {c["name"]: c for c in evaluation["conditions"]}
    single = [c for c in evaluation["conditions"] if len(c["sources"]) == 1]
    eq, le = conds["all-equal"], conds["all-learned"]

    def values(c: dict, key: str) -> np.ndarray:
        return np.array([r[key] for r in c["per_run"]])

    pvals = {}
    for key in ("mean_speed", "distance"):
        ordered = sorted(single, key=lambda c: c[key]["mean"])
        lo, hi = values(ordered[0], key), values(ordered[-1], key)
        pvals[key] = _welch_p(lo, hi)
    best_speed = max(single, key=lambda c: c["mean_speed"]["mean"])
    best_dist = max(single, key=lambda c: c["distance"]["mean"])
    d_speed = le["mean_speed"]["mean"] - eq["mean_speed"]["mean"]
    d_dist = le["distance"]["mean"] - eq["distance"]["mean"]
    gap_speed = le["mean_speed"]["mean"] - best_speed["mean_speed"]["mean"]
    gap_dist = le["distance"]["mean"] - best_dist["distance"]["mean"]
    spread = ", ".join(f"{c['name']} {c['mean_speed']['mean']:.3f} m/s / {c['distance']['mean']:.2f} m" for c in single)
    return [
        {"claim": "a", "text": "the sources are unequally reliable (single-source conditions differ)",
         "held": bool(min(pvals.values()) < 0.05),
         "numbers": f"{spread}; Welch p (best vs worst): speed {pvals['mean_speed']:.2g}, distance {pvals['distance']:.2g}"},
        {"claim": "b", "text": "learned weights give a mean speed at least that of equal weights, with similar distance",
         "held": bool(d_speed >= 0 and abs(d_dist) <= 0.05 * length),
         "numbers": f"speed learned - equal = {d_speed:+.4f} m/s; distance learned - equal = {d_dist:+.2f} m"},
        {"claim": "c", "text": "learned weights perform close to the best single source (within 5%)",
         "held": bool(gap_speed >= -0.05 * best_speed["mean_speed"]["mean"] and gap_dist >= -0.05 * length),
         "numbers": f"speed learned - best ({best_speed['name']}) = {gap_speed:+.4f} m/s; "
                    f"distance learned - best ({best_dist['name']}) = {gap_dist:+.2f} m"},
        {"claim": "d", "text": "relearned weights are consistent across repeats (same ranking in >= 80%)",
         "held": bool(relearn["ranking_agreement"] >= 0.8),
         "numbers": f"ranking {'>'.join(relearn['ranking'])} in {relearn['ranking_agreement']:.0%} of "
                    f"{relearn['n_repeats']} repeats; weights " + ", ".join(
                        f"{n} {m:.3f}±{s:.3f}" for n, m, s in zip(relearn["sources"], relearn["mean"], relearn["std"]))},
    ]


def _welch_p(a: np.ndarray, b: np.ndarray) -> float:
    """Welch's t-test p-value; for two (near-)constant samples, 0 if they differ and 1 if not."""
    if a.std() < 1e-9 and b.std() < 1e-9:
        return 0.0 if not math.isclose(a.mean(), b.mean(), abs_tol=1e-9) else 1.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # one near-constant sample: the test still applies
        return float(stats.ttest_ind(a, b, equal_var=False).pvalue)


LOCKSTEP_SEEDS = 8
"""Seeds whose evaluations and relearning step together in one batch (memory grows with the batch)."""


def _prepare_seed(out: Path, seed: int, settings: Settings, say: Progress) -> tuple[Path, list, list]:
    """A seed's store in ``out``: one demonstration and the practice runs (sequential by nature)."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "dwl.h5"
    if path.exists():
        raise InputError(f"{path}: exists already; reproduce writes a new experiment. Use another --out or remove it.")
    say(f"seed {seed}: demonstration ({settings.profile})")
    demo = [d for d in workflows.demonstrate(path, profile=settings.profile, runs=1, seed=seed, track=settings.track,
                                             retry_failed=DEMO_RETRIES) if d.points]
    say(f"seed {seed}: {settings.practice_runs} practice runs")
    practice = workflows.practice(path, runs=settings.practice_runs, seed=seed, rule=settings.rule)
    return path, demo, practice


def _finish_seed(out: Path, seed: int, path: Path, demo: list, practice: list, evaluation: dict, relearn: dict) -> dict:
    """A seed's figures, numbers and claims."""
    for figure, name in FIGURE_FILES.items():
        workflows.plot(path, figure=figure, out=out / name)
    length = store.read_summary(path).track.length
    return {"seed": seed, "dir": str(out), "demo": demo[0].__dict__, "practice": [r.__dict__ for r in practice],
            "evaluation": evaluation, "relearn": relearn, "claims": claims(evaluation, relearn, length)}


def run_seed(out: Path, seed: int, settings: Settings, progress: Progress | None = None, workers: int = 1,
             scheduler: str | None = None) -> dict:
    """One seed's reproduction into ``out`` (a store and four figures); returns its numbers and claims.

    ``workers`` / ``scheduler`` spread its evaluation runs and relearning repeats.
    """
    say = progress or (lambda msg: None)
    path, demo, practice = _prepare_seed(out, seed, settings, say)
    say(f"seed {seed}: evaluation, 5 conditions x {settings.eval_runs} runs")
    evaluation = workflows.evaluate(path, conditions="paper", runs=settings.eval_runs, seed=seed, workers=workers,
                                    scheduler=scheduler, shard=_NO_SHARD)
    say(f"seed {seed}: relearning, {settings.relearn_runs} runs x {settings.relearn_repeats} repeats")
    relearn = workflows.relearn_weights(path, runs=settings.relearn_runs, repeats=settings.relearn_repeats,
                                        seed=seed, rule=settings.rule, workers=workers, scheduler=scheduler,
                                        shard=_NO_SHARD)
    return _finish_seed(out, seed, path, demo, practice, evaluation, relearn)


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
        evaluations = workflows.evaluate_stores(paths, group, runs=settings.eval_runs)
        say(f"seeds {names}: relearning, {settings.relearn_runs} runs x {settings.relearn_repeats} repeats each, in one batch")
        relearns = workflows.relearn_stores(paths, group, runs=settings.relearn_runs, repeats=settings.relearn_repeats,
                                            rule=settings.rule)
        results += [_finish_seed(d, s, p, demo, prac, ev, rl)
                    for d, s, (p, demo, prac), ev, rl in zip(where, group, prepared, evaluations, relearns)]
    return results


def mean_ci(x: list[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95% t confidence interval (0 for one value)."""
    a = np.asarray(x, dtype=float)
    if a.size < 2:
        return float(a.mean()), 0.0
    return float(a.mean()), float(stats.t.ppf(0.975, a.size - 1) * a.std(ddof=1) / math.sqrt(a.size))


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
    sh = shards.options(workers, scheduler, shard, shard_out)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out: {out} is a file, expected a directory.")
    mine = sh.take(range(seed, seed + seeds), "seeds") if sh else list(range(seed, seed + seeds))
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
    summary = {"settings": settings.__dict__, "seeds": [r["seed"] for r in results], "results": results}
    (out / "summary.json").write_text(_json(summary))
    (out / "report.md").write_text(report(summary))
    return summary


def _run_seeds(settings: Settings, jobs: list[tuple[str, int]]) -> list[dict]:
    """Some seeds' reproductions (a chunk for :func:`dwl_cli.parallel.run_chunks`), stepped together."""
    return run_seeds([Path(d) for d, _ in jobs], [s for _, s in jobs], settings)


def merge_shards(parts: list[list[dict]], params: dict, out: Path | None, paths: list[Path]) -> dict:
    """The report.md and summary.json of reproduce shards (checked by :func:`dwl_cli.shards.merge`) in ``out``."""
    parents = {Path(p).resolve().parent for p in paths}
    if out is None:
        if len(parents) > 1:
            raise InputError("--out: the shard files are in different directories; give --out DIR for the report.")
        out = Path(paths[0]).parent
    out = Path(out)
    if not out.is_dir():
        raise InputError(f"--out: {out} is not a directory; give the directory the shards ran into.")
    taken = [p for p in (out / "report.md", out / "summary.json") if p.exists()]
    if taken:
        raise InputError(f"--out: {taken[0]} exists already; merge writes a new report. Remove it or use another --out.")
    results = sorted((r for part in parts for r in part), key=lambda r: r["seed"])
    summary = {"settings": params["settings"], "seeds": [r["seed"] for r in results], "results": results}
    rel = os.path.relpath(results[0]["dir"], out)
    text = report(summary, fig_dir="" if rel == "." else rel.replace(os.sep, "/") + "/")
    (out / "summary.json").write_text(_json(summary))
    (out / "report.md").write_text(text)
    return summary


def _json(obj) -> str:
    return json.dumps(obj, indent=1, default=float)


def _fmt(vals: list[float], digits: int = 3) -> str:
    m, h = mean_ci(vals)
    return f"{m:.{digits}f}" if len(vals) < 2 else f"{m:.{digits}f} ± {h:.{digits}f}"


def _union(groups) -> list[str]:
    """Names of dicts across groups, in first-seen order."""
    return list(dict.fromkeys(d["name"] for g in groups for d in g))


def report(summary: dict, fig_dir: str | None = None) -> str:
    """report.md: claims, practice, evaluation and relearning tables, and the figures (in ``fig_dir``)."""
    from dwl_cli import __version__

    res, st = summary["results"], summary["settings"]
    k = len(res)
    ci = " (mean ± 95% CI over seeds)" if k > 1 else ""
    lines = [
        "# dwl reproduce: Argall, Browning & Veloso (ICRA 2009), Section V", "",
        f"dwl {__version__}; track `{st['track']}`; demonstration by profile `{st['profile']}`; "
        f"{st['practice_runs']} practice runs; 5 conditions x {st['eval_runs']} test runs; relearning "
        f"{st['relearn_runs']} runs x {st['relearn_repeats']} repeats; update rule `{st['rule']}`; "
        f"seed{'s' if k > 1 else ''} {', '.join(map(str, summary['seeds']))}.", "",
        "## The paper's claims", "", "| claim | held | numbers (first seed) |", "|---|---|---|",
    ]
    for i, c in enumerate(res[0]["claims"]):
        held = sum(r["claims"][i]["held"] for r in res)
        verdict = ("yes" if held else "no") if k == 1 else f"{held} of {k} seeds"
        lines.append(f"| ({c['claim']}) {c['text']} | {verdict} | {c['numbers']} |")
    lines += ["", "## Practice (Figs. 3 and 4)", "", "| measure | first 5 runs | last 5 runs |", "|---|---|---|"]
    for key, label in (("distance", "distance m"), ("mean_speed", "mean speed m/s")):
        first = [float(np.mean([p[key] for p in r["practice"][:5]])) for r in res]
        last = [float(np.mean([p[key] for p in r["practice"][-5:]])) for r in res]
        lines.append(f"| {label}{ci} | {_fmt(first)} | {_fmt(last)} |")
    intro = []
    for r in res:
        first_run = {}
        for p in r["practice"]:
            for name in p["new_points"]:
                first_run.setdefault(name, p["run"])
        intro.append(", ".join(f"{n} at run {v}" for n, v in sorted(first_run.items(), key=lambda kv: kv[1])) or "none")
    lines += ["", "Sources introduced (first seed): " + intro[0] + ".", ""]
    lines += ["## Evaluation (Fig. 5)", "", f"| condition | success | distance m{ci} | var | mean speed m/s{ci} | var |",
              "|---|---|---|---|---|---|"]
    for name in _union(r["evaluation"]["conditions"] for r in res):
        cs = [c for r in res for c in r["evaluation"]["conditions"] if c["name"] == name]
        label = name if len(cs) == k else f"{name} ({len(cs)} of {k} seeds)"
        lines.append(f"| {label} | {_fmt([x['success_rate'] for x in cs], 2)} | {_fmt([x['distance']['mean'] for x in cs], 2)} "
                     f"| {_fmt([x['distance']['var'] for x in cs], 4)} | {_fmt([x['mean_speed']['mean'] for x in cs])} "
                     f"| {_fmt([x['mean_speed']['var'] for x in cs], 5)} |")
    lines += ["", "## Relearned weights (Fig. 6)", "", f"| source | mean weight{ci} | variance over repeats |", "|---|---|---|"]
    for name in _union([{"name": n} for n in r["relearn"]["sources"]] for r in res):
        idx = [(r, r["relearn"]["sources"].index(name)) for r in res if name in r["relearn"]["sources"]]
        label = name if len(idx) == k else f"{name} ({len(idx)} of {k} seeds)"
        lines.append(f"| {label} | {_fmt([r['relearn']['mean'][i] for r, i in idx])} | {_fmt([r['relearn']['var'][i] for r, i in idx], 4)} |")
    agree = [r["relearn"]["ranking_agreement"] for r in res]
    lines += ["", f"Ranking agreement across repeats: {_fmt(agree, 2)}.", "", "## Figures", ""]
    if fig_dir is None:
        fig_dir = "" if k == 1 else f"seed-{res[0]['seed']}/"
    for figure, name in FIGURE_FILES.items():
        lines.append(f"![{figure}]({fig_dir}{name})")
    return "\n".join(lines) + "\n"
