"""summary.json's ``rules`` and ``scenarios``, and report.md's tables of them (`dwl reproduce --scenario`).

* ``rules.<name>.<scenario>``: the rule's scores over the seeds (:func:`dwl_cli.app.scenarios.rule_statistics`):
  rank correlation with the ground truth, worst lowest / best highest (with the chance level 1/m), learned
  minus equal weights in reward and success (paired over seeds, 95% CI), the gap to the best single
  source; in ``paper`` also the relearned ranking's agreement beside its chance level.
* ``scenarios.<scenario>``: its seeds and ground truth (each source alone, mean over seeds, best / worst in n seeds).
* ``methods.<name>.<scenario>`` (`--methods`, issue 19): each weighting method's scores, the same as a rule's, and
  its cost; the rules' rows then carry their cost too (:mod:`dwl_cli.core.comparison`).
"""

from __future__ import annotations

from typing import Sequence

from dwl_cli.app.scenarios import ground_truth_table, rule_statistics
from dwl_cli.core.benchmark import SCENARIOS
from dwl_cli.core.stats import count_text, with_interval

SCENARIO_TEXT = {
    "paper": "the reproduction's store per seed (T demonstration, C and A from 23 practice runs); each rule relearns "
             "the weights from equal ones on the same final data (Fig. 6), and its mean relearned weights are scored",
    "teachers": "one scripted demonstration by each teacher profile, each its own source; each rule practises from "
                "equal weights with no advisor",
    "corrupted": "G, a good teacher's demonstration, and X, a copy with the turn sign flipped on 20% of its "
                 "15-step blocks; each rule practises from equal weights with no advisor",
}


def method_summary(results: Sequence[dict], methods: Sequence[str]) -> dict:
    """summary.json's ``methods``: per method and scenario, :func:`dwl_cli.app.scenarios.rule_statistics` of its
    per-seed scores (or why it was skipped)."""
    present = {k for r in results for k in r.get("scenarios", {})}
    by_method: dict[str, dict] = {m: {} for m in methods}
    for sc in (sc for sc in SCENARIOS if sc in present):
        per_seed = [r["scenarios"][sc] for r in results if sc in r.get("scenarios", {})]
        for name, st in rule_statistics(per_seed, methods, "methods").items():
            by_method[name][sc] = st
    return {k: v for k, v in by_method.items() if v}


def scenario_summary(results: Sequence[dict], rules: Sequence[str]) -> tuple[dict, dict]:
    """(``rules``, ``scenarios``) of summary.json from the seeds' ``scenarios`` results."""
    present = {k for r in results for k in r.get("scenarios", {})}
    names = [sc for sc in SCENARIOS if sc in present]  # in their own order (a merged shard's keys come sorted)
    by_rule: dict[str, dict] = {rule: {} for rule in rules}
    scenarios = {}
    for sc in names:
        per_seed = [r["scenarios"][sc] for r in results if sc in r.get("scenarios", {})]
        scenarios[sc] = {"seeds": [p["seed"] for p in per_seed], "ground_truth": ground_truth_table(per_seed)}
        for rule, st in rule_statistics(per_seed, rules).items():
            by_rule[rule][sc] = st
    return {k: v for k, v in by_rule.items() if v}, scenarios


def _ci(d: dict, digits: int = 3) -> str:
    return with_interval(d, digits, signed=True)


def _mean_ci(d: dict, digits: int = 2) -> str:
    return with_interval(d, digits)


def cost_cells(st: dict) -> tuple[str, str]:
    """(runs, seconds) cells: a method's evaluation runs (an oracle's are the test runs), a rule's practice runs."""
    c = st.get("cost")
    if c is None:
        return "-", "-"
    runs = f"{c['evaluation_runs']:.0f}"
    if c["practice_runs"]:
        runs += f" (+{c['practice_runs']:.0f} {c['runs_are']})"
    elif st.get("oracle"):
        runs += " (the test runs)"
    return runs, "-" if c.get("seconds") is None else f"{c['seconds']:.2f}"


def rules_section(summary: dict) -> list[str]:
    """report.md's "Which source to trust" section: per scenario, the ground truth and one row per rule (and, with
    `--methods`, per weighting method, with every row's cost)."""
    rules, scenarios = summary.get("rules", {}), summary.get("scenarios", {})
    methods = summary.get("methods", {})
    if not scenarios:
        return []
    lines = ["## Which source to trust: the rules on scenarios with a known answer", "",
             "Ground truth: each source alone, ranked by success rate, then mean reward, on the same seeds. "
             "rho: Spearman correlation of the final weights with that ranking (for two sources, +1 when the "
             "better source has the larger weight); chance level 0. Worst lowest / best highest: seeds where the "
             "worst source ends with the lowest weight / the best with the highest, with the Wilson 95% interval of the "
             "rate; chance 1/m of the seeds. A value that is the same in every seed is given with its count, not an interval. "
             "Learned - equal: the learned weights against equal weights, both executed in the rule's own source "
             "selection without exploration, paired over seeds (95% t CI); per step: both per step (Eq. 6); "
             "vs the paper's policy: the learned weights in the rule's own selection against equal weights per step. "
             "Gap: the shortfall of the learned weights' reward from the best single source's, as a fraction.", ""]
    if methods:
        lines += ["Weighting methods (`--methods`, dwl_cli/core/weighing): each method's weights for the same sources, "
                  "executed per step on the same test runs. Evaluation runs: the executions a method spends on its own "
                  "estimates, per seed (an oracle's are the test runs it is scored on); a rule spends none, and learns "
                  "from the practice or relearning runs in brackets. Seconds: per seed, a method's arithmetic plus its "
                  "runs at the batch's mean time per run (they differ between machines and batchings).", ""]
    for sc, info in scenarios.items():
        seeds = info["seeds"]
        span = f"seed {seeds[0]}" if len(seeds) == 1 else f"seeds {seeds[0]}-{seeds[-1]} ({len(seeds)} seeds)"
        lines += [f"### Scenario `{sc}`", "", f"{SCENARIO_TEXT.get(sc, sc)}. From {span}.", "",
                  "| source alone | success | reward | best in | worst in |", "|---|---|---|---|---|"]
        for name, g in info["ground_truth"].items():
            best = "-" if g["best_in"] is None else f"{g['best_in']}/{g['seeds']}"
            worst = "-" if g["worst_in"] is None else f"{g['worst_in']}/{g['seeds']}"
            lines.append(f"| {name} | {g['success_rate']:.2f} | {g['reward']:.3f} | {best} | {worst} |")
        paper = sc == "paper"
        costed = any(sc in by for by in methods.values())
        head = ("| rule | selection | rho [95% CI] | worst lowest | best highest | learned - equal reward | "
                "learned - equal success | gap | learned - equal reward, per step | learned - equal reward, vs the paper's policy |")
        lines += ["", head + (" ranking agreement (chance) |" if paper else "") + (" evaluation runs | seconds |" if costed else ""),
                  "|---|---|---|---|---|---|---|---|---|---|" + ("---|" if paper else "") + ("---|---|" if costed else "")]
        rows = [(f"`{r}`", by[sc]) for r, by in rules.items() if sc in by]
        rows += [(f"`{m}`" + (" (oracle)" if by[sc].get("oracle") else ""), by[sc]) for m, by in methods.items() if sc in by]
        for label, st in rows:
            if "skipped" in st:
                lines.append(f"| {label} | skipped: {st['skipped']} |" + " |" * (8 + paper + 2 * costed))
                continue
            n, chance = st["n_seeds"], st["chance_lowest"]
            step = _ci(st["d_reward_step"]) if "d_reward_step" in st else "-"
            vs = _ci(st["d_reward_vs_step_equal"]) if "d_reward_vs_step_equal" in st else "-"
            row = (f"| {label} | {st['select']} | {_mean_ci(st['rho'])} | {count_text(st['worst_lowest'], n)} (chance "
                   f"{chance:.2f}) | {count_text(st['best_highest'], n)} | {_ci(st['d_reward'])} | {_ci(st['d_success'], 2)} "
                   f"| {st['gap']['mean']:.3f} | {step} | {vs} |")
            if paper:
                row += (f" {_mean_ci(st['ranking_agreement'])} ({st['chance']:.3f}) |" if "ranking_agreement" in st else " - |")
            if costed:
                row += " {} | {} |".format(*cost_cells(st))
            lines.append(row)
        lines.append("")
    return lines
