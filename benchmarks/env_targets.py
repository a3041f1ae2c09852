"""The targets of `dwl reproduce --env` runs, per env and scenario, from their summary.json files.

    python benchmarks/env_targets.py held-pendulum/summary.json held-lunar/summary.json ... [--rule softmax-mean]

Per scenario, for the rule (default the recommended one):
* worst lowest: seeds where the worst source alone ends with the lowest weight (target >= 90% of seeds);
* vs paper: its learned weights, deployed in its own selection and sampled, minus the paper's policy (equal
  weights, a source per step), paired over seeds, mean [95% CI] (target: CI above 0 where sources differ);
* gap: (best source alone - the rule) / best source alone, mean [95% CI] over seeds (target <= 0.05);
* sources differ: the best minus the worst source alone, paired over seeds, mean [95% CI];
* methods: the weighting methods in the same table (every one of `dwl weigh`'s, or skipped with why),
  and the best non-oracle row's reward beside the rule's.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dwl_cli.experiments.stats import describe, paired, with_interval
from dwl_cli.experiments.weighing import METHODS


def targets(summary: dict, rule: str) -> list[dict]:
    """One row per scenario of one summary.json."""
    rows = []
    env = summary["settings"].get("env", summary["settings"].get("track"))
    for sc, st in summary["rules"].get(rule, {}).items():
        per_seed = [r["scenarios"][sc] for r in summary["results"] if sc in r.get("scenarios", {})]
        n = st["n_seeds"]
        best = [max(s["ground_truth"]["single"].values(), key=lambda g: (g["success_rate"], g["reward"]))["reward"]
                for s in per_seed]
        worst = [s["ground_truth"]["single"][s["ground_truth"]["ranking"][-1]]["reward"] for s in per_seed]
        mine = [s["rules"][rule]["learned"]["reward"] for s in per_seed]
        methods = summary.get("methods", {})
        present = [m for m in METHODS if sc in methods.get(m, {})]
        others = {m: methods[m][sc]["deployed_sampled"]["reward"]["mean"] for m in present
                  if "deployed_sampled" in methods[m][sc] and not methods[m][sc].get("oracle")}
        top = max(others, key=others.get) if others else None
        vs = st["deployed_sampled"]["vs_step_equal"]
        rows.append({"env": env, "scenario": sc, "seeds": n,
                     "worst_lowest": f"{st['worst_lowest']}/{n}", "worst_lowest_ok": st["worst_lowest"] >= 0.9 * n,
                     "vs_paper": with_interval(vs, 3, signed=True), "vs_paper_ok": (vs["ci_low"] or 0) > 0,
                     "gap": with_interval(describe([(b - x) / b for b, x in zip(best, mine)]), 3),
                     "gap_ok": describe([(b - x) / b for b, x in zip(best, mine)])["mean"] <= 0.05,
                     "differ": with_interval(paired(best, worst, 1.0).as_dict(), 3, signed=True),
                     "rule_reward": round(describe(mine)["mean"], 3),
                     "best_method": f"{top} {others[top]:.3f}" if top else "-",
                     "methods": f"{len(present)}/{len(METHODS)}"})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("summaries", nargs="+", type=Path)
    ap.add_argument("--rule", default="softmax-mean")
    args = ap.parse_args()
    rows = [row for p in args.summaries for row in targets(json.loads(p.read_text()), args.rule)]
    head = ["env", "scenario", "seeds", "worst_lowest", "vs_paper", "gap", "differ", "rule_reward", "best_method",
            "methods"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for r in rows:
        marks = {k: f"{r[k]} {'yes' if r[k + '_ok'] else 'NO'}" for k in ("worst_lowest", "vs_paper", "gap")}
        print("| " + " | ".join(str(marks.get(k, r[k])) for k in head) + " |")


if __name__ == "__main__":
    main()
