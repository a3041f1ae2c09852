"""report.md and summary.json of `dwl reproduce` (and `dwl merge`): the claims with their tests, and the tables.

summary.json (:func:`summarize`): ``settings``, ``seeds``, ``results`` (per seed: its numbers and its
``claims``, each with machine-readable ``stats`` paired over the seed's shared test runs) and
``statistics`` (the claims across seeds, paired over seeds: :func:`dwl_cli.experiments.claims.across_seeds`).
report.md (:func:`report`) shows the same as tables, each saying which seeds it comes from.
"""

from __future__ import annotations

import json
import math

import numpy as np

from dwl_cli import __version__
from dwl_cli.experiments.claims import (
    DIGITS,
    LABELS,
    MARGIN,
    MEASURES,
    across_seeds,
    fmt_paired,
    mean_of,
)
from dwl_cli.app.scenario_report import method_summary, rules_section, scenario_summary
from dwl_cli.experiments.stats import ERROR_BAR_LABELS, constant, describe, wilson, with_interval

FIGURE_FILES = {"weights": "fig3-weights.png", "performance": "fig4-performance.png",
                "evaluation": "fig5-evaluation.png", "relearn": "fig6-relearn.png"}


def _json(obj) -> str:
    return json.dumps(obj, indent=1, default=float)


def summarize(settings: dict, results: list[dict]) -> dict:
    """summary.json's content: the settings, the seeds, each seed's results, the claims across seeds and the
    rules' (and methods') scores per scenario."""
    paper = all("claims" in r for r in results)
    rules, scenarios = scenario_summary(results, settings.get("rules", ()))
    methods = method_summary(results, settings.get("methods") or ())
    return {"settings": settings, "seeds": [r["seed"] for r in results], "results": results,
            "statistics": across_seeds(results) if paper else {}, "rules": rules, "scenarios": scenarios,
            **({"methods": methods} if methods else {})}


def _fmt(vals: list[float], digits: int = 3, low: float = -math.inf, high: float = math.inf) -> str:
    """A mean, with its 95% interval across the values (seeds) kept inside [low, high] when there are several."""
    return with_interval(describe(vals, low, high), digits)


def _union(groups) -> list[str]:
    """Names of dicts across groups, in first-seen order."""
    return list(dict.fromkeys(d["name"] for g in groups for d in g))


def _seeds(res: list[dict]) -> str:
    s = [str(r["seed"]) for r in res]
    return f"seed {s[0]}" if len(s) == 1 else f"seeds {', '.join(s)} ({len(s)} seeds)"


def _yes(held) -> str:
    return "n/a" if held is None else "yes" if held else "no"


def _paired_table(diffs: dict, unit: str) -> list[str]:
    lines = [f"| measure | mean difference | 95% CI | paired t p | sign test p | better / tie / worse ({unit}) |",
             "|---|---|---|---|---|---|"]
    for k in MEASURES:
        d, n = diffs[k], DIGITS[k]
        ci = ("n/a" if d["ci_low"] is None else f"none: all {d['n']} equal" if constant(d)
              else f"[{d['ci_low']:+.{n}f}, {d['ci_high']:+.{n}f}]")
        t_p = "n/a" if d["t_p"] is None or constant(d) else f"{d['t_p']:.2g}"
        lines.append(f"| {LABELS[k]} | {d['mean']:+.{n}f} | {ci} | {t_p} | {d['sign_p']:.2g} | "
                     f"{d['wins']} / {d['ties']} / {d['losses']} |")
    return lines


def _claims_section(res: list[dict], st: dict) -> list[str]:
    k = len(res)
    lines = ["## The paper's claims", "",
             "How to read this: every claim is a test, not a count of signs. Within one seed the five test",
             "conditions drive the same test runs with the same noise (run i of every condition draws the same",
             "random numbers), so they are compared run by run (paired over the runs). Across seeds each seed gives",
             "one number per condition, and the seeds are compared pairwise (paired over seeds). [a, b] is a 95%",
             "confidence interval; p values are two-sided (paired t test, and the sign test, which only counts",
             "which of the pair was larger and leaves ties out). \"reward\" is the paper's one number per run:",
             "0.5 distance / track length + 0.5 mean speed / v_max, in [0, 1].", ""]
    if k == 1:
        lines += [f"From {_seeds(res)}, paired over its test runs.", "", "| claim | held | numbers |", "|---|---|---|"]
        lines += [f"| ({c['claim']}) {c['text']} | {_yes(c['held'])} | {c['numbers']} |" for c in res[0]["claims"]]
    else:
        lines += [f"From {_seeds(res)}: \"held\" is the test across seeds; \"per seed\" counts the seeds where the",
                  "same test over that seed's own runs held.", "",
                  "| claim | held | per seed | numbers across seeds |", "|---|---|---|---|"]
        for name in "abcd":
            s = st[name]
            lines.append(f"| ({name}) {s['text']} | {_yes(s['held'])} | {s['held_per_seed']} of {k} seeds | "
                         f"{_across_line(name, s)} |")
    return lines + [""] + _detail(res, st)


def _across_line(name: str, s: dict) -> str:
    if name == "a":
        if not s["testable"]:
            return "fewer than two sources in every seed: nothing to compare"
        return (f"reward {s['best']} - {s['worst']} {fmt_paired(s['best_minus_worst'], 'reward')}; "
                f"x{s['pairs']} pairs: p {s['t_p_adjusted']:.2g}")
    if name == "b":
        return f"reward learned - equal {fmt_paired(s['learned_minus_equal']['reward'], 'reward')}"
    if name == "c":
        if not s["testable"]:
            return "no single source completes in any seed: no best source to compare with"
        return (f"reward learned - best {fmt_paired(s['learned_minus_best']['reward'], 'reward')}; "
                f"margin -{s['margin']:.3f}; {s['seeds_used']} seeds")
    return (f"agreement {s['agreement']['mean']:.2f} vs chance {s['chance']['mean']:.2f}: "
            f"{fmt_paired(s['agreement_minus_chance'], 'success')}; beats chance in {s['beats_chance']} seeds, "
            f"significantly (p < 0.05) in {s['significant']}; weights separated in {s['separated']}")


def _detail(res: list[dict], st: dict) -> list[str]:
    k = len(res)
    over = f"{_seeds(res)}, paired over seeds" if k > 1 else f"{_seeds(res)}, paired over its test runs"
    lines = ["### (a) The single sources", ""]
    names = _union([c for c in r["evaluation"]["conditions"] if len(c["sources"]) == 1] for r in res)
    lines += [f"From {_seeds(res)}. Reward and success rate, mean [95% CI]"
              + (" over seeds." if k > 1 else " (success: Wilson interval over the runs)."), "",
              "| source | reward | success rate |", "|---|---|---|"]
    for n in names:
        cs = [c for r in res for c in r["evaluation"]["conditions"] if c["name"] == n]
        label = n if len(cs) == k else f"{n} ({len(cs)} of {k} seeds)"
        if len(cs) == 1:
            c = cs[0]
            r = describe([x["reward"] for x in c["per_run"]], 0.0, 1.0)
            lo, hi = wilson(round(c["success_rate"] * c["n"]), c["n"])
            rew = with_interval(r, 3)
            lines.append(f"| {label} | {rew} | {c['success_rate']:.2f} [{lo:.2f}, {hi:.2f}] |")
        else:
            lines.append(f"| {label} | {_fmt([mean_of(c, 'reward') for c in cs], 3, 0, 1)} | "
                         f"{_fmt([c['success_rate'] for c in cs], 2, 0, 1)} |")
    a = st["a"] if k > 1 else res[0]["claims"][0]["stats"]
    if a["testable"]:
        lines += ["", f"Best minus worst by reward ({a['best']} - {a['worst']}, {over}): "
                  f"{fmt_paired(a['best_minus_worst'], 'reward')}. The pair is picked by the data, so its p is "
                  f"multiplied by the number of pairs ({a['pairs']}, Bonferroni): p = {a['t_p_adjusted']:.2g}; "
                  f"the chance of a false alarm (sources equal, claim held) is at most {a['false_alarm']:.0%}."]
    b = st["b"]["learned_minus_equal"] if k > 1 else res[0]["claims"][1]["stats"]["learned_minus_equal"]
    lines += ["", "### (b) Learned minus equal weights", "", f"From {over}.", "", *_paired_table(b, "seeds" if k > 1 else "runs")]
    lines += _per_seed(res, 1, "learned - equal", "learned_minus_equal")
    lines += ["", "### (c) Learned weights minus the best single source", "",
              "The best single source is the one with the highest success rate, then reward, among the sources "
              "that complete at least one test run; a source that never completes is never \"best\". "
              f"Held if the 95% CI of learned - best in reward lies above -{MARGIN:.0%} of the best's reward.", ""]
    c = st["c"] if k > 1 else res[0]["claims"][2]["stats"]
    if c["testable"]:
        best = ", ".join(f"{r['seed']}: {b}" for r, b in zip(res, st["c"]["best_per_seed"])) if k > 1 else c["best"]
        flagged = [r["seed"] for r, f in zip(res, st["c"]["flagged_per_seed"]) if f] if k > 1 else []
        lines += [f"From {over}. Best source per seed: {best}."
                  + (f" Seeds {', '.join(map(str, flagged))}: no single source completes, left out." if flagged else "")
                  + ("" if k > 1 or not c["flagged"] else " No single source completes: compared with the best by "
                     "reward, flagged, and the claim is not held."), "",
                  *_paired_table(c["learned_minus_best"], "seeds" if k > 1 else "runs")]
    else:
        lines.append("No single source to compare with.")
    lines += _per_seed(res, 2, "learned - best", "learned_minus_best")
    return lines + ["", *_ranking(res, st)]


def _per_seed(res: list[dict], i: int, what: str, key: str) -> list[str]:
    if len(res) < 2:
        return []
    lines = ["", f"Per seed ({_seeds(res)}), reward {what}, paired over each seed's test runs:", "",
             "| seed | reward difference [95% CI] (p) | held |", "|---|---|---|"]
    for r in res:
        c = r["claims"][i]
        d = c["stats"].get(key)
        cell = "n/a" if d is None else fmt_paired(d["reward"], "reward")
        lines.append(f"| {r['seed']} | {cell} | {_yes(c['held'])} |")
    return lines


def _ranking(res: list[dict], st: dict) -> list[str]:
    lines = ["### (d) Consistency of the relearned weights", "",
             "Agreement: the share of relearning repeats whose ranking of the sources is the most common one. "
             "Chance: the agreement expected if every repeat ranked the sources at random (exact, for m sources "
             "and R repeats); p: the chance of an agreement at least this high at random. A ranking is only a "
             "ranking if adjacent weights are separated (their mean difference over the repeats is more than "
             "twice its standard error).", "", f"From {_seeds(res)}.", "",
             "| seed | ranking | agreement | chance (m, R) | p | mean weights | range | adjacent separated |",
             "|---|---|---|---|---|---|---|---|"]
    for r in res:
        s, rl = r["claims"][3]["stats"], r["relearn"]
        weights = ", ".join(f"{n} {m:.3f}" for n, m in zip(rl["sources"], rl["mean"]))
        adj = ", ".join(f"{a['higher']}>{a['lower']} {'yes' if a['separated'] else 'no'}" for a in s["spread"]["adjacent"])
        lines.append(f"| {r['seed']} | {'>'.join(rl['ranking'])} | {s['agreement']:.2f} | {s['chance']:.3f} "
                     f"({s['m']}, {s['repeats']}) | {s['p']:.2g} | {weights} | {s['spread']['range']:.3f} | {adj or 'n/a'} |")
    if len(res) > 1:
        d = st["d"]
        lines += ["", f"Across seeds: agreement beats chance in {d['beats_chance']} of {len(res)} seeds "
                  f"(p < 0.05 in {d['significant']}); agreement - chance {fmt_paired(d['agreement_minus_chance'], 'success')}."]
    return lines


def where_run(settings: dict) -> str:
    """The track, or the env with its expert, the scenarios ran in."""
    if "env" in settings:
        return f"env `{settings['env']}`, expert `{settings['expert']}`"
    return f"track `{settings['track']}`"


def report(summary: dict, fig_dir: str | None = None) -> str:
    """report.md: the claims with their tests, practice, evaluation and relearning tables, and the figures (in ``fig_dir``)."""
    res, st = summary["results"], summary["settings"]
    if not all("claims" in r for r in res):
        return "\n".join(["# dwl reproduce: which source to trust", "",
                           f"dwl {__version__}; {where_run(st)}; scenarios {', '.join(summary.get('scenarios', {}))}; "
                           f"{st['practice_runs']} practice runs per rule; {st.get('scenario_eval_runs', 10)} test runs "
                           f"per condition; {_seeds(res)}.", "", *rules_section(summary)]) + "\n"
    stats = summary.get("statistics") or across_seeds(res)
    k = len(res)
    ci = " (mean [95% CI] over seeds)" if k > 1 else ""
    length = min((r.get("track_length", math.inf) for r in res), default=math.inf)
    v_max = min((r.get("v_max", math.inf) for r in res), default=math.inf)
    lines = [
        "# dwl reproduce: Argall, Browning & Veloso (ICRA 2009), Section V", "",
        f"dwl {__version__}; track `{st['track']}`; demonstration by profile `{st['profile']}`; "
        f"{st['practice_runs']} practice runs; 5 conditions x {st['eval_runs']} test runs; relearning "
        f"{st['relearn_runs']} runs x {st['relearn_repeats']} repeats; update rule `{st['rule']}`; "
        f"{_seeds(res)}.", "",
        *_claims_section(res, stats), "",
        "## Practice (Figs. 3 and 4)", "", f"From {_seeds(res)}.", "",
        "| measure | first 5 practice runs | last 5 practice runs |", "|---|---|---|",
    ]
    for key, label, hi in (("distance", "distance m", length), ("mean_speed", "mean speed m/s", v_max)):
        first = [float(np.mean([p[key] for p in r["practice"][:5]])) for r in res]
        last = [float(np.mean([p[key] for p in r["practice"][-5:]])) for r in res]
        lines.append(f"| {label}{ci} | {_fmt(first, 3, 0, hi)} | {_fmt(last, 3, 0, hi)} |")
    intro = []
    for r in res:
        first_run = {}
        for i, p in enumerate(r["practice"], start=1):
            for name in p["new_points"]:
                first_run.setdefault(name, i)
        intro.append(", ".join(f"{n} at practice run {v}" for n, v in sorted(first_run.items(), key=lambda kv: (kv[1], kv[0]))) or "none")
    lines += ["", f"Sources introduced (seed {res[0]['seed']}): {intro[0]}. That advice (A) comes before confirmation (C) "
              "is a property of the scripted advisor, not a finding: it confirms a run only if the run succeeds with "
              "at least 25% of its steps close to the judge's actions (`confirm_min` in "
              "`dwl_cli/core/advice.py`, `scripted_advice`), while it advises on any bad stretch from the first run.", ""]
    lines += ["## Evaluation (Fig. 5)", "", f"From {_seeds(res)}.", "",
              f"| condition | success | distance m{ci} | var | mean speed m/s{ci} | var |", "|---|---|---|---|---|---|"]
    for name in _union(r["evaluation"]["conditions"] for r in res):
        cs = [c for r in res for c in r["evaluation"]["conditions"] if c["name"] == name]
        label = name if len(cs) == k else f"{name} ({len(cs)} of {k} seeds)"
        lines.append(f"| {label} | {_fmt([x['success_rate'] for x in cs], 2, 0, 1)} "
                     f"| {_fmt([x['distance']['mean'] for x in cs], 2, 0, length)} "
                     f"| {_fmt([x['distance']['var'] for x in cs], 4, 0)} | {_fmt([x['mean_speed']['mean'] for x in cs], 3, 0, v_max)} "
                     f"| {_fmt([x['mean_speed']['var'] for x in cs], 5, 0)} |")
    lines += ["", "## Relearned weights (Fig. 6)", "", f"From {_seeds(res)}.", "",
              f"| source | mean weight{ci} | variance over repeats |", "|---|---|---|"]
    for name in _union([{"name": n} for n in r["relearn"]["sources"]] for r in res):
        idx = [(r, r["relearn"]["sources"].index(name)) for r in res if name in r["relearn"]["sources"]]
        label = name if len(idx) == k else f"{name} ({len(idx)} of {k} seeds)"
        lines.append(f"| {label} | {_fmt([r['relearn']['mean'][i] for r, i in idx], 3, 0, 1)} "
                     f"| {_fmt([r['relearn']['var'][i] for r, i in idx], 4, 0)} |")
    lines += ["", *rules_section(summary)]
    bars = ERROR_BAR_LABELS[st.get("error_bars", "std")]
    lines += ["", "## Figures", "", f"Error bars: {bars}" + (f" (of seed {res[0]['seed']})." if k > 1 else "."), ""]
    if fig_dir is None:
        fig_dir = "" if k == 1 else f"seed-{res[0]['seed']}/"
    for figure, name in FIGURE_FILES.items():
        lines.append(f"![{figure}]({fig_dir}{name})")
    return "\n".join(lines) + "\n"
