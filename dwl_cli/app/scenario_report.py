"""summary.json's ``rules``, ``scenarios`` and ``methods`` (per name and scenario: scores over the seeds), and
report.md's tables of them."""

from __future__ import annotations

from typing import Sequence

from dwl_cli.app.scenarios import ground_truth_table, rule_statistics
from dwl_cli.experiments.benchmark import SCENARIOS
from dwl_cli.experiments.stats import count_text, with_interval

SCENARIO_TEXT = {
    "paper": "the reproduction's store per seed (T demonstration, C and A from 23 practice runs); each rule relearns "
             "the weights from equal ones on the same final data (Fig. 6), and its mean relearned weights are scored",
    "teachers": "one scripted demonstration by each teacher profile (its first run that completes the track), each its "
                "own source; each rule practises from equal weights with no advisor",
    "corrupted": "G, a good teacher's demonstration, and X, a copy with the turn sign flipped on 20% of its "
                 "15-step blocks; each rule practises from equal weights with no advisor",
    "regional": "X, a good teacher's demonstration with the turn sign flipped wherever the centre ray meets the left "
                "border first, and S, the same demonstration clean at 0.75 of its speed; each rule practises from equal "
                "weights with no advisor",
    "complement": "A and B, copies of a good teacher's demonstration, A with the turn sign flipped where the centre ray "
                  "meets the right border first and B everywhere else: neither is clean, a mixture by place is",
}


ENV_SCENARIO_TEXT = {
    "teachers": "the env's expert and graded copies of it (Gaussian action noise; a lag), each demonstrating its own "
                "episodes as its own source (summary.json's settings.graded); each rule practises from equal weights "
                "with no advisor",
    "corrupted": "G, the expert's episodes, and X, a copy with the action mirrored (a -> low + high - a) on 20% of its "
                 "15-step blocks; each rule practises from equal weights with no advisor",
    "regional": "X, the expert's episodes with the action mirrored wherever one observation dimension "
                "(settings.region_dim) is above its median, and S, the same episodes clean with the action at 0.75 of "
                "its distance from the action space's centre; each rule practises from equal weights with no advisor",
    "complement": "A and B, copies of the expert's episodes, A mirrored where the region dimension is above its median "
                  "and B everywhere else: neither is clean, a mixture by place is",
}


def _per_scenario(results: Sequence[dict]) -> dict[str, list[dict]]:
    """Per scenario present, in :data:`SCENARIOS`' order (a merged shard's keys come sorted): its per-seed results."""
    present = {k for r in results for k in r.get("scenarios", {})}
    return {sc: [r["scenarios"][sc] for r in results if sc in r.get("scenarios", {})] for sc in SCENARIOS if sc in present}


def _by_name(results: Sequence[dict], names: Sequence[str], group: str) -> dict:
    """Per name of ``group`` (rules or methods) and scenario: its statistics (or why it was skipped)."""
    by_name: dict[str, dict] = {n: {} for n in names}
    for sc, per_seed in _per_scenario(results).items():
        for name, st in rule_statistics(per_seed, names, group).items():
            by_name[name][sc] = st
    return {k: v for k, v in by_name.items() if v}


def method_summary(results: Sequence[dict], methods: Sequence[str]) -> dict:
    """summary.json's ``methods``: per method and scenario, its statistics (or why it was skipped)."""
    return _by_name(results, methods, "methods")


def scenario_summary(results: Sequence[dict], rules: Sequence[str]) -> tuple[dict, dict]:
    """(``rules``, ``scenarios``) of summary.json from the seeds' ``scenarios`` results."""
    scenarios = {sc: {"seeds": [p["seed"] for p in per_seed], "ground_truth": ground_truth_table(per_seed)}
                 for sc, per_seed in _per_scenario(results).items()}
    return _by_name(results, rules, "rules"), scenarios


def cost_cells(st: dict) -> tuple[str, str]:
    """(runs, seconds) cells: a method's evaluation runs, a rule's practice runs."""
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
    """report.md's "Which source to trust" section: per scenario, the ground truth and a row per rule and method."""
    rules, scenarios = summary.get("rules", {}), summary.get("scenarios", {})
    methods = summary.get("methods", {})
    if not scenarios:
        return []
    lines = ["## Which source to trust: the rules on scenarios with a known answer", "",
             "Ground truth: each source alone on every seed's test runs, ranked by success rate, then mean reward; its "
             "success carries the Wilson 95% interval over all its runs, its reward the 95% t interval over seeds. "
             "The primary baseline is the paper's own policy: equal weights, a source drawn at every step (Eq. 6). "
             "Each row's learned weights are executed in its own source selection, sampled (each draw from p) and greedy "
             "(the most probable source at each draw), and compared with that baseline, paired over seeds (95% t CI). "
             "TOST: the p of the two one-sided tests that the difference lies within +-0.005; only below 0.05 is a row "
             "said to do the same as the baseline. rho: Spearman correlation of the final weights with the ranking "
             "(for two sources +1, 0 or -1), given as the seeds at each value; chance 0. Worst lowest / best highest: "
             "seeds where the worst source ends with the lowest weight / the best with the highest, with the Wilson 95% "
             "interval; chance 1/m. A value that is the same in every seed is given as its count, not an interval.", ""]
    if methods:
        lines += ["Weighting methods (`--methods`, dwl_cli/experiments/weighing): each method's weights for the same sources, "
                  "executed per step on the same test runs. Evaluation runs: the executions a method spends on its own "
                  "estimates, per seed (an oracle's are the test runs it is scored on); a rule spends none, and learns "
                  "from the practice or relearning runs in brackets. Seconds: per seed, a method's arithmetic plus its "
                  "runs at the batch's mean time per run (they differ between machines and batchings).", ""]
    for sc, info in scenarios.items():
        seeds = info["seeds"]
        span = f"seed {seeds[0]}" if len(seeds) == 1 else f"seeds {seeds[0]}-{seeds[-1]} ({len(seeds)} seeds)"
        text = (ENV_SCENARIO_TEXT if "env" in summary.get("settings", {}) else SCENARIO_TEXT).get(sc, sc)
        lines += [f"### Scenario `{sc}`", "", f"{text}. From {span}.", "",
                  "| source alone | success | reward | best in | worst in |", "|---|---|---|---|---|"]
        for name, g in info["ground_truth"].items():
            best = "-" if g["best_in"] is None else f"{g['best_in']}/{g['seeds']}"
            worst = "-" if g["worst_in"] is None else f"{g['worst_in']}/{g['seeds']}"
            succ = (count_text(g["successes"], g["runs"]) if g.get("runs") else f"{g['success_rate']:.2f}")
            reward = with_interval(g["reward_ci"], 3) if "reward_ci" in g else f"{g['reward']:.3f}"
            lines.append(f"| {name} | {succ} | {reward} | {best} | {worst} |")
        paper = sc == "paper"
        costed = any(sc in by for by in methods.values())
        rows = [(f"`{r}`", by[sc]) for r, by in rules.items() if sc in by]
        rows += [(f"`{m}`" + (" (oracle)" if by[sc].get("oracle") else ""), by[sc]) for m, by in methods.items() if sc in by]
        base = next((st["equal_step"] for _, st in rows if "equal_step" in st), None)
        if base is not None:
            lines += ["", f"Equal weights per step (the primary baseline): reward {with_interval(base['reward'], 3)}, "
                          f"success {with_interval(base['success'], 2)}."]
        head = ("| row | selection | reward, sampled | - baseline | TOST p | reward, greedy | - baseline | "
                "success sampled / greedy | rho (seeds) | worst lowest | best highest |")
        lines += ["", head + (" ranking agreement (chance) |" if paper else "") + (" evaluation runs | seconds |" if costed else ""),
                  "|---|---|---|---|---|---|---|---|---|---|---|" + ("---|" if paper else "") + ("---|---|" if costed else "")]
        for label, st in rows:
            if "skipped" in st:
                lines.append(f"| {label} | skipped: {st['skipped']} |" + " |" * (9 + paper + 2 * costed))
                continue
            n, chance = st["n_seeds"], st["chance_lowest"]
            cells = [label, st["select"]]
            for name in ("sampled", "greedy"):
                d = st.get(f"deployed_{name}")
                cells += ([with_interval(d["reward"], 3), with_interval(d["vs_step_equal"], 3, signed=True)]
                          if d else ["-", "-"])
                if name == "sampled":
                    cells.append(f"{d['tost_p']:.3f}" if d else "-")
            ds, dg = st.get("deployed_sampled"), st.get("deployed_greedy")
            cells.append(f"{ds['success']['mean']:.2f} / {dg['success']['mean']:.2f}" if ds and dg else "-")
            cells.append(", ".join(f"{v}: {k}" for v, k in st.get("rho_values", {}).items()) or "-")
            cells += [f"{count_text(st['worst_lowest'], n)} (chance {chance:.2f})", count_text(st["best_highest"], n)]
            row = "| " + " | ".join(cells) + " |"
            if paper:
                row += (f" {with_interval(st['ranking_agreement'], 2)} ({st['chance']:.3f}) |" if "ranking_agreement" in st else " - |")
            if costed:
                row += " {} | {} |".format(*cost_cells(st))
            lines.append(row)
        lines.append("")
    return lines
