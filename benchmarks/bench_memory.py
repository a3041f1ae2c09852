"""Peak memory of `dwl evaluate` on a big store and of `dwl demonstrate` importing a big CSV (issue 16, item 5).

    python benchmarks/bench_memory.py [--quick] [--points 5000000] [--pairs 1000000] [--runs 20] [--dir DIR]
                                      [--tree CHECKOUT]

1. A store of ``--points`` synthetic points in three sources (T, C, A: 60/20/20%) is built through the
   store API (not measured), then ``dwl evaluate --store S --runs R`` runs in a child process: its
   peak resident memory (``ru_maxrss``) divided by the store's size on disk.  Target: within 2x.
2. ``--pairs`` synthetic (z, a) pairs are written to a CSV file, then ``dwl demonstrate --teacher file
   --teacher-file pairs.csv`` (h by cross-validation, the default) imports them into a new store in a
   child process: its peak resident memory.  Target: under 500 MB.
3. For scale: the peak resident memory of ``python -c 'import numpy'``, of ``import numba``, of
   importing dwl's compiled loops (``dwl_cli.core.jit``), and of ``dwl evaluate --runs 20`` on a store
   of one demonstration: the floor every evaluation pays, whatever the store's size.

The points are uniform within the observation and action bounds (the flag 0, 0.5 or 1), so a run
ends within a few seconds of simulated time (the robot drives about the mean action and leaves the
track): the memory is that of a long run's, the time is not.  Each measured command is the only child
of a fresh wrapper process, so its ``ru_maxrss`` is its own.  With ``--dir`` the files are kept there
and reused (delete them to rebuild); otherwise they go to a temporary directory, removed at the end.
``--tree`` measures another checkout of dwl (say, the main branch, for a before / after).  MB here is
10^6 bytes (``ru_maxrss`` is in KiB on Linux).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from machine import machine

ROOT = Path(__file__).resolve().parents[1]
DWL = [sys.executable, "-m", "dwl_cli"]
_WRAP = ("import resource, subprocess, sys; r = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL); "
         "print(r.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)")
_BUILD = """
import sys
import numpy as np
from dwl_cli import store
from dwl_cli.core.models import PolicyConfig, RobotConfig
from dwl_cli.files.loaders import load_track
path, n, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
robot = RobotConfig()
policy = PolicyConfig.for_robot(robot, 0.05)
rng = np.random.default_rng(seed)


def change(tx):
    for name, kind, share in (("T", "teacher", 0.6), ("C", "confirmation", 0.2), ("A", "advice", 0.2)):
        tx.add_source(name, kind, "synthetic points (benchmarks/bench_memory.py)", log_weight=0.0)
        m = int(n * share)
        lo, hi = np.array(policy.obs_low), np.array(policy.obs_high)
        obs = lo + rng.random((m, 5)) * (hi - lo)
        obs[:, 4] = rng.integers(0, 3, m) / 2.0
        act = np.column_stack([rng.random(m) * robot.v_max, (2 * rng.random(m) - 1) * robot.omega_max])
        tx.add_points(name, obs, act)


store.transaction(__import__("pathlib").Path(path), change, create=(load_track("paper"), robot, policy))
"""


def peak(cmd: list[str], env: dict[str, str]) -> tuple[int, float]:
    """(peak RSS in bytes, wall seconds) of ``cmd`` run as the only child of a fresh wrapper process."""
    t = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", _WRAP, *cmd], capture_output=True, text=True, check=True, env=env)
    seconds = time.perf_counter() - t
    rc, kib = map(int, out.stdout.split())
    if rc != 0:
        raise SystemExit(f"failed ({rc}): {' '.join(cmd)}")
    return kib * 1024, seconds


def write_pairs(path: Path, n: int, seed: int) -> None:
    """``n`` uniform (z, a) pairs within the default bounds as a dwl pairs CSV."""
    import numpy as np  # here, not at the top: the wrapper's own start-up stays small

    from dwl_cli.core.models import PolicyConfig, RobotConfig
    from dwl_cli.core.spaces import ACT_NAMES, OBS_NAMES

    robot = RobotConfig()
    policy = PolicyConfig.for_robot(robot, 0.05)
    rng = np.random.default_rng(seed)
    lo, hi = np.array(policy.obs_low), np.array(policy.obs_high)
    obs = lo + rng.random((n, 5)) * (hi - lo)
    obs[:, 4] = rng.integers(0, 3, n) / 2.0
    act = np.column_stack([rng.random(n) * robot.v_max, (2 * rng.random(n) - 1) * robot.omega_max])
    np.savetxt(path, np.hstack([obs, act]), delimiter=",", fmt="%.6f", header=",".join(OBS_NAMES + ACT_NAMES),
               comments="")


def mb(b: float) -> str:
    return f"{b / 1e6:,.0f} MB"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, help="points in the evaluated store (default 5,000,000; --quick 500,000)")
    ap.add_argument("--pairs", type=int, help="pairs in the imported CSV (default 1,000,000; --quick 100,000)")
    ap.add_argument("--runs", type=int, default=20, help="dwl evaluate --runs (default 20)")
    ap.add_argument("--dir", type=Path, help="keep the store and the CSV here (reused when present)")
    ap.add_argument("--quick", action="store_true", help="a tenth of the points and pairs")
    ap.add_argument("--tree", type=Path, default=ROOT, help="the dwl checkout to measure (default: this one)")
    args = ap.parse_args()
    points = args.points or (500_000 if args.quick else 5_000_000)
    pairs = args.pairs or (100_000 if args.quick else 1_000_000)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(args.tree), os.environ.get("PYTHONPATH")]))}
    print(f"bench_memory.py: {machine()}; dwl from {args.tree}")
    with tempfile.TemporaryDirectory() as tmp:
        where = args.dir or Path(tmp)
        where.mkdir(parents=True, exist_ok=True)
        big, csv = where / f"points-{points}", where / f"pairs-{pairs}.csv"
        if not big.exists():
            subprocess.run([sys.executable, "-c", _BUILD, str(big), str(points), "0"], check=True, env=env)
        if not csv.exists():
            write_pairs(csv, pairs, 1)

        for label, code in (("python -c 'import numpy'", "import numpy"), ("python -c 'import numba'", "import numba"),
                            ("import dwl_cli.core.jit", "import dwl_cli.core.jit")):
            rss, _ = peak([sys.executable, "-c", code], env)
            print(f"{label:<38} peak RSS {mb(rss):>9}")
        tiny = where / "one-demonstration"
        if not tiny.exists():
            subprocess.run([*DWL, "demonstrate", "--store", str(tiny), "--bandwidth", "0.05"], check=True, env=env,
                           stdout=subprocess.DEVNULL)
        rss, _ = peak([*DWL, "evaluate", "--store", str(tiny), "--runs", str(args.runs), "--json"], env)
        print(f"{'dwl evaluate, one demonstration':<38} peak RSS {mb(rss):>9}")

        size = sum(f.stat().st_size for f in big.rglob("*") if f.is_file())
        rss, secs = peak([*DWL, "evaluate", "--store", str(big), "--runs", str(args.runs), "--json"], env)
        print(f"\n1. dwl evaluate --runs {args.runs}, {points:,} points: store {mb(size)} on disk, "
              f"peak RSS {mb(rss)} ({secs:.0f} s)")
        print(f"   peak RSS / store size: {rss / size:.2f}x  (target: within 2x)")

        out = where / f"import-{pairs}"
        shutil.rmtree(out, ignore_errors=True)
        rss, secs = peak([*DWL, "demonstrate", "--store", str(out), "--teacher", "file", "--teacher-file", str(csv)],
                         env)
        shutil.rmtree(out, ignore_errors=True)
        print(f"\n2. dwl demonstrate --teacher-file of {pairs:,} CSV pairs ({mb(csv.stat().st_size)}): "
              f"peak RSS {mb(rss)} ({secs:.0f} s)  (target: under 500 MB, {rss / 500e6:.2f}x of it)")


if __name__ == "__main__":
    main()
