"""Issue 28's comparison: every row against the paper's per-step equal-weight policy, per track and scenario.

    python benchmarks/trust_by_place.py --seeds 10-29 --out /tmp/tbp            # the held-out table
    python benchmarks/trust_by_place.py --seeds 10-29 --practice-runs 5 --tracks paper --out /tmp/tbp5
    python benchmarks/trust_by_place.py --seeds 10-29 --tracks paper --alt-utility --out /tmp/tbpu
    python benchmarks/trust_by_place.py --seeds 10-19 --tracks paper --rules local --local 10,100,0.1,0.2 --out /tmp/s1

``--alt-utility``: the rules learn from success alone (u = 1[success]; local's credit from failures alone),
not the reward the ground truth ranks by.  ``--local HOLD,ETA,GAMMA,H`` / ``--softmax ETA,GAMMA``: other
parameters for those rules (the sensitivity study).  ``--curves FILE``: the learning curves as a figure.

Rows: the rules paper, softmax-mean, exp3-task, local, explore-commit (each practising 23 runs from equal
weights in its own selection) and the method leave-one-out (static weights, per step).  Each is deployed
sampled (its own selection, gamma 0) and greedy (the most probable source at each draw); the primary
comparator is equal weights per step.  Differences are paired over seeds (95% t interval); a difference
said to be "none" must pass a TOST at the stated margin.  Every seed's results are saved as JSON in --out.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from dwl_cli.app.scenarios import Compared, ScenarioSources, run_scenario
from dwl_cli.experiments.benchmark import Scoring
from dwl_cli.core.models import RobotConfig
from dwl_cli.core.practice import Update
from dwl_cli.core.selection import SourceSelection
from dwl_cli.experiments.stats import count_text, paired, tost
from dwl_cli.core.domain import RacetrackDomain
from dwl_cli.core.track import Track
from dwl_cli.experiments.weighing import METHODS
from dwl_cli.files.loaders import load_profile, load_track

RULES = ["paper", "softmax-mean", "exp3-task", "local", "explore-commit"]
SCENARIOS = ("teachers", "corrupted", "regional", "complement")
MARGIN = 0.005
NEW = "local"
"""The rule every other row is compared with, paired over seeds."""


def seeds_of(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def table(per_seed: list[dict], scenario: str, track: str) -> str:
    eq = [s["ground_truth"]["equal"]["step"]["reward"] for s in per_seed]
    eq_succ = [s["ground_truth"]["equal"]["step"]["success_rate"] for s in per_seed]
    n = len(per_seed)
    lines = [f"### {track} / {scenario} ({n} seeds)", "",
             f"Equal weights per step (the primary baseline): reward {np.mean(eq):.3f}, success {np.mean(eq_succ):.2f}.", "",
             "Ground truth (each source alone on every seed's test runs; success with its Wilson 95% interval over all runs):", ""]
    for name in per_seed[0]["sources"]:
        succ = [s["ground_truth"]["single"][name]["success_rate"] for s in per_seed]
        rew = [s["ground_truth"]["single"][name]["reward"] for s in per_seed]
        runs = per_seed[0].get("eval_runs", 50)
        k = int(round(sum(succ) * runs))
        best = sum(s["ground_truth"]["ranking"][0] == name for s in per_seed)
        lines.append(f"- {name}: success {count_text(k, runs * n)} of its runs, reward {np.mean(rew):.3f}, best in {best}/{n} seeds")
    lines += ["", "| row | deploy | reward | success | reward - equal per step [95% CI] | wins/ties/losses | TOST p (±0.005) "
              f"| {NEW} (sampled) - row [95% CI] |", "|---|---|---|---|---|---|---|---|"]
    mine = ([s["rules"][NEW]["learned"]["reward"] for s in per_seed]
            if all(NEW in s.get("rules", {}) for s in per_seed) else None)
    rows = [("rules", r) for r in RULES] + [("methods", m) for m in sorted({m for s in per_seed for m in s.get("methods", {})})]
    for group, name in rows:
        res = [s[group][name] for s in per_seed if name in s.get(group, {}) and "skipped" not in s[group][name]]
        if len(res) < n:
            lines.append(f"| {name} | - | skipped | | | | |")
            continue
        for deploy, key in (("sampled", "learned"), ("greedy", "learned_greedy")):
            if group == "methods" and deploy == "greedy":
                key = "learned_greedy"
            r = [x[key]["reward"] for x in res]
            sc = [x[key]["success_rate"] for x in res]
            pc = paired(r, eq, 1.0)
            vs = "-"
            if mine is not None and not (name == NEW and deploy == "sampled"):
                d = paired(mine, r, 1.0)
                vs = f"{d.mean:+.4f} [{d.ci_low:+.4f}, {d.ci_high:+.4f}]"
            lines.append(f"| {name} | {deploy} ({res[0].get('select', 'step')}) | {np.mean(r):.3f} | {np.mean(sc):.2f} | "
                         f"{pc.mean:+.4f} [{pc.ci_low:+.4f}, {pc.ci_high:+.4f}] | {pc.wins}/{pc.ties}/{pc.losses} | "
                         f"{tost(r, eq, MARGIN):.3f} | {vs} |")
    lines += ["", target_line(per_seed, scenario, rows)]
    SUMMARY.append(summary_line(per_seed, scenario, track, rows))
    never = {r: sum(len({d for d in s["rules"][r]["practice_drivers"] if d}) < len(s["sources"]) for s in per_seed)
             for r in ("softmax-mean", "exp3-task", "explore-commit")
             if all("practice_drivers" in s.get("rules", {}).get(r, {}) for s in per_seed)}
    if never:
        lines += ["", "Seeds in which a run rule never tried some source: " +
                  ", ".join(f"{r} {count_text(k, n)}" for r, k in never.items())]
    lines.append("")
    return "\n".join(lines)


SUMMARY: list[str] = []
"""One line per table: the summary.md beside report.md."""


def other_rows(per_seed: list[dict], rows: list[tuple[str, str]]) -> dict[str, list[float]]:
    """Every other rule's or method's reward per seed (sampled and greedy; not NEW's, nor an oracle's), and
    equal weights per step."""
    n, others = len(per_seed), {"equal per step": [s["ground_truth"]["equal"]["step"]["reward"] for s in per_seed]}
    for group, name in rows:
        res = [s[group][name] for s in per_seed if name in s.get(group, {}) and "skipped" not in s[group][name]]
        if len(res) == n and name != NEW and not res[0].get("oracle"):
            for deploy, key in (("sampled", "learned"), ("greedy", "learned_greedy")):
                others[f"{name} {deploy}"] = [x[key]["reward"] for x in res]
    return others


def best_other(per_seed: list[dict], rows: list[tuple[str, str]]):
    """(NEW's sampled rewards, :func:`other_rows`, the best of them by mean, NEW minus it paired over seeds)."""
    mine = [s["rules"][NEW]["learned"]["reward"] for s in per_seed]
    others = other_rows(per_seed, rows)
    best = max(others, key=lambda k: np.mean(others[k]))
    return mine, others, best, paired(mine, others[best], 1.0)


def summary_line(per_seed: list[dict], scenario: str, track: str, rows: list[tuple[str, str]]) -> str:
    """track | scenario | equal per step | the best other row | NEW sampled | NEW - best [CI] | NEW success | target."""
    if not all(NEW in s.get("rules", {}) for s in per_seed):
        return ""
    eq = [s["ground_truth"]["equal"]["step"]["reward"] for s in per_seed]
    mine, others, best, d = best_other(per_seed, rows)
    succ = np.mean([s["rules"][NEW]["learned"]["success_rate"] for s in per_seed])
    text = target_line(per_seed, scenario, rows)
    verdict = "met" if ": met" in text else "NOT met"
    if scenario == "complement":
        verdict += "; success " + ("met" if "(target >= 0.9: met)" in text else "NOT met")
    return (f"| {track} | {scenario} | {np.mean(eq):.3f} | {best} {np.mean(others[best]):.3f} | {np.mean(mine):.3f} | "
            f"{d.mean:+.4f} [{d.ci_low:+.4f}, {d.ci_high:+.4f}] | {succ:.2f} | {verdict} |")


def target_line(per_seed: list[dict], scenario: str, rows: list[tuple[str, str]]) -> str:
    """Issue 28's target for the new rule (sampled, its default) in this scenario, against every other rule's or
    method's row (sampled and greedy) and equal weights per step."""
    if not all(NEW in s.get("rules", {}) for s in per_seed):
        return ""
    mine, others, best, d = best_other(per_seed, rows)
    if scenario in ("regional", "complement"):
        worst = min((paired(mine, v, 1.0) for v in others.values()), key=lambda x: x.ci_low)
        ok = worst.ci_low > 0
        text = (f"Target ({scenario}): {NEW} above every other row, paired 95% CI above 0: "
                f"{'met' if ok else 'NOT met'} (closest: {best}, {d.mean:+.4f} [{d.ci_low:+.4f}, {d.ci_high:+.4f}]; "
                f"smallest lower bound {worst.ci_low:+.4f})")
        if scenario == "complement":
            succ = float(np.mean([s["rules"][NEW]["learned"]["success_rate"] for s in per_seed]))
            text += f"; success {succ:.2f} (target >= 0.9: {'met' if succ >= 0.9 else 'NOT met'})"
        return text + "."
    ok = d.ci_low > -MARGIN
    return (f"Target ({scenario}): {NEW} not worse than the best other row by more than {MARGIN}: "
            f"{'met' if ok else 'NOT met'} (best row: {best}; {NEW} - it {d.mean:+.4f} [{d.ci_low:+.4f}, {d.ci_high:+.4f}]).")


def curves(per_seed: list[dict], scenario: str, track: str) -> tuple[str, dict]:
    """The practice rewards by run (mean and 95% CI over seeds) and the cumulative regret against the best single
    source of each seed, per run rule."""
    n = len(per_seed)
    best = np.array([max(v["reward"] for v in s["ground_truth"]["single"].values()) for s in per_seed])
    lines = [f"Practice (learning curves, {track} / {scenario}): mean practice reward at runs 1, 5, 10 and the last, and "
             "the cumulative regret against each seed's best single source (its reward minus the run's, summed), 95% t CI "
             "over seeds.", "", "| rule | run 1 | run 5 | run 10 | last run | regret after 5 | regret at the end |",
             "|---|---|---|---|---|---|---|"]
    data = {}
    for rule in RULES:
        rs = [s["rules"][rule]["practice_rewards"] for s in per_seed if rule in s.get("rules", {})]
        if len(rs) < n:
            continue
        r = np.array(rs)
        regret = np.cumsum(best[:, None] - r, axis=1)
        data[rule] = (r, regret)
        cell = lambda x: "{:.3f} [{:.3f}, {:.3f}]".format(*mean_and_ci(x))  # noqa: E731
        at = [j for j in (0, 4, 9) if j < r.shape[1]]
        lines.append(f"| {rule} | " + " | ".join(cell(r[:, j]) for j in at) + " | " * (3 - len(at)) +
                     f" | {cell(r[:, -1])} | {cell(regret[:, min(4, r.shape[1] - 1)])} | {cell(regret[:, -1])} |")
    return "\n".join(lines + [""]), data


def mean_and_ci(x) -> tuple[float, float, float]:
    x = np.asarray(x, dtype=float)
    m = float(x.mean())
    if len(x) < 2 or x.std() == 0:
        return m, m, m
    from scipy import stats
    h = stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / np.sqrt(len(x))
    return m, m - h, m + h


def plot_curves(all_curves: dict, path: Path) -> None:
    """Practice reward and cumulative regret by run: a column per scenario, two rows per track."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    tracks = list(dict.fromkeys(k.split(" / ")[0] for k in all_curves))
    scens = list(dict.fromkeys(k.split(" / ")[1] for k in all_curves))
    fig, axes = plt.subplots(2 * len(tracks), len(scens), figsize=(3.3 * len(scens), 2.4 * 2 * len(tracks)), squeeze=False)
    for key, by_rule in all_curves.items():
        t, sc = key.split(" / ")
        r0, c = 2 * tracks.index(t), scens.index(sc)
        for rule, (r, regret) in by_rule.items():
            x = np.arange(1, r.shape[1] + 1)
            for row, y in enumerate((r, regret)):
                m = y.mean(axis=0)
                h = 1.96 * y.std(axis=0, ddof=1) / np.sqrt(len(y))
                axes[r0 + row, c].plot(x, m, label=rule, lw=1)
                axes[r0 + row, c].fill_between(x, m - h, m + h, alpha=0.15)
        axes[r0, c].set_title(key, fontsize=8)
        axes[r0, c].set_ylabel("practice reward", fontsize=7)
        axes[r0 + 1, c].set_ylabel("regret vs best source", fontsize=7)
        axes[r0 + 1, c].set_xlabel("practice run", fontsize=7)
    axes[0, -1].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="10-29")
    ap.add_argument("--tracks", default="paper,paper-mirrored,chicane")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--practice-runs", type=int, default=23)
    ap.add_argument("--eval-runs", type=int, default=50)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--rules", default=",".join(RULES))  # the rows (RULES becomes them)
    ap.add_argument("--methods", default="leave-one-out")
    ap.add_argument("--alt-utility", action="store_true")
    ap.add_argument("--local", default=None, help="HOLD,ETA,GAMMA,H of the local rule")
    ap.add_argument("--softmax", default=None, help="ETA,GAMMA of softmax-mean")
    ap.add_argument("--curves", type=Path, default=None)
    ap.add_argument("--from-reproduce", type=Path, nargs="*", default=[],
                    help="summary.json of `dwl reproduce --scenario paper` runs: their paper scenario's table too")
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    robot = RobotConfig()
    teachers = {n: load_profile(n) for n in ("expert", "novice", "sloppy")}
    if a.alt_utility:
        from dwl_cli.core.rules import base, local
        base.UTILITY_REWARD, local.SPEED_CREDIT = 0.0, 0.0
    updates = []
    for r in a.rules.split(","):
        if r == "local" and a.local:
            hold, eta, gamma, h = map(float, a.local.split(","))
            from dwl_cli.core.rules import local
            local.TRUST_BANDWIDTH = h
            updates.append(Update(r, eta, selection=SourceSelection(int(hold), gamma)))
        elif r == "softmax-mean" and a.softmax:
            eta, gamma = map(float, a.softmax.split(","))
            updates.append(Update(r, eta, selection=SourceSelection(0, gamma)))
        else:
            updates.append(Update(r))
    RULES[:] = a.rules.split(",")
    methods = [METHODS[m] for m in a.methods.split(",") if m]
    report, all_curves = [], {}
    for tn in a.tracks.split(","):
        track = Track(load_track(tn))
        for sc in [x for x in a.scenarios.split(",") if x]:
            f = a.out / f"{tn}-{sc}.json"
            if f.exists():
                per_seed = json.loads(f.read_text())
            else:
                per_seed = run_scenario(sc, seeds_of(a.seeds), Compared(updates, methods),
                                        ScenarioSources(teachers, "expert"), Scoring(RacetrackDomain(track, robot), a.eval_runs),
                                        a.practice_runs)
                f.write_text(json.dumps(per_seed, default=lambda o: None))
            text, all_curves[f"{tn} / {sc}"] = curves(per_seed, sc, tn)
            report += [table(per_seed, sc, tn), text]
            print(report[-2], report[-1], sep="\n", flush=True)
    for f in a.from_reproduce:
        summary = json.loads(f.read_text())
        per_seed = [r["scenarios"]["paper"] for r in summary["results"]]
        tn = summary["settings"]["track"]
        text, all_curves[f"{tn} / paper"] = "", {}
        report += [table(per_seed, "paper", tn)]
        print(report[-1], flush=True)
    (a.out / "report.md").write_text("\n".join(report))
    (a.out / "summary.md").write_text("\n".join([
        f"| track | scenario | equal per step | best other row | {NEW} (sampled) | {NEW} - best other [95% CI] | "
        f"{NEW} success | target |", "|---|---|---|---|---|---|---|---|", *SUMMARY]) + "\n")
    if a.curves:
        plot_curves(all_curves, a.curves)


if __name__ == "__main__":
    main()
