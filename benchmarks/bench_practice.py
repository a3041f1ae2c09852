"""What one `dwl practice` run costs as the store grows: per run at ``--points`` 10k and 1M, and where it goes.

    python benchmarks/bench_practice.py [--points 10000 1000000] [--runs 4] [--rounds 5] [--dir DIR]
                                        [--tree NAME=CHECKOUT ...]

A store of N points is built through the store API (not measured): the paper track, the robot and the
policy (its cross-validated h) of a ``dwl demonstrate --seed 1`` store, and three sources T, C, A
(teacher, confirmation, advice: 60/20/20% of N), each a scripted demonstration repeated to its share
and jittered by 1% in observation space (as ``benchmarks/sidebyside.py`` builds them).

Each measurement is a fresh child process, on a fresh copy of the store, running ``practice(path,
runs=R)`` (the library call behind `dwl practice --runs R`) of the tree given (``--tree``: each
checkout's ``dwl_cli`` by ``PYTHONPATH``; default this checkout). Its first run also verifies the
store (every data file's SHA-256, once a process) and is reported apart; the later runs give the
cost **per run**, split by timers wrapped around the tree's own functions:

* **build**: the policy's construction, ``KernelPolicy(config, points)`` from every point, or its
  extension by the last run's points (``KernelPolicy.extended``, core/policy.py), wherever it is called;
* **simulate**: the rest of ``practice_run`` (the episode's steps, the advisor, the update);
* **store**: everything else: the transaction (summary, points, trust), the commit and its data file.

For scale, each child also times **copy floor**: one copy of every point (obs and act into one (7, n)
array, as a policy that keeps the points side by side must make if it is built again each run).

The trees and the sizes are measured alternately (``--rounds`` rounds); every figure is a ratio of the
medians over rounds, with the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from machine import machine

ROOT = Path(__file__).resolve().parents[1]

_BUILD = """
import shutil, sys
from pathlib import Path
import numpy as np
from dwl_cli import store
from dwl_cli.app.demonstrate import demonstrate
from dwl_cli.core.models import RobotConfig
from dwl_cli.core.teachers import demonstrate_scripted
from dwl_cli.core.track import Track
from dwl_cli.files.loaders import load_profile
out, n = Path(sys.argv[1]), int(sys.argv[2])
demo = out.parent / "demo"
if not demo.is_dir():
    demonstrate(demo, seed=1)
s = store.read_summary(demo)
track = Track(s.track)
demos = demonstrate_scripted(load_profile("expert"), track, s.robot, 0, range(1, 4))
rng = np.random.default_rng(0)


def change(tx):
    for (name, kind, share), d in zip((("T", "teacher", 0.6), ("C", "confirmation", 0.2), ("A", "advice", 0.2)), demos):
        m = int(n * share)
        reps = -(-m // d.episode.steps)
        obs = np.tile(d.episode.obs, (reps, 1))[:m] * (1 + 0.01 * rng.standard_normal((m, 5)))
        obs = np.clip(obs, s.policy.obs_low, s.policy.obs_high)
        tx.add_source(name, kind, "tiled demonstrations (benchmarks/bench_practice.py)", log_weight=0.0)
        tx.add_points(name, obs, np.tile(d.episode.act, (reps, 1))[:m])


store.transaction(out, change, create=(s.track, s.robot, s.policy))
"""

_CHILD = """
import json, sys, time
from pathlib import Path
t0 = time.perf_counter()
from dwl_cli.app import practice as app
from dwl_cli.core import practice as core
clock = {"build": 0.0, "run": 0.0, "build in run": 0.0}
marks = []


def timed(fn, key):
    def wrapper(*a, **k):
        t = time.perf_counter()
        try:
            return fn(*a, **k)
        finally:
            clock[key] += time.perf_counter() - t
    return wrapper


from dwl_cli.core import policy
depth = [0]


def built(fn):
    def wrapper(*a, **k):  # the outermost construction or extension of a policy: nested ones are in it
        depth[0] += 1
        t = time.perf_counter()
        try:
            return fn(*a, **k)
        finally:
            depth[0] -= 1
            if not depth[0]:
                clock["build"] += time.perf_counter() - t
    return wrapper


policy.KernelPolicy.__init__ = built(policy.KernelPolicy.__init__)
if hasattr(policy.KernelPolicy, "extended"):
    policy.KernelPolicy.extended = built(policy.KernelPolicy.extended)
def run_timed(fn):
    def wrapper(*a, **k):  # the practice run, and the part of the build inside it
        b = clock["build"]
        try:
            return timed(fn, "run")(*a, **k)
        finally:
            clock["build in run"] += clock["build"] - b
    return wrapper


app.practice_run = run_timed(app.practice_run)


def on_run(row):
    marks.append((time.perf_counter(), dict(clock), row.steps))


t = time.perf_counter()
app.practice(Path(sys.argv[1]), runs=int(sys.argv[2]), seed=1, on_run=on_run)
runs, last = [], (t, dict.fromkeys(clock, 0.0), 0)
for m in marks:
    total, build, inside = m[0] - last[0], m[1]["build"] - last[1]["build"], m[1]["run"] - last[1]["run"]
    built_in = m[1]["build in run"] - last[1]["build in run"]
    runs.append({"total": total, "build": build, "simulate": inside - built_in, "store": total - inside - (build - built_in),
                 "steps": m[2]})
    last = m
import numpy as np
from dwl_cli import store
points = store.read_all_points(Path(sys.argv[1]))
n = sum(len(o) for o, _ in points.values())
floor = []
for _ in range(3):
    t1 = time.perf_counter()
    out, lo = np.empty((7, n)), 0
    for o, a in points.values():
        out[:5, lo:lo + len(o)], out[5:, lo:lo + len(o)] = o.T, a.T
        lo += len(o)
    floor.append(time.perf_counter() - t1)
print(json.dumps({"imports": t - t0, "runs": runs, "floor": min(floor)}))
"""


def build(d: Path, n: int, tree: Path) -> Path:
    out = d / f"points{n}"
    if not out.is_dir():
        env = dict(os.environ, PYTHONPATH=str(tree))
        subprocess.run([sys.executable, "-c", _BUILD, str(out), str(n)], check=True, env=env, cwd=d)
    return out


def measure(store_dir: Path, runs: int, tree: Path, scratch: Path) -> dict:
    """One child's figures: a fresh copy of ``store_dir`` practised ``runs`` times by ``tree``."""
    work = scratch / "work"
    shutil.rmtree(work, ignore_errors=True)
    shutil.copytree(store_dir, work)
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", _CHILD, str(work), str(runs)], check=True, env=env,
                         capture_output=True, text=True, cwd=scratch)
    shutil.rmtree(work, ignore_errors=True)
    return json.loads(out.stdout.splitlines()[-1])


PARTS = ("total", "store", "build", "simulate")
EXTRA = ("first store", "copy floor")


def per_run(got: dict) -> dict[str, float]:
    """Seconds per run of each part, over the runs after the first (which verifies the store)."""
    later = got["runs"][1:] or got["runs"]
    out = {k: statistics.mean(r[k] for r in later) for k in PARTS}
    out["steps"] = statistics.mean(r["steps"] for r in later)
    out["first store"] = got["runs"][0]["store"]
    out["copy floor"] = got["floor"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", type=int, nargs="+", default=[10_000, 1_000_000])
    ap.add_argument("--runs", type=int, default=4, help="practice runs a measurement (the first is reported apart)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--dir", type=Path, default=None, help="build the stores here and keep them (reused if there)")
    ap.add_argument("--tree", action="append", default=[], help="NAME=CHECKOUT (repeatable; default: this one)")
    args = ap.parse_args()
    trees = {k: Path(v).resolve() for k, v in (t.split("=", 1) for t in args.tree)} or {"this": ROOT}
    print(f"bench_practice: {', '.join(f'{k} = {v}' for k, v in trees.items())}\n{machine()}\n")
    d = args.dir or Path(tempfile.mkdtemp(prefix="dwl-bench-practice-"))
    d.mkdir(parents=True, exist_ok=True)
    sizes = sorted(args.points)
    try:
        stores = {n: build(d, n, next(iter(trees.values()))) for n in sizes}
        scratch = d / "scratch"
        scratch.mkdir(exist_ok=True)
        res: dict[tuple[str, int], list[dict]] = {(t, n): [] for t in trees for n in sizes}
        loads = []
        for r in range(args.rounds):
            order = [(t, n) for t in trees for n in sizes]
            for t, n in (order if r % 2 == 0 else order[::-1]):
                res[t, n].append(per_run(measure(stores[n], args.runs, trees[t], scratch)))
            loads.append(os.getloadavg()[0])
            print(f"round {r + 1}/{args.rounds} done, load {loads[-1]:.2f}", flush=True)
        print(f"\nseconds per run (runs 2-{args.runs} of each child), median over {args.rounds} rounds; "
              f"load {min(loads):.2f}-{max(loads):.2f}\n(first store: the first run's store part, which verifies "
              f"the store; copy floor: one copy of every point)\n")
        print(f"{'tree':8s} {'points':>9s} {'steps':>6s}" + "".join(f"{k:>12s}" for k in (*PARTS, *EXTRA)))
        for (t, n), v in res.items():
            print(f"{t:8s} {n:9d} {statistics.median(x['steps'] for x in v):6.0f}"
                  + "".join(f"{statistics.median(x[k] for x in v):12.4f}" for k in (*PARTS, *EXTRA)))
        small, big = sizes[0], sizes[-1]
        print(f"\nper run at {big} points / at {small}, each round's pair (median, min-max):")
        for t in trees:
            for k in (*PARTS, "copy floor"):
                q = [b[k] / a[k] for a, b in zip(res[t, small], res[t, big]) if a[k] > 0]
                print(f"  {t:8s} {k:10s} {statistics.median(q):6.2f}x ({min(q):.2f}-{max(q):.2f})")
            print(f"  {t:8s} at {big} points, each part / the whole run at {small}, each round's pair (median, min-max):")
            for k in (*PARTS, "copy floor"):
                q = [b[k] / a["total"] for a, b in zip(res[t, small], res[t, big])]
                print(f"  {t:8s} {k:10s} {statistics.median(q):6.2f}x ({min(q):.2f}-{max(q):.2f})")
        names = list(trees)
        for other in names[1:]:
            print(f"\n{names[0]} / {other}, per run, same size and round (median, min-max):")
            for n in sizes:
                for k in PARTS:
                    q = [a[k] / b[k] for a, b in zip(res[names[0], n], res[other, n]) if b[k] > 0]
                    print(f"  {n:9d} {k:9s} {statistics.median(q):6.2f}x ({min(q):.2f}-{max(q):.2f})")
    finally:
        if args.dir is None:
            shutil.rmtree(d, ignore_errors=True)


if __name__ == "__main__":
    main()
