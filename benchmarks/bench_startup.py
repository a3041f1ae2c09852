"""How long `dwl --help` and `dwl info` take to start, against a bare ``python -c 'import numpy'``.

    python benchmarks/bench_startup.py [--quick] [--runs 10]

Targets: `dwl --help` within 4x of ``import numpy`` (issue 12); `dwl info --store S` on a small store
within 5x (issue 16, item 6).  The store is made first (one scripted demonstration, not timed).  The
three commands run side by side, in turn, ``--runs`` times each (fresh processes, output discarded),
and the min and median wall seconds of each and their ratios to ``import numpy`` are printed.  Also
listed: what each command imports that it should not (from ``python -X importtime``): for `--help`
numpy, scipy, h5py, matplotlib, pydantic, the store or the policy; for `info`, which must read the
store (numpy and h5py), scipy, matplotlib, numba, the policy, the simulator and the experiments.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from machine import machine

DWL = [sys.executable, "-m", "dwl_cli"]
HELP = [*DWL, "--help"]
NUMPY = [sys.executable, "-c", "import numpy"]
HEAVY_HELP = ("numpy", "scipy", "h5py", "matplotlib", "pydantic", "dwl_cli.store", "dwl_cli.core.policy")
HEAVY_INFO = ("scipy", "matplotlib", "numba", "dwl_cli.core.policy", "dwl_cli.core.sim", "dwl_cli.experiments.evaluation")


def seconds(cmd: list[str]) -> float:
    t = time.perf_counter()
    subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
    return time.perf_counter() - t


def heavy_imports(cmd: list[str], heavy: tuple[str, ...]) -> list[str]:
    """The modules of ``heavy`` that ``cmd`` (a dwl command) imports (from ``python -X importtime``)."""
    err = subprocess.run([sys.executable, "-X", "importtime", *cmd[1:]], capture_output=True, text=True,
                         check=False).stderr
    names = {line.rsplit("|", 1)[-1].strip() for line in err.splitlines() if line.startswith("import time:")}
    return sorted(h for h in heavy if any(n == h or n.startswith(h + ".") for n in names))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, help="runs of each command, alternating (default 10; --quick 3)")
    ap.add_argument("--quick", action="store_true", help="3 runs of each")
    args = ap.parse_args()
    runs = args.runs or (3 if args.quick else 10)
    print(f"bench_startup.py: {machine()}")
    with tempfile.TemporaryDirectory() as tmp:
        small = Path(tmp) / "small"
        subprocess.run([*DWL, "demonstrate", "--store", str(small), "--runs", "1", "--bandwidth", "0.05"],
                       stdout=subprocess.DEVNULL, check=True)
        info = [*DWL, "info", "--store", str(small)]
        cmds = {"dwl --help": HELP, "dwl info --store small": info, "python -c 'import numpy'": NUMPY}
        times: dict[str, list[float]] = {k: [] for k in cmds}
        for cmd in cmds.values():  # warm the file cache
            seconds(cmd)
        for r in range(runs):
            for label, cmd in (cmds.items() if r % 2 == 0 else reversed(cmds.items())):
                times[label].append(seconds(cmd))
        for label, ts in times.items():
            print(f"{label:<28} min {min(ts):.3f} s   median {statistics.median(ts):.3f} s")
        base = times["python -c 'import numpy'"]
        for label, target in (("dwl --help", 4), ("dwl info --store small", 5)):
            ts = times[label]
            print(f"{label + ' / import numpy':<43} min {min(ts) / min(base):.2f}x  "
                  f"median {statistics.median(ts) / statistics.median(base):.2f}x  (target: within {target}x)")
        for label, cmd, heavy in (("dwl --help", HELP, HEAVY_HELP), ("dwl info", info, HEAVY_INFO)):
            found = heavy_imports(cmd, heavy)
            print(f"heavy modules imported by {label}:", ", ".join(found) if found else "none")


if __name__ == "__main__":
    main()
