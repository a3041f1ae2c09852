"""How long a Ctrl-C takes to stop a command mid-run, on a big store (the compiled loop checks between calls).

    python benchmarks/bench_cancel.py [--points 1000000] [--rounds 3] [--after 6] [--dir DIR]

The store is bench_practice.py's (tiled demonstrations with 1% noise, h by cross-validation).  Each
round starts ``dwl evaluate --runs 40`` and ``dwl practice --runs 60`` in turn, sends SIGINT ``--after``
seconds later (imports and the store's reading done, the runs stepping), and times the signal to the
process's exit; the exit code must be 130.  Printed: every latency, their median and maximum.  The
commands get Ctrl-C's default disposition even where this script runs with SIGINT ignored (started with
``&`` from a script, or ``nohup``), whose children would otherwise inherit it and, as dwl does there,
ignore the signal.
"""

from __future__ import annotations

import argparse
import os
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--after", type=float, default=6.0)
    ap.add_argument("--dir", type=Path, default=None)
    args = ap.parse_args()
    print(f"bench_cancel.py: {machine()}")
    d = args.dir or Path(tempfile.mkdtemp(prefix="dwl-bench-"))
    d.mkdir(parents=True, exist_ok=True)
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
