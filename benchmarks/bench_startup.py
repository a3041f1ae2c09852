"""How long `dwl --help`, `dwl info` and `dwl evaluate --runs 1` take to start, against a bare ``python -c 'import numpy'``.

    python benchmarks/bench_startup.py [--quick] [--runs 10] [--other /path/to/another/tree]

Targets: `dwl --help` within 4x of ``import numpy`` (issue 12); `dwl info --store S` on a small store
within 5x (issue 16, item 6); `dwl evaluate --store S --runs 1` within 6x (issue 30, item 2).  The
store is made first (one scripted demonstration, not timed).  The commands run side by side, in turn
(the order reversed every other round), ``--runs`` times each (fresh processes, output discarded), and
the min and median wall seconds of each and their ratios to ``import numpy`` are printed, and the ratios
of their CPU seconds (user + system; less moved by other programs on a busy machine).  With
``--other DIR``, `dwl evaluate` of the dwl source tree DIR (on ``PYTHONPATH``, with a store it made)
runs in the same rounds, and the ratio of this tree's evaluate to it is printed too.

The cache is warm: every command runs once before the rounds, and Python keeps the bytecode it compiles
(under a temporary ``PYTHONPYCACHEPREFIX``, even where PYTHONDONTWRITEBYTECODE is set, as an installed
package has its bytecode), as numba keeps its compiled loops.  Also listed: what each command imports that
it should not (from ``python -X importtime``): for `--help` numpy, scipy, h5py, matplotlib, pydantic, the
store or the policy; for `info`, which must read the store (numpy and h5py), scipy, matplotlib, numba, the
policy, the simulator and the experiments; for `evaluate`, which runs the compiled loops (numba, which
imports scipy.linalg for its BLAS), scipy.stats, matplotlib, Dask and pandas.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from machine import machine

ROOT = Path(__file__).resolve().parents[1]
DWL = [sys.executable, "-m", "dwl_cli"]
HELP = [*DWL, "--help"]
NUMPY = [sys.executable, "-c", "import numpy"]
HEAVY_HELP = ("numpy", "scipy", "h5py", "matplotlib", "pydantic", "dwl_cli.store", "dwl_cli.core.policy")
HEAVY_INFO = ("scipy", "matplotlib", "numba", "dwl_cli.core.policy", "dwl_cli.core.sim", "dwl_cli.experiments.evaluation")
NUMPY_LABEL = "python -c 'import numpy'"
HEAVY_EVALUATE = ("scipy.stats", "matplotlib", "dask", "distributed", "pandas", "dwl_cli.plots")


def environment(tree: Path, pycache: Path) -> dict[str, str]:
    """The children's environment: dwl from ``tree``, bytecode kept under ``pycache``."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPATH"] = os.pathsep.join([str(tree), *filter(None, [os.environ.get("PYTHONPATH")])])
    env["PYTHONPYCACHEPREFIX"] = str(pycache)
    return env


CPU: dict[str, list[float]] = {}  # label -> the CPU seconds (user + system) of each timed run


def seconds(cmd: list[str], env: dict[str, str], label: str | None = None) -> float:
    """Wall seconds of ``cmd``; its CPU seconds go to :data:`CPU` under ``label``."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True, env=env)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if label is not None:
        CPU.setdefault(label, []).append(after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime)
    return wall


def heavy_imports(cmd: list[str], heavy: tuple[str, ...], env: dict[str, str]) -> list[str]:
    """The modules of ``heavy`` that ``cmd`` (a dwl command) imports (from ``python -X importtime``)."""
    err = subprocess.run([sys.executable, "-X", "importtime", *cmd[1:]], capture_output=True, text=True,
                         check=False, env=env).stderr
    names = {line.rsplit("|", 1)[-1].strip() for line in err.splitlines() if line.startswith("import time:")}
    return sorted(h for h in heavy if any(n == h or n.startswith(h + ".") for n in names))


def small_store(path: Path, env: dict[str, str]) -> Path:
    subprocess.run([*DWL, "demonstrate", "--store", str(path), "--runs", "1", "--bandwidth", "0.05"],
                   stdout=subprocess.DEVNULL, check=True, env=env)
    return path


def ratio(ts: list[float], base: list[float]) -> str:
    return f"min {min(ts) / min(base):.2f}x  median {statistics.median(ts) / statistics.median(base):.2f}x"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, help="runs of each command, alternating (default 10; --quick 3)")
    ap.add_argument("--quick", action="store_true", help="3 runs of each")
    ap.add_argument("--other", type=Path, help="another dwl source tree whose `dwl evaluate` runs alternately too")
    args = ap.parse_args()
    runs = args.runs or (3 if args.quick else 10)
    print(f"bench_startup.py: {machine()} (the commands below keep their bytecode either way)")
    with tempfile.TemporaryDirectory() as tmp:
        os.chdir(tmp)  # `python -m dwl_cli` puts the working directory first on sys.path: no tree there
        env = environment(ROOT, Path(tmp) / "pycache")
        small = small_store(Path(tmp) / "small", env)
        info = [*DWL, "info", "--store", str(small)]
        evaluate = [*DWL, "evaluate", "--store", str(small), "--runs", "1"]
        cmds = {"dwl --help": (HELP, env), "dwl info --store small": (info, env),
                "dwl evaluate --runs 1": (evaluate, env), "python -c 'import numpy'": (NUMPY, env)}
        if args.other is not None:
            other_env = environment(args.other.resolve(), Path(tmp) / "pycache-other")
            other = small_store(Path(tmp) / "other", other_env)
            cmds[f"evaluate of {args.other}"] = ([*DWL, "evaluate", "--store", str(other), "--runs", "1"], other_env)
        times: dict[str, list[float]] = {k: [] for k in cmds}
        for cmd, e in cmds.values():  # warm the file, bytecode and numba caches
            seconds(cmd, e)
        for r in range(runs):
            for label, (cmd, e) in (cmds.items() if r % 2 == 0 else reversed(cmds.items())):
                times[label].append(seconds(cmd, e, label))
        for label, ts in times.items():
            print(f"{label:<40} min {min(ts):.3f} s   median {statistics.median(ts):.3f} s")
        base = times[NUMPY_LABEL]
        for label, target in (("dwl --help", 4), ("dwl info --store small", 5), ("dwl evaluate --runs 1", 6)):
            print(f"{label + ' / import numpy':<43} {ratio(times[label], base)}  (target: within {target}x)")
            print(f"{'  the same in CPU seconds':<43} {ratio(CPU[label], CPU[NUMPY_LABEL])}")
        if args.other is not None:
            label = f"evaluate of {args.other}"
            print(f"{label + ' / import numpy':<43} {ratio(times[label], base)}")
            print(f"{'dwl evaluate / ' + label:<43} {ratio(times['dwl evaluate --runs 1'], times[label])}")
            print(f"{'  the same in CPU seconds':<43} {ratio(CPU['dwl evaluate --runs 1'], CPU[label])}")
        print(f"load after: {os.getloadavg()[0]:.2f}" if hasattr(os, "getloadavg") else "")
        for label, cmd, heavy in (("dwl --help", HELP, HEAVY_HELP), ("dwl info", info, HEAVY_INFO),
                                  ("dwl evaluate", evaluate, HEAVY_EVALUATE)):
            found = heavy_imports(cmd, heavy, env)
            print(f"heavy modules imported by {label}:", ", ".join(found) if found else "none")


if __name__ == "__main__":
    main()
