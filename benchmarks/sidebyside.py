"""Side-by-side timing for the benchmarks: programs run alternately in one process, on one BLAS thread.

Import this module before numpy (the benchmarks do, first): it limits BLAS and OpenMP to one
thread, with threadpoolctl if it is installed and through OMP/OPENBLAS/MKL_NUM_THREADS (set here,
before numpy is imported) otherwise.  dwl limits its own BLAS to one thread too
(``dwl_cli.core.policy.single_blas_thread``), so both sides of every ratio run on one core.

:func:`alternate` times several programs in rounds, each round running every program once (in
turn, the order reversed every other round), so that a slow minute of a shared machine falls on
all of them alike; a figure is then a ratio of two programs' times in the same round, and the
benchmarks print the minimum and the median over the rounds.
"""

from __future__ import annotations

import os
import sys

if "numpy" not in sys.modules:
    for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_var, "1")

import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from machine import machine

try:
    from threadpoolctl import threadpool_info, threadpool_limits
except ImportError:  # the environment variables above do it
    threadpool_limits = threadpool_info = None
else:
    threadpool_limits(limits=1)

ROOT = Path(__file__).resolve().parents[1]
TRACKS = ROOT / "tracks"


def blas_threads() -> str:
    """The thread counts of the loaded BLAS / OpenMP libraries (to print beside the figures)."""
    if threadpool_info is None:
        return "BLAS threads: " + ", ".join(f"{v}={os.environ.get(v)}" for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"))
    return "BLAS threads: " + ", ".join(f"{i['internal_api']} {i['num_threads']}" for i in threadpool_info())


def header(title: str) -> None:
    print(f"{title}\n{machine()}; {blas_threads()}; numpy {np.__version__}, Python {sys.version.split()[0]}\n")


def alternate(programs: dict[str, Callable[[], int]], rounds: int, sample: float = 0.2) -> dict[str, list[float]]:
    """Seconds per unit of each program, one figure per round, the programs run alternately.

    ``programs`` maps a label to a callable that does some work and returns how many units it
    did (robot-steps, queries).  Each is run once to warm up and to size its samples: a sample
    repeats it until about ``sample`` seconds have passed (at least once).
    """
    reps = {}
    for name, fn in programs.items():
        t = time.perf_counter()
        fn()
        reps[name] = max(1, int(sample / max(time.perf_counter() - t, 1e-9)))
    out: dict[str, list[float]] = {name: [] for name in programs}
    names = list(programs)
    for r in range(rounds):
        for name in (names if r % 2 == 0 else names[::-1]):
            fn, units = programs[name], 0
            t = time.perf_counter()
            for _ in range(reps[name]):
                units += fn()
            out[name].append((time.perf_counter() - t) / units)
    return out


def ratio(num: list[float], den: list[float]) -> tuple[float, float]:
    """(min, median) over the rounds of num[r] / den[r]."""
    r = [a / b for a, b in zip(num, den)]
    return min(r), statistics.median(r)


def fmt_ratio(num: list[float], den: list[float]) -> str:
    lo, med = ratio(num, den)
    return f"{med:.2f}x ({lo:.2f})"


def med(xs: list[float]) -> float:
    return statistics.median(xs)


def sources(n: int, profile: str, track, names: str = "TAC", seed: int = 0) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """One source per name of ``n`` points each: a scripted ``profile`` demonstration (dwl's teacher) per
    source, repeated to n points and jittered by 1% in observation space."""
    from dwl_cli.core.models import RobotConfig
    from dwl_cli.core.teachers import demonstrate_scripted
    from dwl_cli.files.loaders import load_profile

    demos = demonstrate_scripted(load_profile(profile), track, RobotConfig(), seed, range(1, 1 + len(names)))
    rng = np.random.default_rng(seed)
    out = {}
    for name, d in zip(names, demos):
        reps = -(-n // d.episode.steps)
        obs = np.tile(d.episode.obs, (reps, 1))[:n] * (1 + 0.01 * rng.standard_normal((n, 5)))
        out[name] = (np.clip(obs, 0, [3, 3, 3, 10, 1]), np.tile(d.episode.act, (reps, 1))[:n])
    return out
