"""Print the README's practice table and the claim counts over seeds (issue 3).

    python benchmarks/practice_table.py [--seeds 10] [--runs 23] [--eval-runs 20]

Per seed S in 0..N-1, the README's protocol through the library functions the
CLI calls (``dwl_cli.app``), each seed in its own temporary store:

    dwl demonstrate --store s --seed S --retry-failed 10   # one novice demonstration
    dwl practice --store s --runs 23 --seed S              # scripted advisor
    dwl evaluate --store s --sources T --runs 20 --seed S  # the T-only policy alone

and then the claims: A data enters before C data (both must enter), and the
mean distance and the mean speed of the last 5 practice runs are higher than
those of the first 5.  The T-only evaluation uses only the demonstration's
points, which practice never changes, so running it after practice gives the
numbers of a T-only policy before practice.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from dwl_cli.app.demonstrate import demonstrate
from dwl_cli.app.evaluate import evaluate
from dwl_cli.app.practice import practice
from dwl_cli.core.models import RobotConfig
from dwl_cli.core.teachers import demonstrate_scripted
from dwl_cli.core.track import Track
from dwl_cli.files.loaders import load_profile, load_track


def one_seed(path: Path, seed: int, runs: int, eval_runs: int, window: int) -> dict:
    """The protocol for one seed: its practice rows, the T-only evaluation and the claims."""
    demonstrate(path, seed=seed, retry_failed=10)
    rows = practice(path, runs=runs, seed=seed)
    t_only = evaluate(path, sources="T", runs=eval_runs, seed=seed)["conditions"][0]
    first: dict[str, int] = {}
    for row in rows:
        for name in row.new_points:
            first.setdefault(name, row.run)
    dist = np.array([r.distance for r in rows])
    speed = np.array([r.mean_speed for r in rows])
    a_before_c = "A" in first and "C" in first and first["A"] < first["C"]
    dist_up = bool(dist[-window:].mean() > dist[:window].mean())
    speed_up = bool(speed[-window:].mean() > speed[:window].mean())
    return {
        "seed": seed, "rows": rows, "first": first, "t_only": t_only,
        "first_mean": (dist[:window].mean(), speed[:window].mean()),
        "last_mean": (dist[-window:].mean(), speed[-window:].mean()),
        "a_before_c": a_before_c, "dist_up": dist_up, "speed_up": speed_up,
        "strict": a_before_c and dist_up and speed_up,
    }


def expert_speed(runs: int = 10) -> float:
    """The expert teacher's mean speed on the paper track, runs 1..runs of seed 0 (the teacher table's)."""
    demos = demonstrate_scripted(load_profile("expert"), Track(load_track("paper")), RobotConfig(), 0, range(1, runs + 1))
    return float(np.mean([d.episode.mean_speed for d in demos]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10, help="seeds 0..N-1")
    ap.add_argument("--runs", type=int, default=23, help="practice runs per seed")
    ap.add_argument("--eval-runs", type=int, default=20, help="T-only evaluation runs per seed")
    ap.add_argument("--window", type=int, default=5, help="first / last runs compared")
    args = ap.parse_args()
    w = args.window
    print(f"| seed | T alone: completed / speed m/s | practice runs (✓ completed) | first {w}: distance m / speed m/s "
          f"| last {w}: distance m / speed m/s | A first at run | C first at run | final weights T / A / C |")
    print("|---|---|---|---|---|---|---|---|")
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.seeds):
            r = one_seed(Path(tmp) / f"s{seed}.h5", seed, args.runs, args.eval_runs, w)
            results.append(r)
            t = r["t_only"]
            ok = sum(x["outcome"] == "success" for x in t["per_run"])
            marks = "".join("✓" if row.outcome == "success" else "✗" for row in r["rows"])
            weights = r["rows"][-1].weights
            wt = " / ".join(f"{weights[n]:.2f}" if n in weights else "-" for n in ("T", "A", "C"))
            print(f"| {seed} | {ok}/{t['n']} / {t['mean_speed']['mean']:.3f} | {marks} "
                  f"| {r['first_mean'][0]:.2f} / {r['first_mean'][1]:.3f} | {r['last_mean'][0]:.2f} / {r['last_mean'][1]:.3f} "
                  f"| {r['first'].get('A', '-')} | {r['first'].get('C', '-')} | {wt} |", flush=True)
    n = len(results)
    t_rate = [r["t_only"]["success_rate"] for r in results]
    t_speed = [r["t_only"]["mean_speed"]["mean"] for r in results]
    fails = [sum(row.outcome != "success" for row in r["rows"]) for r in results]
    print()
    print(f"T alone: completes {np.mean(t_rate):.0%} of its {args.eval_runs} test runs a seed "
          f"(per seed: {', '.join(f'{x:.0%}' for x in t_rate)}), mean speed {np.mean(t_speed):.3f} m/s; "
          f"the expert teacher: 100%, {expert_speed():.3f} m/s")
    print(f"practice runs that fail: {sum(fails)} of {n * args.runs} (per seed: {', '.join(map(str, fails))}); "
          f"in the first {w}: {sum(sum(row.outcome != 'success' for row in r['rows'][:w]) for r in results)}, "
          f"in the last {w}: {sum(sum(row.outcome != 'success' for row in r['rows'][-w:]) for r in results)}")
    print(f"first {w} -> last {w}: distance {np.mean([r['first_mean'][0] for r in results]):.2f} -> "
          f"{np.mean([r['last_mean'][0] for r in results]):.2f} m, speed {np.mean([r['first_mean'][1] for r in results]):.3f} -> "
          f"{np.mean([r['last_mean'][1] for r in results]):.3f} m/s")
    for key, text in (("a_before_c", "A data before C data"), ("dist_up", f"last-{w} distance > first-{w}"),
                      ("speed_up", f"last-{w} speed > first-{w}"), ("strict", "all three (the strict claim)")):
        held = [r["seed"] for r in results if r[key]]
        print(f"{text}: {len(held)}/{n} seeds {held}")


if __name__ == "__main__":
    main()
