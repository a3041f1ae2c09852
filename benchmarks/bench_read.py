"""Reading a whole store for practice (its summary and every point), as a fresh process, for two dwl trees
side by side: each tree's code on a store it wrote, run alternately.

    python benchmarks/bench_read.py --tree OLD_TREE OLD_STORE --tree NEW_TREE NEW_STORE [--repeat 7]

Each sample is a fresh ``python -c`` started in the tree (so it imports that tree's dwl_cli) that times,
from before ``from dwl_cli import store`` to the end: the store's summary and ``all_points`` read from one
snapshot.  The two stores should hold the same experiment (e.g. ``bench_commit.py --keep`` of each tree).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
from pathlib import Path

from machine import machine

CHILD = """
import time
t = time.perf_counter()
from dwl_cli import store
with store.snapshot({path!r}) as snap:
    s = snap.summary()
    n = sum(len(o) for o, _ in snap.all_points().values())
print(time.perf_counter() - t, len(s.runs), n)
"""


def sample(tree: Path, path: Path) -> tuple[float, int, int]:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run([sys.executable, "-c", CHILD.format(path=str(path))], cwd=tree, env=env, check=True,
                         capture_output=True, text=True).stdout.split()
    return float(out[0]), int(out[1]), int(out[2])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tree", nargs=2, action="append", metavar=("TREE", "STORE"), required=True)
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    pairs = [(Path(t).resolve(), Path(s).resolve()) for t, s in args.tree]
    print(machine())
    times: list[list[float]] = [[] for _ in pairs]
    for r in range(args.repeat):
        for i in (range(len(pairs)) if r % 2 == 0 else reversed(range(len(pairs)))):
            t, runs, points = sample(*pairs[i])
            times[i].append(t)
            if r == 0:
                print(f"{pairs[i][0]}: {runs} runs, {points} points")
    for (tree, _), ts in zip(pairs, times):
        print(f"{str(tree):40s} median {statistics.median(ts):.3f} s (min {min(ts):.3f})")
    if len(pairs) == 2:
        ratio = [b / a for a, b in zip(*times)]
        print(f"second / first, sample by sample: median {statistics.median(ratio):.2f}x (min {min(ratio):.2f}x, "
              f"max {max(ratio):.2f}x)")


if __name__ == "__main__":
    main()
