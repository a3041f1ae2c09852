"""How long `dwl --help` takes to start, against a bare ``python -c 'import numpy'`` (issue 12: within 4x).

    python benchmarks/bench_startup.py [--quick] [--runs 10]

Runs the two side by side, alternating, ``--runs`` times each (fresh processes, output discarded), and
prints min and median wall seconds of each and their ratio.  Also lists what `dwl --help` imports that
it should not (numpy, scipy, h5py, matplotlib, pydantic, the store or the policy): nothing, if the
command modules keep their imports of the app layer inside the commands.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

from machine import machine

HELP = [sys.executable, "-m", "dwl_cli", "--help"]
NUMPY = [sys.executable, "-c", "import numpy"]
HEAVY = ("numpy", "scipy", "h5py", "matplotlib", "pydantic", "dwl_cli.store", "dwl_cli.core.policy")


def seconds(cmd: list[str]) -> float:
    t = time.perf_counter()
    subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
    return time.perf_counter() - t


def heavy_imports() -> list[str]:
    """The heavy modules `dwl --help` imports (from ``python -X importtime``)."""
    err = subprocess.run([sys.executable, "-X", "importtime", *HELP[1:]], capture_output=True, text=True,
                         check=False).stderr
    names = {line.rsplit("|", 1)[-1].strip() for line in err.splitlines() if line.startswith("import time:")}
    return sorted(h for h in HEAVY if any(n == h or n.startswith(h + ".") for n in names))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, help="runs of each command, alternating (default 10; --quick 3)")
    ap.add_argument("--quick", action="store_true", help="3 runs of each")
    args = ap.parse_args()
    runs = args.runs or (3 if args.quick else 10)
    print(f"bench_startup.py: {machine()}")
    seconds(HELP), seconds(NUMPY)  # warm the file cache
    help_t, numpy_t = [], []
    for _ in range(runs):
        help_t.append(seconds(HELP))
        numpy_t.append(seconds(NUMPY))
    for label, ts in (("dwl --help", help_t), ("python -c 'import numpy'", numpy_t)):
        print(f"{label:<26} min {min(ts):.3f} s   median {statistics.median(ts):.3f} s")
    print(f"ratio                      min {min(help_t) / min(numpy_t):.2f}x  "
          f"median {statistics.median(help_t) / statistics.median(numpy_t):.2f}x  (target: within 4x)")
    heavy = heavy_imports()
    print("heavy modules imported by dwl --help:", ", ".join(heavy) if heavy else "none")


if __name__ == "__main__":
    main()
