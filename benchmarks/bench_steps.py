"""Simulated steps per second of the DWL learner, by batch size B and points per source N.

    python benchmarks/bench_steps.py [--quick]

For each N, a policy of three sources (T, A, C) of N points each, built from
expert demonstrations jittered in observation space, drives B robots on the
paper track for a fixed number of steps (runs end early only by the time
limit, which is set long).  Prints a table of steps/s (robot-steps per second
of wall time) and the speed-up of B robots batched over B = 1.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dwl_cli.core.models import PolicyConfig, RobotConfig
from dwl_cli.core.policy import KernelPolicy
from dwl_cli.core.rollout import execute
from dwl_cli.core.teachers import demonstrate_scripted
from dwl_cli.core.track import Track
from dwl_cli.io.loaders import load_profile, load_track


def sources(n: int, track: Track, robot: RobotConfig) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Three sources of n points each: expert demonstrations, jittered and repeated."""
    demos = demonstrate_scripted(load_profile("expert"), track, robot, 0, range(1, 4))
    rng = np.random.default_rng(0)
    out = {}
    for name, d in zip("TAC", demos):
        reps = int(np.ceil(n / d.episode.steps))
        obs = np.tile(d.episode.obs, (reps, 1))[:n] * (1 + 0.01 * rng.standard_normal((n, 5)))
        act = np.tile(d.episode.act, (reps, 1))[:n]
        out[name] = (np.clip(obs, 0, [3, 3, 3, 10, 1]), act)
    return out


def steps_per_second(policy: KernelPolicy, track: Track, robot: RobotConfig, batch: int, steps: int) -> float:
    t0 = time.perf_counter()
    runs = execute(policy, np.zeros(3), track, robot, 0, range(batch))
    done = sum(r.episode.steps for r in runs)
    return done / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller sizes, for a smoke run")
    ap.add_argument("--bandwidth", type=float, default=0.15,
                    help="kernel bandwidth h (default 0.15, the h the figures were measured at; at 0.05 the flag cut-off applies)")
    args = ap.parse_args()
    track = Track(load_track("paper"))
    sizes = [1_000, 10_000] if args.quick else [1_000, 10_000, 100_000]
    batches = [1, 20] if args.quick else [1, 20, 200]
    print(f"h = {args.bandwidth}")
    print("| N points per source | " + " | ".join(f"B = {b} steps/s" for b in batches) + " | batched / B=1 |")
    print("|---|" + "---|" * (len(batches) + 1))
    for n in sizes:
        robot = RobotConfig(time_limit=8.0 if n < 100_000 else 3.0)  # fixed-length runs
        policy = KernelPolicy(PolicyConfig(bandwidth=args.bandwidth), sources(n, track, robot))
        rates = [steps_per_second(policy, track, robot, b, robot.max_steps) for b in batches]
        print(f"| {n:,} | " + " | ".join(f"{r:,.0f}" for r in rates) + f" | {rates[-1] / rates[0]:.1f}x |", flush=True)


if __name__ == "__main__":
    main()
