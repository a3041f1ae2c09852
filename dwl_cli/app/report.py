"""report.md and summary.json of `dwl reproduce`: the claims' tables, with means and 95% intervals across seeds.
"""

from __future__ import annotations

import json

import numpy as np

from dwl_cli import __version__
from dwl_cli.core.stats import mean_ci

FIGURE_FILES = {"weights": "fig3-weights.png", "performance": "fig4-performance.png",
                "evaluation": "fig5-evaluation.png", "relearn": "fig6-relearn.png"}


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
        intro.append(", ".join(f"{n} at run {v}" for n, v in sorted(first_run.items(), key=lambda kv: (kv[1], kv[0]))) or "none")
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
