"""Print the README's "How DWL compares" tables (issue 19) from `dwl reproduce --scenario all --methods all`
outputs, one directory per track.

    for t in paper paper-mirrored chicane; do
        dwl reproduce --track $t --scenario all --methods all --seed 100 --seeds 20 --out heldout/$t
    done
    python benchmarks/methods_table.py heldout/paper heldout/paper-mirrored heldout/chicane

Everything is recomputed from each summary.json's per-seed results with the code's own statistics
(:func:`dwl_cli.app.scenarios.rule_statistics`, :func:`dwl_cli.experiments.stats.paired`), so a table always matches
the code that prints it.  Per scenario and track, one row per DWL rule shown (``ROWS_RULES``) and per
weighting method:

* rho (mean over seeds; chance 0), worst lowest / best highest in n seeds (chance n/m);
* vs the paper's policy: the row's weights, deployed its own way (a rule in its own selection, a method
  per step), minus equal weights per step, in reward and success, paired over seeds (95% t CI);
* vs ``softmax-mean``: the row's reward minus the recommended rule's, paired over seeds (95% t CI);
* gap: the shortfall from the best single source's reward, as a fraction;
* cost: evaluation runs of its own per seed (the oracle's are the test runs) and practice / relearning
  runs; seconds per seed (timed; they vary with the machine and its load).

Then a summary per row over the nine (scenario, track) cells.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from rules_table import ci, seeds_label  # benchmarks/ is on sys.path when a script of it runs

from dwl_cli.app.scenario_report import cost_cells
from dwl_cli.app.scenarios import rule_statistics
from dwl_cli.experiments.benchmark import SCENARIOS
from dwl_cli.core.rules import RECOMMENDED
from dwl_cli.experiments.stats import paired

ROWS_RULES = ("paper", RECOMMENDED, "exp3-task")
"""The DWL rules shown beside the methods: the paper's, the recommended one and the runner-up."""


def load(dirs: list[str]) -> list[tuple[str, dict]]:
    return [(json.loads((Path(d) / "summary.json").read_text())["settings"]["track"],
             json.loads((Path(d) / "summary.json").read_text())) for d in dirs]


def rows_of(summary: dict, sc: str) -> list[tuple[str, str, dict, list[dict]]]:
    """(name, group, statistics, per-seed rows) of every rule shown and every method, in scenario ``sc``."""
    per_seed = [r["scenarios"][sc] for r in summary["results"] if sc in r.get("scenarios", {})]
    out = []
    rules = [r for r in ROWS_RULES if r in summary["settings"]["rules"]]
    for group, names in (("rules", rules), ("methods", summary["settings"].get("methods") or ())):
        stats = rule_statistics(per_seed, names, group)
        for n in names:
            if n in stats:
                out.append((n, group, stats[n], [s[group].get(n, {}) for s in per_seed]))
    return out


def versus(rows: list[dict], ref: list[dict]) -> dict | None:
    pairs = [(a["learned"]["reward"], b["learned"]["reward"]) for a, b in zip(rows, ref)
             if "learned" in a and "learned" in b]
    if not pairs:
        return None
    return paired([p[0] for p in pairs], [p[1] for p in pairs], 1.0).as_dict()


def tables(loaded: list[tuple[str, dict]]) -> tuple[list[str], dict]:
    lines, cells = [], {}
    for sc in SCENARIOS:
        present = [(t, s) for t, s in loaded if sc in s.get("scenarios", {})]
        if not present:
            continue
        m = min(len(r["scenarios"][sc]["sources"]) for _, s in present for r in s["results"])
        lines += ["", f"*Scenario `{sc}`* (chance: rho 0, worst lowest / best highest 1/{m} of the seeds):", "",
                  "| track | seeds | rule or method | rho | worst lowest | best highest | vs the paper's policy: reward "
                  "| success | vs softmax-mean: reward | gap | evaluation runs | seconds |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for track, s in present:
            rows = rows_of(s, sc)
            ref = next((r for n, g, _, r in rows if g == "rules" and n == RECOMMENDED), None)
            seeds = s["scenarios"][sc]["seeds"]
            span = seeds_label(seeds)
            for name, group, st, per in rows:
                label = f"`{name}`" + (" (DWL rule)" if group == "rules" else "") + (" (oracle)" if st.get("oracle") else "")
                if "skipped" in st:
                    lines.append(f"| {track} | {span} | {label} | skipped: {st['skipped']} |" + " |" * 8)
                    continue
                n = st["n_seeds"]
                vs = versus(per, ref) if ref is not None and name != RECOMMENDED else None
                runs, secs = cost_cells(st)
                lines.append(f"| {track} | {span} | {label} | {st['rho']['mean']:.2f} | {st['worst_lowest']}/{n} "
                             f"| {st['best_highest']}/{n} | {ci(st.get('d_reward_vs_step_equal'))} "
                             f"| {ci(st.get('d_success_vs_step_equal'), 2)} | {ci(vs) if vs else '-'} "
                             f"| {st['gap']['mean']:.3f} | {runs} | {secs} |")
                cells.setdefault(name, []).append((sc, track, st, vs))
    return lines, cells


def summary_rows(cells: dict) -> list[str]:
    lines = ["", "Over the (scenario, track) cells:", "",
             "| rule or method | cells | mean rho | worst lowest (all seeds) | reward vs the paper's policy: CI above / below 0 "
             "| reward vs softmax-mean: CI above / below 0 | mean gap | evaluation runs per seed |",
             "|---|---|---|---|---|---|---|---|"]
    for name, got in cells.items():
        n = len(got)
        wl = sum(st["worst_lowest"] for _, _, st, _ in got)
        seeds = sum(st["n_seeds"] for _, _, st, _ in got)
        d = [st.get("d_reward_vs_step_equal") for _, _, st, _ in got]
        up = sum(1 for x in d if x and (x.get("ci_low") or 0) > 0)
        down = sum(1 for x in d if x and (x.get("ci_high") or 0) < 0)
        vs = [v for _, _, _, v in got if v]
        vup = sum(1 for x in vs if (x.get("ci_low") or 0) > 0)
        vdown = sum(1 for x in vs if (x.get("ci_high") or 0) < 0)
        runs = [st["cost"]["evaluation_runs"] for _, _, st, _ in got if st.get("cost")]
        rr = f"{min(runs):.0f}-{max(runs):.0f}" if runs and min(runs) != max(runs) else (f"{runs[0]:.0f}" if runs else "-")
        lines.append(f"| `{name}` | {n} | {np.mean([st['rho']['mean'] for _, _, st, _ in got]):.2f} | {wl}/{seeds} "
                     f"| {up} / {down} | {f'{vup} / {vdown}' if vs else '-'} "
                     f"| {np.mean([st['gap']['mean'] for _, _, st, _ in got]):.3f} | {rr} |")
    return lines


def main(argv: list[str]) -> None:
    if not argv:
        sys.exit(__doc__)
    lines, cells = tables(load(argv))
    print("\n".join([*lines, *summary_rows(cells)]))


if __name__ == "__main__":
    main(sys.argv[1:])
