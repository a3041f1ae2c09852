"""Print the README's held-out tables from `dwl reproduce` outputs: the Section V story and the claims, per track.

    for t in paper paper-mirrored chicane; do
        dwl reproduce --track $t --seed 100 --seeds 20 --out heldout/$t --workers 2
    done
    python benchmarks/claims_table.py heldout/paper heldout/paper-mirrored heldout/chicane

Every figure is over the seeds in each directory's summary.json (printed beside it); intervals are
95% t intervals over those seeds, paired where two conditions of the same seeds are compared.

* The story table (paper Section V): the T-only policy (its single-source evaluation) against the
  expert teacher on the same seeds, whether advice (A) enters before confirmation (C), and the mean
  distance and speed of the first 5 and last 5 practice runs (paired over seeds).
* The claims table: the four claims across seeds, from summary.json's ``statistics`` (see
  :mod:`dwl_cli.experiments.claims`), with each one's test and its chance level where it has one.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from dwl_cli import store
from dwl_cli.core.models import RobotConfig
from dwl_cli.experiments.stats import paired
from dwl_cli.core.teachers import demonstrate_scripted
from dwl_cli.core.track import Track
from dwl_cli.files.loaders import load_profile, load_track


def ci(d: dict, digits: int = 3, sign: str = "") -> str:
    if d.get("ci_low") is None:
        return f"{d['mean']:{sign}.{digits}f}"
    return f"{d['mean']:{sign}.{digits}f} [{d['ci_low']:{sign}.{digits}f}, {d['ci_high']:{sign}.{digits}f}]"


def seeds_label(seeds: list[int]) -> str:
    return f"{seeds[0]}–{seeds[-1]}" if seeds == list(range(seeds[0], seeds[-1] + 1)) else ",".join(map(str, seeds))


def expert_speed(track_name: str, seeds: list[int]) -> float:
    """The expert teacher's mean demonstration speed on the same seeds (run 1, as `dwl demonstrate --seed S`)."""
    track, robot, prof = Track(load_track(track_name)), RobotConfig(), load_profile("expert")
    return float(np.mean([demonstrate_scripted(prof, track, robot, s, [1])[0].episode.mean_speed for s in seeds]))


def first_entry(practice: list[dict], name: str) -> int | None:
    return next((i for i, p in enumerate(practice, start=1) if p["new_points"].get(name)), None)


def story_row(s: dict) -> str:
    res, track = s["results"], s["settings"]["track"]
    seeds = s["seeds"]
    t_alone = [next(c for c in r["evaluation"]["conditions"] if c["name"] == "T") for r in res]
    t_success = float(np.mean([c["success_rate"] for c in t_alone]))
    t_speed = float(np.mean([c["mean_speed"]["mean"] for c in t_alone]))
    order = {"A first": 0, "C first": 0, "same run": 0, "one missing": 0}
    for r in res:
        a, c = first_entry(r["practice"], "A"), first_entry(r["practice"], "C")
        key = "one missing" if a is None or c is None else "A first" if a < c else "C first" if c < a else "same run"
        order[key] += 1
    first = {k: [float(np.mean([p[k] for p in r["practice"][:5]])) for r in res] for k in ("distance", "mean_speed")}
    last = {k: [float(np.mean([p[k] for p in r["practice"][-5:]])) for r in res] for k in ("distance", "mean_speed")}
    gain = {k: paired(last[k], first[k]).as_dict() for k in first}
    return (f"| {track} | {seeds_label(seeds)} | {t_success:.0%} / {t_speed:.3f} | {expert_speed(track, seeds):.3f} | "
            f"{order['A first']} / {order['same run']} / {order['C first']} / {order['one missing']} | "
            f"{np.mean(first['distance']):.2f} → {np.mean(last['distance']):.2f} ({ci(gain['distance'], 2, '+')}) | "
            f"{np.mean(first['mean_speed']):.3f} → {np.mean(last['mean_speed']):.3f} ({ci(gain['mean_speed'], 3, '+')}) |")


def claims_row(s: dict) -> str:
    st, track = s["statistics"], s["settings"]["track"]
    n = st["n"]
    a, b, c, d = st["a"], st["b"], st["c"], st["d"]
    yes = {True: "**yes**", False: "no", None: "n/a"}
    a_txt = (f"{a['best']} − {a['worst']} reward {ci(a['best_minus_worst'], 3, '+')}, p_adj {a['t_p_adjusted']:.2g}"
             if a.get("testable") else "not testable")
    b_r, b_s = b["learned_minus_equal"]["reward"], b["learned_minus_equal"]["mean_speed"]
    b_txt = f"reward {ci(b_r, 4, '+')}, p {b_r['t_p'] if b_r['t_p'] is None else format(b_r['t_p'], '.2g')}; speed {ci(b_s, 4, '+')}"
    if c.get("testable"):
        bests = ", ".join(f"{k}×{v}" for k, v in sorted({x: c["best_per_seed"].count(x) for x in set(c["best_per_seed"]) if x}.items()))
        c_txt = f"reward {ci(c['learned_minus_best']['reward'], 4, '+')} vs margin −{c['margin']:.3f} ({c['seeds_used']} seeds; best: {bests})"
    else:
        c_txt = "no single source completes"
    d_txt = (f"agreement {ci(d['agreement'], 2)} vs chance {d['chance']['mean']:.3f}; beats chance {d['beats_chance']}/{n}, "
             f"significant {d['significant']}/{n}, weights separated {d['separated']}/{n}")
    return (f"| {track} | {seeds_label(st['seeds'])} | {yes[a['held']]}: {a_txt} | {yes[b['held']]}: {b_txt} | "
            f"{yes[c['held']]}: {c_txt} | {yes[d['held']]}: {d_txt} |")


def main(dirs: list[str]) -> None:
    summaries = [json.loads((Path(x) / "summary.json").read_text()) for x in dirs]
    print("Section V, held out: T-only vs the expert, the order sources enter, practice first 5 → last 5 runs "
          "(paired 95% CI of last − first over seeds)\n")
    print("| track | seeds | T alone: completed / speed m/s | expert speed m/s | A before C / same run / C before A / "
          "one never enters | distance m, first 5 → last 5 | speed m/s, first 5 → last 5 |")
    print("|---|---|---|---|---|---|---|")
    for s in summaries:
        print(story_row(s))
    print("\nThe claims across seeds (dwl_cli.experiments.claims; rule: " + ", ".join(sorted({s['settings']['rule'] for s in summaries}))
          + ")\n")
    print("| track | seeds | (a) sources unequal | (b) learned > equal | (c) within 5% of the best single source | "
          "(d) relearned ranking consistent |")
    print("|---|---|---|---|---|---|")
    for s in summaries:
        print(claims_row(s))
    print()
    for x, s in zip(dirs, summaries):
        bw = [store.read_summary(Path(x) / Path(r["dir"]).name / "store").policy.bandwidth for r in s["results"]]
        print(f"{s['settings']['track']}: bandwidth h per seed (median {np.median(bw):.4f}): " + ", ".join(f"{v:.4f}" for v in bw))


if __name__ == "__main__":
    main(sys.argv[1:] or ["results"])
