"""Print the README's rule tables (issue 14) from `dwl reproduce --scenario all` outputs, one directory per track.

    for t in paper paper-mirrored chicane; do
        dwl reproduce --track $t --scenario all --seed 100 --seeds 10 --out heldout/$t --workers 2
    done
    python benchmarks/rules_table.py heldout/paper heldout/paper-mirrored heldout/chicane

The scores are recomputed from each summary.json's per-seed results with the code's own
statistics (:mod:`dwl_cli.app.scenario_report`), so a table always matches the code that prints it.
Intervals are 95% t intervals over the seeds, paired where learned and equal weights are compared.

* Per scenario: one row per track and rule: the rank correlation rho with the ground truth, worst
  lowest / best highest (chance 1/m), learned - equal reward in the rule's own selection, per step,
  and against the paper's policy with equal weights; the gap to the best single source; in the
  paper scenario the relearned ranking's agreement beside its chance level.
* The ground truth: each source alone, mean success / reward, best and worst in how many seeds.
* The targets of the recommended rule (issue 14, item 3), cell by cell.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from dwl_cli.app.scenario_report import scenario_summary
from dwl_cli.core.rules import RECOMMENDED


def ci(d: dict | None, digits: int = 3) -> str:
    if d is None:
        return "-"
    if d.get("ci_low") is None:
        return f"{d['mean']:+.{digits}f}"
    return f"{d['mean']:+.{digits}f} [{d['ci_low']:+.{digits}f}, {d['ci_high']:+.{digits}f}]"


def seeds_label(seeds: list[int]) -> str:
    return f"{seeds[0]}-{seeds[-1]}" if seeds == list(range(seeds[0], seeds[-1] + 1)) else ",".join(map(str, seeds))


def load(dirs: list[str]) -> list[tuple[str, dict, dict, list[int]]]:
    out = []
    for d in dirs:
        s = json.loads((Path(d) / "summary.json").read_text())
        rules, scenarios = scenario_summary(s["results"], s["settings"]["rules"])
        out.append((s["settings"]["track"], rules, scenarios, s["seeds"]))
    return out


def rule_rows(loaded) -> list[str]:
    lines = []
    names = list(dict.fromkeys(sc for _, _, scs, _ in loaded for sc in scs))
    for sc in names:
        paper = sc == "paper"
        lines += ["", f"**{sc}**", "",
                  "| track | seeds | rule | select | rho | worst lowest | best highest | learned - equal reward (own) "
                  "| learned - equal success (own) | gap | learned - equal reward (per step) | learned (own) - equal "
                  "(per step) reward |" + (" agreement (chance) |" if paper else ""),
                  "|---|---|---|---|---|---|---|---|---|---|---|---|" + ("---|" if paper else "")]
        for track, rules, scs, seeds in loaded:
            if sc not in scs:
                continue
            for rule, by in rules.items():
                st = by.get(sc)
                if st is None:
                    continue
                n = st["n_seeds"]
                row = (f"| {track} | {seeds_label(scs[sc]['seeds'])} | {rule} | {st['select']} | {st['rho']['mean']:.2f} "
                       f"| {st['worst_lowest']}/{n} | {st['best_highest']}/{n} | {ci(st['d_reward'])} "
                       f"| {ci(st['d_success'], 2)} | {st['gap']['mean']:.3f} | {ci(st.get('d_reward_step'))} "
                       f"| {ci(st.get('d_reward_vs_step_equal'))} |")
                if paper:
                    ag = st["ranking_agreement"]
                    span = "" if ag["ci_low"] is None else f" [{ag['ci_low']:.2f}, {ag['ci_high']:.2f}]"
                    row += f" {ag['mean']:.2f}{span} ({st['chance']:.3f}) |"
                lines.append(row)
    return lines


def truth_rows(loaded) -> list[str]:
    lines = ["", "| scenario | track | source: success / reward (best in, worst in) |", "|---|---|---|"]
    for track, _, scs, _ in loaded:
        for sc, info in scs.items():
            cells = []
            for name, g in info["ground_truth"].items():
                extra = "" if g["best_in"] is None else f" ({g['best_in']}, {g['worst_in']})"
                cells.append(f"{name} {g['success_rate']:.2f} / {g['reward']:.3f}{extra}")
            lines.append(f"| {sc} | {track} | {'; '.join(cells)} |")
    return lines


def target_rows(loaded) -> list[str]:
    lines = ["", f"Targets of `{RECOMMENDED}` (issue 14, item 3):", ""]
    for track, rules, scs, _ in loaded:
        by = rules.get(RECOMMENDED, {})
        for sc in ("teachers", "corrupted"):
            st = by.get(sc)
            if st is None:
                continue
            n = st["n_seeds"]
            checks = {"worst lowest >= 9/10": st["worst_lowest"] >= 0.9 * n, "rho >= 0.8": st["rho"]["mean"] >= 0.8,
                      "learned - equal CI > 0 (own)": (st["d_reward"]["ci_low"] or 0) > 0,
                      "within 5% of the best": st["gap"]["mean"] <= 0.05}
            lines.append(f"- {sc} / {track}: " + "; ".join(f"{k}: {'yes' if v else 'NO'}" for k, v in checks.items()))
        st = by.get("paper")
        if st is not None:
            d = st["agreement_minus_chance"]
            lines.append(f"- paper / {track}: agreement {st['ranking_agreement']['mean']:.2f} vs chance {st['chance']:.3f}; "
                         f"agreement - chance {ci(d, 2)}: {'yes' if (d['ci_low'] or 0) > 0 else 'NO'}")
    return lines


def main(argv: list[str]) -> None:
    if not argv:
        sys.exit(__doc__)
    loaded = load(argv)
    print("\n".join([*rule_rows(loaded), *truth_rows(loaded), *target_rows(loaded)]))


if __name__ == "__main__":
    main(sys.argv[1:])
