"""Batched evaluation (Fig. 5's conditions) against the plain baseline running the same runs one at a time.

    python benchmarks/bench_evaluate.py [--quick] [--points 10000] [--runs 20] [--rounds 7] [--big 1000000]

1. Fig. 5's five conditions (T, A, C alone, all with equal weights, all with learned weights) x
   ``--runs`` test runs on a policy of three sources with ``--points`` points in all (novice
   demonstrations, jittered), at bandwidth h, three programs run alternately in this process
   (``sidebyside``: one BLAS thread, ``--rounds`` rounds):

   * dwl: ``dwl_cli.experiments.evaluation.evaluate`` of every condition and run as one batch (what
     `dwl evaluate` does);
   * the baseline (``benchmarks/baseline.py``): each condition's policy of its own sources, each
     run one at a time, on the same random numbers (so the same runs, to rounding: the robot-steps
     are printed);
   * dwl one run at a time: ``evaluate`` of one condition and one run per call (not with --quick).

   Printed: robot-steps/s of each as a ratio to the baseline's, median over the rounds (min).
2. One source of ``--big`` points evaluating 20 runs for 2 s of simulated time, in a child
   process: its peak resident memory (not with --quick, or with --big 0).
"""

from __future__ import annotations

import sidebyside as sbs  # first: one BLAS thread, before numpy is imported

# isort: split

import argparse
import resource
import subprocess
import sys

import baseline as plain

from dwl_cli.experiments.evaluation import EvaluationJob, evaluate, paper_conditions
from dwl_cli.core.models import PolicyConfig, RobotConfig
from dwl_cli.core.sim import EVALUATION_RUNS
from dwl_cli.core.domain import RacetrackDomain
from dwl_cli.core.track import Track
from dwl_cli.files.loaders import load_track


def programs(points: dict, track: Track, robot: RobotConfig, runs: int, config: PolicyConfig,
             one_at_a_time: bool) -> tuple[dict, dict]:
    conds = paper_conditions(list(points))
    learned = {n: 0.0 for n in points}
    ptrack = plain.PlainTrack(sbs.TRACKS / "paper.toml")
    policies = [plain.PlainPolicy({s: points[s] for s in c.sources}, config.bandwidth,
                                  learned if c.weights == "learned" else None) for c in conds]
    steps: dict[str, int] = {}

    def batched() -> int:
        res = evaluate(EvaluationJob(config, points, learned, 0, conds), RacetrackDomain(track, robot), run_indices=range(runs))
        steps["dwl"] = sum(r["steps"] for c in res for r in c["per_run"])
        return steps["dwl"]

    def base() -> int:
        steps["baseline"] = sum(plain.run_episode(pol, ptrack, *plain.generators(0, i, EVALUATION_RUNS))["steps"]
                                for pol in policies for i in range(runs))
        return steps["baseline"]

    def single() -> int:
        res = [evaluate(EvaluationJob(config, points, learned, 0, [c]), RacetrackDomain(track, robot), run_indices=[i])[0]
               for c in conds for i in range(runs)]
        steps["dwl one at a time"] = sum(r["steps"] for c in res for r in c["per_run"])
        return steps["dwl one at a time"]

    progs = {"dwl": batched, "baseline": base}
    if one_at_a_time:
        progs["dwl one at a time"] = single
    return progs, steps


def peak_memory_child(points: int, config: PolicyConfig) -> None:
    track, robot = Track(load_track("paper")), RobotConfig(time_limit=2.0)
    data = sbs.sources(points, "novice", track, names="T")
    evaluate(EvaluationJob(config, data, {"T": 0.0}, 0, paper_conditions(["T"])[:1]), RacetrackDomain(track, robot), run_indices=range(20))
    print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="4 runs a condition, 3 rounds, no one-at-a-time dwl, "
                    "no memory: under 30 s")
    ap.add_argument("--points", type=int, default=10_000, help="points in all, split over the three sources")
    ap.add_argument("--runs", type=int, help="test runs per condition (default 20; --quick 4)")
    ap.add_argument("--rounds", type=int, help="rounds of each program, alternating (default 7; --quick 3)")
    ap.add_argument("--big", type=int, help="points of the memory measurement's source (default 1,000,000; "
                    "--quick or 0: skipped)")
    ap.add_argument("--bandwidth", type=float, default=0.15, help="kernel bandwidth h (default 0.15)")
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    config = PolicyConfig(bandwidth=args.bandwidth)
    if args.child:
        peak_memory_child(args.child, config)
        return
    runs = args.runs or (4 if args.quick else 20)
    rounds = args.rounds or (3 if args.quick else 7)
    big = args.big if args.big is not None else (0 if args.quick else 1_000_000)
    track, robot = Track(load_track("paper")), RobotConfig()
    points = sbs.sources(args.points // 3, "novice", track)
    sbs.header(f"bench_evaluate.py{' --quick' if args.quick else ''}: Fig. 5's 5 conditions x {runs} runs, "
               f"{args.points:,} points in all (3 sources), h = {args.bandwidth}, paper track, {rounds} rounds")
    progs, steps = programs(points, track, robot, runs, config, one_at_a_time=not args.quick)
    t = sbs.alternate(progs, rounds, sample=0.0)
    print("| program | robot-steps | s per round (median) | speed / baseline's speed |")
    print("|---|---|---|---|")
    for name in progs:
        print(f"| {name} | {steps[name]:,} | {sbs.med(t[name]) * steps[name]:.2f} "
              f"| **{sbs.fmt_ratio(t['baseline'], t[name])}** |")
    if "dwl one at a time" in progs:
        print(f"\nbatched dwl / dwl one run at a time: {sbs.fmt_ratio(t['dwl one at a time'], t['dwl'])}")
    if big:
        out = subprocess.run([sys.executable, __file__, "--child", str(big), "--bandwidth", str(args.bandwidth)],
                             capture_output=True, text=True, check=True)
        print(f"\npeak memory, one source of {big:,} points, 20 runs batched: {float(out.stdout.strip()):,.0f} MiB "
              f"(target: within 2 GB)")


if __name__ == "__main__":
    main()
