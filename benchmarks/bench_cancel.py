"""How long a Ctrl-C takes to stop a command mid-run, on a big store (the compiled loop checks between calls).

    python benchmarks/bench_cancel.py [--points 1000000] [--rounds 3] [--after 6] [--dir DIR]
    python benchmarks/bench_cancel.py --random --load 8 --rounds 5 [--tree before=/work/main --tree after=.]

The store is bench_practice.py's (tiled demonstrations with 1% noise, h by cross-validation).  Each
round starts ``dwl evaluate --runs 40`` and ``dwl practice --runs 60`` in turn, sends SIGINT ``--after``
seconds later (imports and the store's reading done, the runs stepping), and times the signal to the
process's exit; the exit code must be 130.  Printed: every latency, their median and maximum.  The
commands get Ctrl-C's default disposition even where this script runs with SIGINT ignored (started with
``&`` from a script, or ``nohup``), whose children would otherwise inherit it and, as dwl does there,
ignore the signal.

``--random``: a small store (`dwl demonstrate`'s defaults) and short commands (evaluate, practice, reproduce,
weigh), each sent SIGINT at a uniformly random moment of its first ``--after`` seconds (start-up and imports,
numba's first load, the runs, a commit, the end of the command); a command that ended before its signal is
not counted.  ``--load N`` runs N busy processes meanwhile (killed when the benchmark ends, whatever ends it);
every ``--tree NAME=DIR`` (default: this tree) runs each command in turn, the trees alternating.  Printed per
tree: n, median and maximum, the count over 1 s and the count that exited without the one ``dwl:`` line.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench_practice import build
from machine import machine

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = (["evaluate", "--runs", "40"], ["practice", "--runs", "60"])
SHORT = (["evaluate", "--runs", "4"], ["practice", "--runs", "2"], ["reproduce", "--practice-runs", "3", "--eval-runs", "2"],
         ["weigh", "--method", "shapley", "--runs", "2"])
"""--random's commands: each a few seconds on a loaded machine (reproduce: ``--out`` beside the store)."""


def latency(store: Path, args: list[str], after: float) -> tuple[float, int]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "dwl_cli", *args, "--store", str(store), "-q"], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=store.parent,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    time.sleep(after)
    t = time.perf_counter()
    proc.send_signal(signal.SIGINT)
    rc = proc.wait()
    return time.perf_counter() - t, rc


def interrupt(tree: Path, store: Path, args: list[str], at: float) -> tuple[float, int, str] | None:
    """``dwl ARGS`` of ``tree`` sent SIGINT ``at`` s after it started: (signal to exit in s, exit code, last
    stderr line), or None if it had ended before."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    where = ["--out", str(store.parent / "out")] if args[0] == "reproduce" else ["--store", str(store)]
    proc = subprocess.Popen([sys.executable, "-m", "dwl_cli", *args, *where, "-q"], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, cwd=store.parent, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        proc.wait(at)
    except subprocess.TimeoutExpired:
        t = time.perf_counter()
        proc.send_signal(signal.SIGINT)
        rc = proc.wait()
        took = time.perf_counter() - t
        lines = proc.stderr.read().strip().splitlines()
        return took, rc, lines[-1] if lines else ""
    proc.stderr.read()
    return None


def random_rounds(args: argparse.Namespace, d: Path) -> None:
    trees = [(n, Path(p).resolve()) for n, p in (t.split("=", 1) for t in args.tree)] or [("this tree", ROOT)]
    base = d / "base"
    if not base.exists():
        subprocess.run([sys.executable, "-m", "dwl_cli", "demonstrate", "--store", str(base), "-q"], check=True,
                       env=dict(os.environ, PYTHONPATH=str(trees[0][1])), stdout=subprocess.DEVNULL)
    rng = random.Random(args.seed)
    got: dict[str, list[tuple[float, int, str]]] = {n: [] for n, _ in trees}
    for r in range(args.rounds):
        for cmd in SHORT:
            at = rng.uniform(0.0, args.after)  # one moment for every tree: the same work interrupted
            for name, tree in trees if r % 2 == 0 else trees[::-1]:
                work = d / "work"
                subprocess.run(["rm", "-rf", str(work), str(d / "out")], check=True)
                subprocess.run(["cp", "-r", str(base), str(work)], check=True)
                res = interrupt(tree, work, cmd, at)
                if res is None:
                    print(f"  round {r + 1} {name}: dwl {cmd[0]} ended before SIGINT at {at:.2f} s", flush=True)
                    continue
                got[name].append(res)
                print(f"  round {r + 1} {name}: dwl {cmd[0]} SIGINT at {at:.2f} s: exit after {1000 * res[0]:.0f} ms, "
                      f"code {res[1]}, {res[2]!r} (load {os.getloadavg()[0]:.1f})", flush=True)
    print()
    for name, res in got.items():
        if not res:
            print(f"{name}: none interrupted")
            continue
        took = [t for t, _, _ in res]
        silent = sum(not line.startswith("dwl:") for _, _, line in res)
        print(f"{name}: n {len(res)}, median {1000 * statistics.median(took):.0f} ms, max {1000 * max(took):.0f} ms, "
              f"over 1 s {sum(t > 1 for t in took)}, without the message {silent}, exit codes "
              f"{sorted({rc for _, rc, _ in res})}")


def busy() -> None:
    while True:
        pass


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--after", type=float, default=6.0)
    ap.add_argument("--dir", type=Path, default=None)
    ap.add_argument("--random", action="store_true", help="SIGINT at random moments of short commands (docstring)")
    ap.add_argument("--load", type=int, default=0, help="busy processes to run meanwhile")
    ap.add_argument("--tree", action="append", default=[], metavar="NAME=DIR", help="--random: a dwl tree to time")
    ap.add_argument("--seed", type=int, default=0, help="--random: seed of the moments")
    args = ap.parse_args()
    print(f"bench_cancel.py: {machine()}")
    d = args.dir or Path(tempfile.mkdtemp(prefix="dwl-bench-"))
    d.mkdir(parents=True, exist_ok=True)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # `timeout` ends it: the load processes end too
    load = [multiprocessing.Process(target=busy, daemon=True) for _ in range(args.load)]
    for p in load:
        p.start()
    try:
        if args.random:
            random_rounds(args, d)
        else:
            fixed_rounds(args, d)
    finally:
        for p in load:
            p.kill()
            p.join()


def fixed_rounds(args: argparse.Namespace, d: Path) -> None:
    base = build(d, args.points, ROOT)
    got: list[float] = []
    for r in range(args.rounds):
        for cmd in COMMANDS:
            work = d / "work"
            subprocess.run(["rm", "-rf", str(work)], check=True)
            subprocess.run(["cp", "-r", str(base), str(work)], check=True)
            took, rc = latency(work, cmd, args.after)
            got.append(took)
            print(f"  round {r + 1}: dwl {' '.join(cmd)} at {args.points:,} points: Ctrl-C to exit {1000 * took:.0f} ms, "
                  f"exit {rc} (load average {os.getloadavg()[0]:.1f})", flush=True)
    print(f"\nCtrl-C to exit: median {1000 * statistics.median(got):.0f} ms, max {1000 * max(got):.0f} ms")


if __name__ == "__main__":
    main()
