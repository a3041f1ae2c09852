"""The kernel's grid index against the dense loop: where it pays (the rule's threshold) and the curve 1k to 5M.

    python benchmarks/bench_index.py [--rule] [--curve 1000,10000,100000,1000000,5000000] [--rounds 5]

1. ``--rule``: one source of 300k uniform points (bench_memory.py's kind: flags 0, 0.5, 1) at several h;
   per h the share of the cut-off window the index visits (SourceKernel.index_share) and the time per
   query of the index (the bound's radius, forced) over the dense window's, alternately, 200 queries near
   the points.  policy.INDEX_MAX_SHARE is set from where the ratio crosses 1.
2. ``--curve``: the realistic store (three sources, a novice demonstration each, tiled and jittered by 1%:
   sidebyside.sources) of n points in all; h by cross-validation (dwl's select_bandwidth, which
   subsamples large sources); then ``evaluate`` of all sources with equal weights, 4 runs of 5 s each,
   dense (policy.INDEX_MAX_SHARE = -1) and as the rule says, alternately: seconds per robot-step, and
   the ratio of each to the 100k row's.  Also the time to build a source's index at each n over the
   time to build its kernel without.
"""

from __future__ import annotations

import sidebyside as sbs  # first: one BLAS thread, before numpy is imported

# isort: split

import argparse
import time

import numpy as np

from dwl_cli.core import policy
from dwl_cli.core.bandwidth import CVData, select_bandwidth
from dwl_cli.core.models import PolicyConfig, RobotConfig
from dwl_cli.core.domain import RacetrackDomain
from dwl_cli.core.track import Track
from dwl_cli.experiments.evaluation import EvaluationJob, evaluate, paper_conditions
from dwl_cli.files.loaders import load_track


def rule(rounds: int) -> None:
    rng = np.random.default_rng(0)
    n = 300_000
    x = np.column_stack([rng.random((n, 4)), rng.choice([0.0, 0.5, 1.0], n)])
    a = rng.normal(size=(n, 2))
    z = x[rng.integers(0, n, 200)] + rng.normal(0, 0.003, (200, 5))
    print(f"1. one source of {n:,} uniform points, 200 queries: index (bound radius) / dense window, per query")
    print("| h | share visited | index / dense (median, min) |\n|---|---|---|")
    for h in (0.005, 0.01, 0.02, 0.03, 0.05, 0.08):
        dense, idx = policy.SourceKernel(x, a, h, index=False), policy.SourceKernel(x, a, h, index="bound")
        t = sbs.alternate({"dense": lambda: dense.predict(z) and len(z), "index": lambda: idx.predict(z) and len(z)},
                          rounds)
        print(f"| {h} | {idx.index_share:.3f} | {sbs.fmt_ratio(t['index'], t['dense'])} |")


def curve(sizes: list[int], rounds: int) -> None:
    track, robot = Track(load_track("paper")), RobotConfig(time_limit=5.0)
    rows = {}
    for n in sizes:
        points = sbs.sources(max(n // 3, 1), "novice", track)
        base = PolicyConfig(bandwidth=0.05)
        h, _ = select_bandwidth({k: CVData(o, a) for k, (o, a) in points.items()}, base, (robot.v_max, robot.omega_max))
        config = PolicyConfig(bandwidth=h)
        cond = [c for c in paper_conditions(list(points)) if c.weights != "learned" and len(c.sources) == 3]
        job = EvaluationJob(config, points, {k: 0.0 for k in points}, 0, cond)
        steps = {}

        def run(share: float, label: str):
            def go() -> int:
                policy.INDEX_MAX_SHARE = share
                res = evaluate(job, RacetrackDomain(track, robot), run_indices=range(4))
                steps[label] = sum(r["steps"] for c in res for r in c["per_run"])
                return steps[label]
            return go

        rule_share = policy.INDEX_MAX_SHARE
        kern = policy.SourceKernel(policy.scale(points["T"][0], config), points["T"][1], h)
        share = policy.SourceKernel(policy.scale(points["T"][0], config), points["T"][1], h, index="bound").index_share
        t0 = time.perf_counter()
        policy.SourceKernel(policy.scale(points["T"][0], config), points["T"][1], h, index=False)
        t1 = time.perf_counter()
        policy.SourceKernel(policy.scale(points["T"][0], config), points["T"][1], h, index="bound")
        t2 = time.perf_counter()
        t = sbs.alternate({"dense": run(-1.0, "dense"), "rule": run(rule_share, "rule")}, rounds, sample=0.0)
        policy.INDEX_MAX_SHARE = rule_share
        rows[n] = (h, kern.indexed, share, t, (t2 - t1) / (t1 - t0), steps["rule"])
        print(f"  {n:,} points: h = {h:.4f}, T indexed {kern.indexed} (bound radius share {share:.2f}), "
              f"{steps['rule']} robot-steps, index build / kernel build {rows[n][4]:.2f}", flush=True)
    ref = rows.get(100_000)
    print("\n| points | h (CV) | indexed | share | dense s / robot-step | rule s / robot-step | rule / dense "
          "| dense / dense at 100k | rule / rule at 100k |\n|---|---|---|---|---|---|---|---|---|")
    for n, (h, ix, share, t, _, _) in rows.items():
        rel = (f"{sbs.fmt_ratio(t['dense'], ref[3]['dense'])} | {sbs.fmt_ratio(t['rule'], ref[3]['rule'])}"
               if ref else "- | -")
        print(f"| {n:,} | {h:.4f} | {ix} | {share:.2f} | {sbs.med(t['dense']):.2e} | {sbs.med(t['rule']):.2e} "
              f"| {sbs.fmt_ratio(t['rule'], t['dense'])} | {rel} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rule", action="store_true", help="the threshold's measurement (part 1)")
    ap.add_argument("--curve", type=str, default="", help="comma-separated store sizes (part 2)")
    ap.add_argument("--rounds", type=int, default=5, help="rounds of each side, alternating (default 5)")
    args = ap.parse_args()
    sbs.header(f"bench_index.py: the kernel's grid index against the dense loop, {args.rounds} rounds")
    if args.rule:
        rule(args.rounds)
    if args.curve:
        curve([int(s) for s in args.curve.split(",")], args.rounds)


if __name__ == "__main__":
    main()
