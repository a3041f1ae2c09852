"""Batched against one-run-at-a-time evaluation, and the peak memory of a large source.

    python benchmarks/bench_evaluate.py [--points 10000] [--runs 20] [--big 1000000]

1. Fig. 5's five conditions x ``--runs`` test runs on a policy of three sources
   with ``--points`` points in all, once as one batch (what `dwl evaluate` does)
   and once one run at a time (B = 1): wall time, robot-steps/s and the speed-up.
2. One source of ``--big`` points evaluating 20 runs for 2 s of simulated time,
   in a child process: its peak resident memory.
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import time

import numpy as np

from dwl_cli.core.experiments import evaluate, paper_conditions
from dwl_cli.core.models import PolicyConfig, RobotConfig
from dwl_cli.core.teachers import demonstrate_scripted
from dwl_cli.core.track import Track
from dwl_cli.io.loaders import load_profile, load_track


def dataset(total: int, track: Track, robot: RobotConfig, names: str = "TAC") -> dict:
    """``total`` points split over the sources: novice demonstrations, jittered and repeated."""
    demos = demonstrate_scripted(load_profile("novice"), track, robot, 0, range(1, 1 + len(names)))
    rng = np.random.default_rng(0)
    n = total // len(names)
    out = {}
    for name, d in zip(names, demos):
        reps = int(np.ceil(n / d.episode.steps))
        obs = np.tile(d.episode.obs, (reps, 1))[:n] * (1 + 0.01 * rng.standard_normal((n, 5)))
        out[name] = (np.clip(obs, 0, [3, 3, 3, 10, 1]), np.tile(d.episode.act, (reps, 1))[:n])
    return out


REFERENCE_STEPS_PER_S = 1200  # DESIGN §7: a straightforward one-run-at-a-time implementation at 10k points


def timed_evaluate(points: dict, track: Track, robot: RobotConfig, runs: int, batched: bool,
                   config: PolicyConfig) -> tuple[float, int]:
    """Wall seconds and robot-steps of Fig. 5's conditions x ``runs``, as one batch or one run at a time."""
    conds = paper_conditions(list(points))
    learned = {n: 0.0 for n in points}
    t0 = time.perf_counter()
    if batched:
        res = evaluate(config, points, learned, track, robot, seed=0, conditions=conds, run_indices=range(runs))
    else:
        res = [evaluate(config, points, learned, track, robot, seed=0, conditions=[c], run_indices=[i])[0]
               for c in conds for i in range(runs)]
    return time.perf_counter() - t0, sum(r["steps"] for c in res for r in c["per_run"])


def peak_memory_child(points: int, config: PolicyConfig) -> None:
    track, robot = Track(load_track("paper")), RobotConfig(time_limit=2.0)
    data = dataset(points, track, robot, names="T")
    evaluate(config, data, {"T": 0.0}, track, robot, seed=0, conditions=paper_conditions(["T"])[:1],
             run_indices=range(20))
    print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=10_000)
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--big", type=int, default=1_000_000)
    ap.add_argument("--bandwidth", type=float, default=0.15, help="kernel bandwidth h (default: 0.15, the fixed h the benchmark figures were measured at)")
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    config = PolicyConfig(bandwidth=args.bandwidth)
    if args.child:
        peak_memory_child(args.child, config)
        return
    track, robot = Track(load_track("paper")), RobotConfig()
    points = dataset(args.points, track, robot)
    (tb, sb), (t1, s1) = (timed_evaluate(points, track, robot, args.runs, batched, config) for batched in (True, False))
    assert sb == s1, "the batched and one-at-a-time evaluations simulated different runs"
    note = f"{len(points) + 2} conditions x {args.runs} runs, {args.points:,} points in all, h = {config.bandwidth}"
    print(f"evaluation ({note}): {sb:,} robot-steps")
    print(f"  batched:           {tb:.2f} s, {sb / tb:,.0f} steps/s, {sb / tb / REFERENCE_STEPS_PER_S:.0f}x the "
          f"straightforward reference ({REFERENCE_STEPS_PER_S:,} steps/s)")
    print(f"  one run at a time: {t1:.2f} s, {s1 / t1:,.0f} steps/s; batched is {t1 / tb:.1f}x faster")
    out = subprocess.run([sys.executable, __file__, "--child", str(args.big), "--bandwidth", str(config.bandwidth)],
                         capture_output=True, text=True, check=True)
    print(f"peak memory, one source of {args.big:,} points, 20 runs batched: {float(out.stdout.strip()):,.0f} MiB")


if __name__ == "__main__":
    main()
