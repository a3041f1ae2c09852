"""Wall time of `dwl reproduce` (one seed, all of Section V) with 1 and 2 worker processes, and its phases;
or, with ``--tree``, several source trees side by side.

    python benchmarks/bench_reproduce.py [--quick] [--workers 1 2] [--repeat 1]
    python benchmarks/bench_reproduce.py --tree before=/tmp/wt-before --tree new=. [--workers 1 2] [--rounds 3]
                                         [--seed 0]
    python benchmarks/bench_reproduce.py --floor [--rounds 3]

Each timing is a fresh `dwl reproduce --out DIR --workers W` process (interpreter
start and imports included), on the embedded defaults, into a temporary
directory.  Also prints the phases' shares from one in-process run: the
demonstration, 23 practice runs, Fig. 5's evaluation and Fig. 6's relearning.
These are absolute times, not ratios: they are printed under the machine and the
hour of the measurement, and a shared machine's drift shows in them.
``--quick`` starts no `dwl reproduce` process and runs small phases (3 practice
runs, 5 conditions x 2 evaluation runs, 2 repeats of 5 relearning runs): a smoke run.

``--tree NAME=DIR`` (twice or more): each tree's `dwl reproduce` (``PYTHONPATH=DIR``, e.g. a `git worktree`
of an older commit) for each ``--workers``, run alternately in rounds (the order reversed every other
round, so that a slow minute of a shared machine falls on all of them alike), always into the same
output path, so that their summary.json and report.md can be compared byte for byte (the first
tree's are the reference; the output says whether each is identical).  Printed per tree and worker
count: the median and min wall time, the median CPU time (the process and its workers), and each
median's ratio to the first's.  Run each tree once before (numba compiles on a tree's first run).

``--floor``: the default `dwl reproduce` (``--workers 1``) against the floor its own compiled arithmetic sets:
the same process with every compiled kernel and simulator call (``dwl_cli.core.jit``'s public functions:
the episode loops, the batch steps, observations, kernel queries, locate and ray casts) timed, their sum the
floor.  Printed per round: the wall time, the floor, their ratio, and the wall time of a plain run made
alternately with it (the timers' own cost).
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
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
    from dwl_cli.app.settings import ReproduceSettings

    s = ReproduceSettings(practice_runs=3, evaluate_runs=2, relearn_runs=5, relearn_repeats=2) if quick else ReproduceSettings()
    tmp = Path(tempfile.mkdtemp(prefix="dwl-bench-"))
    path = tmp / "store"
    times = {}
    try:
        t = time.perf_counter()
        demonstrate(path, profile=s.profile, track=s.track, runs=1, seed=0, retry_failed=10)
        times["demonstrate"] = time.perf_counter() - t
        t = time.perf_counter()
        practice(path, runs=s.practice_runs, seed=0)
        times[f"practice ({s.practice_runs} runs)"] = time.perf_counter() - t
        t = time.perf_counter()
        evaluate(path, conditions="paper", runs=s.evaluate_runs, seed=0)
        times[f"evaluate (5 conditions x {s.evaluate_runs} runs)"] = time.perf_counter() - t
        t = time.perf_counter()
        relearn_weights(path, runs=s.relearn_runs, repeats=s.relearn_repeats, seed=0)
        times[f"relearn ({s.relearn_repeats} repeats x {s.relearn_runs} runs)"] = time.perf_counter() - t
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return times


def side_by_side(trees: list[tuple[str, str]], workers: list[int], rounds: int, seed: int) -> None:
    """Every (tree, workers) run alternately, ``rounds`` times, into one output path; times and byte equality."""
    runs = [(name, path, w) for w in workers for name, path in trees]
    tmp = Path(tempfile.mkdtemp(prefix="dwl-bench-"))
    out, keep = tmp / "results", tmp / "kept"
    keep.mkdir()
    times: dict[tuple[str, int], list[tuple[float, float]]] = {(n, w): [] for n, _, w in runs}
    try:
        for r in range(rounds):
            for name, path, w in runs if r % 2 == 0 else runs[::-1]:
                shutil.rmtree(out, ignore_errors=True)
                env = {**os.environ, "PYTHONPATH": str(Path(path).resolve())}
                cpu0, t0 = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
                subprocess.run([sys.executable, "-m", "dwl_cli", "reproduce", "--out", str(out), "--seed", str(seed),
                                "--workers", str(w), "--quiet", "--json"], check=True, stdout=subprocess.DEVNULL, env=env,
                               cwd=tmp)  # not a source tree: `python -m` puts the working directory before PYTHONPATH
                wall, cpu1 = time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN)
                cpu = cpu1.ru_utime - cpu0.ru_utime + cpu1.ru_stime - cpu0.ru_stime
                times[(name, w)].append((wall, cpu))
                for f in ("summary.json", "report.md"):
                    shutil.copyfile(out / f, keep / f"{name}-{w}-{f}")
                print(f"  round {r + 1}: {name} --workers {w}: {wall:.1f} s wall, {cpu:.1f} s CPU "
                      f"(load average {os.getloadavg()[0]:.1f}, {time.strftime('%H:%M')})", flush=True)
        first = trees[0][0]
        ref = {f: (keep / f"{first}-{workers[0]}-{f}").read_bytes() for f in ("summary.json", "report.md")}
        base = statistics.median(t for t, _ in times[(first, workers[0])])
        print(f"\nseed {seed}, {rounds} rounds; ratio: {first} --workers {workers[0]}'s median wall time / this one's")
        for (name, w), ts in times.items():
            med = statistics.median(t for t, _ in ts)
            same = all((keep / f"{name}-{w}-{f}").read_bytes() == ref[f] for f in ref)
            print(f"{name} --workers {w}: median {med:.1f} s (min {min(t for t, _ in ts):.1f}), "
                  f"CPU {statistics.median(c for _, c in ts):.1f} s, ratio {base / med:.2f}; summary.json and "
                  f"report.md {'identical to' if same else 'DIFFER from'} {first} --workers {workers[0]}'s")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


_PROBE = """
import sys, time, atexit
from dwl_cli.core import jit
spent = [0.0, 0.0, ""]
def timed(f, name):
    def call(*a):
        t = time.perf_counter()
        try:
            return f(*a)
        finally:
            took = time.perf_counter() - t
            spent[0] += took
            if took > spent[1]:
                spent[1:] = [took, name]
    return call
for name in ("episode", "teach", "drive", "step", "observe", "policy_predict", "selection", "locate", "cast"):
    if hasattr(jit, name):  # an older tree has fewer
        setattr(jit, name, timed(getattr(jit, name), name))
out = sys.argv.pop(1)
atexit.register(lambda: open(out, "w").write(repr(spent)))
from dwl_cli.cli import main
sys.argv = ["dwl", *sys.argv[1:]]
main()
"""


def floor(rounds: int) -> None:
    """The default reproduce's wall time against the time spent in its compiled calls, and a plain run's."""
    tmp = Path(tempfile.mkdtemp(prefix="dwl-bench-"))
    args = ["reproduce", "--out", str(tmp / "results"), "--workers", "1", "--quiet", "--json"]
    ratios, overhead = [], []
    try:
        for r in range(rounds):
            for probe in (True, False) if r % 2 == 0 else (False, True):
                shutil.rmtree(tmp / "results", ignore_errors=True)
                spent = tmp / "spent"
                cmd = [sys.executable, "-c", _PROBE, str(spent), *args] if probe else [sys.executable, "-m", "dwl_cli", *args]
                t0 = time.perf_counter()
                subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, cwd=tmp)
                wall = time.perf_counter() - t0
                if probe:
                    compiled, longest, which = eval(spent.read_text())
                    ratios.append(wall / compiled)
                    print(f"  round {r + 1}: timed run {wall:.1f} s wall, compiled calls {compiled:.1f} s "
                          f"(the longest {1000 * longest:.0f} ms, jit.{which}), ratio {wall / compiled:.2f} "
                          f"(load average {os.getloadavg()[0]:.1f})", flush=True)
                    probed = wall
                else:
                    plain = wall
                    print(f"  round {r + 1}: plain run {wall:.1f} s wall", flush=True)
            overhead.append(probed / plain)
        print(f"\ndwl reproduce (one seed) / its compiled calls: median {statistics.median(ratios):.2f} "
              f"(min {min(ratios):.2f}) over {rounds} rounds; timed run / plain run: median {statistics.median(overhead):.2f}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="no `dwl reproduce` process; small phases (a smoke run)")
    ap.add_argument("--tree", action="append", default=[], metavar="NAME=DIR",
                    help="a source tree to run side by side with the others (twice or more)")
    ap.add_argument("--rounds", type=int, default=3, help="with --tree: rounds of alternate runs")
    ap.add_argument("--seed", type=int, default=0, help="with --tree: the seed reproduced")
    ap.add_argument("--floor", action="store_true", help="the default reproduce against its compiled calls' time")
    args = ap.parse_args()
    print(f"bench_reproduce.py{' --quick' if args.quick else ''}: {machine()}")
    if args.floor:
        floor(args.rounds)
        return
    if args.tree:
        trees = [tuple(t.split("=", 1)) for t in args.tree]
        if len(trees) < 2 or any(len(t) != 2 for t in trees):
            ap.error("--tree: give two or more, each NAME=DIR")
        side_by_side(trees, args.workers, args.rounds, args.seed)  # type: ignore[arg-type]
        return
    for w in [] if args.quick else args.workers:
        best = min(timed_reproduce(w) for _ in range(args.repeat))
        print(f"dwl reproduce, one seed, --workers {w}: {best:.1f} s")
    times = phase_times(args.quick)
    total = sum(times.values())
    for name, t in times.items():
        print(f"  {name}: {t:.1f} s ({100 * t / total:.0f}%)")


if __name__ == "__main__":
    main()
