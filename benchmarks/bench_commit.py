"""What a store costs as it grows: a practice commit, reading for practice, `dwl check` and `dwl info` at
10 and 1,000 stored runs, the sizes measured alternately.

    python benchmarks/bench_commit.py [--sizes 10 1000] [--repeat 5] [--keep DIR] [--trees NAME=CHECKOUT ...]

The stores are built fast, not practised: a seed store is made by `dwl demonstrate` and one `dwl practice`
run (the paper's track); a store of N runs is the seed store with its practice run, feedback points and
feedback record committed again, one commit each, until it has N runs (so it has N commits and data files,
as a practised store has).

* **commit**: what `dwl practice` does for one run less the simulation, in this process after a first
  commit (so the store is verified and its files cached): one transaction that reads the summary and every
  point, adds the run, its feedback points and record and the new weights, and reads the summary back.
* **commit (process)**: the same commit as the first one of a fresh process (interpreter start and imports
  included): it verifies the store (every entry and data file) once, as every process's first commit does.
* **read for practice (process)**: a fresh process reading the summary and every point (practice's inputs).
* **check (process)**, **info (process)**: `dwl check` and `dwl info --json` as a user runs them.

Every figure is the median (and min) of ``--repeat`` rounds; each round measures every size in turn.

With ``--trees`` (two or more checkouts, say the main branch and this one) the script instead measures the
trees side by side on a copy of the smallest store, in turn, one fresh process each a round: the **commit**
above (the median of 5 in the process, after a first one), **practice - its run**, and how many times a
commit builds a store summary from its catalog (``summary_of``, counted by a wrapper).
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from machine import machine

TREE = Path(__file__).resolve().parents[1]
KINDS = {"C": "confirmation", "A": "advice"}


def seed_store(d: Path) -> Path:
    from dwl_cli.app.demonstrate import demonstrate
    from dwl_cli.app.practice import practice

    path = d / "seed"
    demonstrate(path, seed=1)
    practice(path, runs=1, seed=1)
    return path


def practice_result(path: Path, run_id: int = 2):
    """The stored practice run ``run_id`` as a finished PracticeResult (trace, feedback points, weights after)."""
    from dwl_cli import store
    from dwl_cli.core.practice import PracticeResult

    with store.snapshot(path) as snap:
        trace, points, origins = snap.run(run_id), snap.all_points(), snap.point_origins()
        feedback = snap.records("feedback")[-1]
    new_data = {}
    for name, (o_run, o_step) in origins.items():
        if (rows := o_run == run_id).any():
            new_data[name] = (points[name][0][rows], points[name][1][rows], o_step[rows])
    weights = dict(zip(trace.source_names, map(float, trace.log_weights_after)))
    return PracticeResult(trace, feedback, new_data, (), weights)


def commit(path: Path, res) -> None:
    """One practice commit of ``res``: the loop body of :func:`dwl_cli.app.practice.practice` less the run."""
    from dwl_cli import store
    from dwl_cli.app.practice import _learner_inputs, commit_feedback, practice_row

    def change(tx):
        s, points, log_w = _learner_inputs(tx, path)
        run_id = tx.next_run_id()
        assert [r.history_entry() for r in s.runs if r.kind == "practice"] and len(points) == 3 and log_w
        tx.add_run(replace(res.trace, run_index=run_id))
        new_points = commit_feedback(tx, run_id, res.new_data, KINDS, res.log_weights)
        tx.put_record("feedback", dict(res.feedback, run=run_id))
        practice_row(tx, run_id, res.trace.episode, new_points)

    store.transaction(path, change)


def grown(seed: Path, out: Path, runs: int, res) -> Path:
    shutil.copytree(seed, out)
    from dwl_cli import store

    while len(store.read_summary(out).runs) < runs:
        commit(out, res)
    return out


def practice_rest(path: Path) -> float:
    """Seconds of one `dwl practice` run (library call) outside its simulation."""
    from dwl_cli.app import practice as app

    inside: list[float] = []
    real = app.practice_run

    def timed(*a, **k):
        t = time.perf_counter()
        try:
            return real(*a, **k)
        finally:
            inside.append(time.perf_counter() - t)

    app.practice_run = timed
    try:
        t = time.perf_counter()
        app.practice(path, runs=1, seed=1)
        return time.perf_counter() - t - sum(inside)
    finally:
        app.practice_run = real


_CHILD = """
import sys, time
from pathlib import Path
sys.path.insert(0, {bench!r})
t = time.perf_counter()
from dwl_cli import store
p = Path({path!r})
if {task!r} == "read":
    with store.snapshot(p) as snap:
        snap.summary(); snap.all_points()
else:
    import bench_commit
    bench_commit.commit(p, bench_commit.practice_result(Path({seed!r})))
print(time.perf_counter() - t)
"""


def in_child(task: str, path: Path, seed: Path) -> float:
    """Seconds a fresh process spends on ``task`` (its imports included, the interpreter's start not)."""
    code = _CHILD.format(bench=str(Path(__file__).parent), path=str(path), seed=str(seed), task=task)
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, cwd=TREE)
    return float(out.stdout.split()[-1])


_SIDE = """
import json, shutil, statistics, sys, time
from pathlib import Path
sys.path.insert(0, {bench!r})
import bench_commit
from dwl_cli.store import reader, writer
reads, spent = [0], [0.0]
for module in (reader, writer):
    def counted(*a, real=module.summary_of, **k):
        reads[0] += 1
        t = time.perf_counter()
        try:
            return real(*a, **k)
        finally:
            spent[0] += time.perf_counter() - t
    module.summary_of = counted
p = Path({path!r})
res = bench_commit.practice_result(Path({seed!r}))
bench_commit.commit(p, res)
times = []
reads[0], spent[0] = 0, 0.0
for _ in range(5):
    t = time.perf_counter()
    bench_commit.commit(p, res)
    times.append(time.perf_counter() - t)
per_commit, in_summaries = reads[0] / 5, spent[0] / 5
rest = bench_commit.practice_rest(p)
print(json.dumps({{"commit": statistics.median(times), "reads": per_commit, "summaries": in_summaries, "rest": rest}}))
"""


def side_by_side(trees: dict[str, Path], store: Path, seed: Path, rounds: int) -> None:
    """The commit of each tree in ``trees``, in turn, one fresh process a tree a round, on copies of ``store``."""
    import json
    import os

    got: dict[str, list[dict]] = {t: [] for t in trees}
    loads = []
    for r in range(rounds):
        for t in (list(trees) if r % 2 == 0 else list(trees)[::-1]):
            work = store.parent / "side"
            shutil.rmtree(work, ignore_errors=True)
            shutil.copytree(store, work)
            code = _SIDE.format(bench=str(Path(__file__).parent), path=str(work), seed=str(seed))
            env = dict(os.environ, PYTHONPATH=str(trees[t]))
            out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, env=env,
                                 cwd=store.parent)
            got[t].append(json.loads(out.stdout.splitlines()[-1]))
            shutil.rmtree(work, ignore_errors=True)
        loads.append(os.getloadavg()[0])
    print(f"\n{rounds} rounds, the trees in turn; load {min(loads):.2f}-{max(loads):.2f}\n")
    for t, v in got.items():
        print(f"{t:10s} summaries built a commit {v[0]['reads']:.1f}, in {statistics.median(x['summaries'] for x in v):.5f} s; "
              f"commit {statistics.median(x['commit'] for x in v):.4f} s, "
              f"practice - its run {statistics.median(x['rest'] for x in v):.4f} s (medians)")
    names = list(trees)
    for other in names[1:]:
        for k, label in (("summaries", "building summaries"), ("commit", "commit"), ("rest", "practice - its run")):
            q = [a[k] / b[k] for a, b in zip(got[names[0]], got[other])]
            print(f"{label}: {names[0]} / {other} {statistics.median(q):.2f}x ({min(q):.2f}-{max(q):.2f}), "
                  f"each round's pair")


def process(*args: str) -> float:
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "dwl_cli", *args], check=True, stdout=subprocess.DEVNULL, cwd=TREE)
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 1000])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--keep", type=Path, default=None, help="build the stores here and keep them (reused if there)")
    ap.add_argument("--trees", nargs="+", default=None, help="NAME=CHECKOUT ...: measure these side by side")
    args = ap.parse_args()
    import dwl_cli

    print(f"bench_commit: dwl from {Path(dwl_cli.__file__).parent}\n{machine()}\n")
    d = args.keep or Path(tempfile.mkdtemp(prefix="dwl-bench-commit-"))
    d.mkdir(parents=True, exist_ok=True)
    sizes = sorted(args.sizes)
    try:
        t = time.perf_counter()
        seed = d / "seed" if (d / "seed").is_dir() else seed_store(d)
        res = practice_result(seed)
        stores = {n: d / f"runs{n}" if (d / f"runs{n}").is_dir() else grown(seed, d / f"runs{n}", n, res) for n in sizes}
        print(f"stores of {', '.join(map(str, sizes))} runs ready in {time.perf_counter() - t:.1f} s "
              f"({res.trace.episode.steps} steps a run, {sum(len(v[0]) for v in res.new_data.values())} feedback points a run)")
        for n, p in stores.items():
            size = sum(f.stat().st_size for f in p.rglob("*") if f.is_file())
            print(f"  {n:5d} runs: {size / 2**20:7.1f} MiB in {sum(1 for _ in (p / 'data').iterdir())} data files")
        if args.trees:
            trees = {k: Path(v).resolve() for k, v in (t.split("=", 1) for t in args.trees)}
            side_by_side(trees, stores[sizes[0]], seed, args.repeat)
            return
        tasks = {"commit": lambda p: commit(p, res), "commit (process)": lambda p: in_child("commit", p, seed),
                 "practice - its run": practice_rest, "read for practice (process)": lambda p: in_child("read", p, seed),
                 "check (process)": lambda p: process("check", "--store", str(p)),
                 "info (process)": lambda p: process("info", "--store", str(p), "--json")}
        for fn in tasks.values():
            fn(stores[sizes[0]])
        for p in stores.values():  # this process's first commit to each store verifies it
            commit(p, res)
        times: dict[str, dict[int, list[float]]] = {k: {n: [] for n in sizes} for k in tasks}
        for r in range(args.repeat):
            for name, fn in tasks.items():
                for n in (sizes if r % 2 == 0 else sizes[::-1]):
                    t = time.perf_counter()
                    got = fn(stores[n])
                    times[name][n].append(got if isinstance(got, float) else time.perf_counter() - t)
        print(f"\nseconds, median (min) of {args.repeat} rounds\n")
        print(f"{'':30s}" + "".join(f"{f'{n} runs':>20s}" for n in sizes))
        for name in tasks:
            print(f"{name:30s}" + "".join(f"{statistics.median(v):11.4f} ({min(v):6.4f})" for v in times[name].values()))
        small, big = sizes[0], sizes[-1]
        print()
        for name in tasks:
            ratio = [b / a for a, b in zip(times[name][small], times[name][big])]
            print(f"{name} at {big} runs / at {small} runs, measured alternately: {statistics.median(ratio):.2f}x "
                  f"(min {min(ratio):.2f}x)")
    finally:
        if args.keep is None:
            shutil.rmtree(d, ignore_errors=True)


if __name__ == "__main__":
    main()
