"""Wall time of `dwl reproduce` (one seed, all of Section V) with 1 and 2 worker processes, and its phases.

    python benchmarks/bench_reproduce.py [--quick] [--workers 1 2] [--repeat 1]

Each timing is a fresh `dwl reproduce --out DIR --workers W` process (interpreter
start and imports included), on the embedded defaults, into a temporary
directory.  Also prints the phases' shares from one in-process run: the
demonstration, 23 practice runs, Fig. 5's evaluation and Fig. 6's relearning.
These are absolute times, not ratios: they are printed under the machine and the
hour of the measurement, and a shared machine's drift shows in them.
``--quick`` starts no `dwl reproduce` process and runs small phases (3 practice
runs, 5 conditions x 2 evaluation runs, 2 repeats of 5 relearning runs): a smoke run.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from machine import machine


def timed_reproduce(workers: int) -> float:
    out = Path(tempfile.mkdtemp(prefix="dwl-bench-")) / "results"
    try:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "dwl_cli", "reproduce", "--out", str(out), "--workers", str(workers),
                        "--quiet", "--json"], check=True, stdout=subprocess.DEVNULL)
        return time.perf_counter() - t0
    finally:
        shutil.rmtree(out.parent, ignore_errors=True)


def phase_times(quick: bool = False) -> dict[str, float]:
    """Seconds per phase of one seed, run in this process (the same calls `dwl reproduce` makes)."""
    from dwl_cli.app.demonstrate import demonstrate
    from dwl_cli.app.evaluate import evaluate
    from dwl_cli.app.practice import practice
    from dwl_cli.app.relearn import relearn_weights
    from dwl_cli.app.reproduce import Settings

    s = Settings(practice_runs=3, eval_runs=2, relearn_runs=5, relearn_repeats=2) if quick else Settings()
    tmp = Path(tempfile.mkdtemp(prefix="dwl-bench-"))
    path = tmp / "store.h5"
    times = {}
    try:
        t = time.perf_counter()
        demonstrate(path, profile=s.profile, track=s.track, runs=1, seed=0, retry_failed=10)
        times["demonstrate"] = time.perf_counter() - t
        t = time.perf_counter()
        practice(path, runs=s.practice_runs, seed=0)
        times[f"practice ({s.practice_runs} runs)"] = time.perf_counter() - t
        t = time.perf_counter()
        evaluate(path, conditions="paper", runs=s.eval_runs, seed=0)
        times[f"evaluate (5 conditions x {s.eval_runs} runs)"] = time.perf_counter() - t
        t = time.perf_counter()
        relearn_weights(path, runs=s.relearn_runs, repeats=s.relearn_repeats, seed=0)
        times[f"relearn ({s.relearn_repeats} repeats x {s.relearn_runs} runs)"] = time.perf_counter() - t
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return times


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="no `dwl reproduce` process; small phases (a smoke run)")
    args = ap.parse_args()
    print(f"bench_reproduce.py{' --quick' if args.quick else ''}: {machine()}")
    for w in [] if args.quick else args.workers:
        best = min(timed_reproduce(w) for _ in range(args.repeat))
        print(f"dwl reproduce, one seed, --workers {w}: {best:.1f} s")
    times = phase_times(args.quick)
    total = sum(times.values())
    for name, t in times.items():
        print(f"  {name}: {t:.1f} s ({100 * t / total:.0f}%)")


if __name__ == "__main__":
    main()
