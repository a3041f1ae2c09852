"""Dask against serial: Fig. 5's evaluation on a real ``LocalCluster`` of 2 worker processes (one thread each).

    python benchmarks/bench_dask.py [--points 100000] [--runs 20] [--rounds 5]

One source of ``--points`` points (a novice demonstration, jittered; ``sidebyside.sources``) at bandwidth
0.05, ``--runs`` test runs of every condition, through ``dwl_cli.app.parallel.run_chunks`` (what `dwl
evaluate` calls) three ways, alternately (``--rounds`` rounds, the order reversed every other round):

* serial: ``workers=1``, in this process;
* dask, new session: on the cluster, the session closed first, so the call connects again (what one more
  `dwl evaluate --scheduler` command on the same store does);
* dask, same session: on the cluster, the session of the previous call kept (a library caller's, or a
  command's later calls on the same points);
* dask, K chunks/thread (``--compare``, default 1 and 2): the same session, the runs split into K chunks per
  worker thread instead of ``parallel.CHUNKS_PER_THREAD`` (1: no work stealing, the most runs stepped
  together per chunk), for comparison.

Printed: the wall-time ratios dask / serial (median and min over the rounds), the results' equality with
serial, and the bytes each worker process received over TCP in one call of each kind (and of one on points the workers have not seen), after a warm-up call
(``ss -tinp``, the kernel's bytes_received of the worker's open connections: the scattered arguments, the
tasks and the scheduler's messages; Linux).  Runs on
the tree on ``PYTHONPATH`` (run it with another tree's dwl first on the path to compare).
"""

from __future__ import annotations

import sidebyside as sbs  # first: one BLAS thread, before numpy is imported

# isort: split

import argparse
import re
import statistics
import subprocess
import time
from dataclasses import replace
from pathlib import Path

import dwl_cli
from dwl_cli.app import parallel
from dwl_cli.core.models import PolicyConfig, RobotConfig
from dwl_cli.core.domain import RacetrackDomain
from dwl_cli.core.track import Track
from dwl_cli.experiments.evaluation import EvaluationJob, evaluate_chunk, paper_conditions
from dwl_cli.files.loaders import load_track


def received() -> dict[int, int]:
    """Bytes received on the open TCP connections of each process (``ss -tinp``: the kernel's counters)."""
    out = subprocess.run(["ss", "-tinpH"], capture_output=True, text=True, check=True).stdout
    totals: dict[int, int] = {}
    pids: list[int] = []
    for line in out.splitlines():
        if "users:(" in line:
            pids = [int(p) for p in re.findall(r"pid=(\d+)", line)]
        elif m := re.search(r"bytes_received:(\d+)", line):
            for p in pids:
                totals[p] = totals.get(p, 0) + int(m.group(1))
    return totals


def _new_session(address: str) -> None:
    close = getattr(parallel, "close_sessions", None)  # a tree without sessions opens a client per call anyway
    if close is not None:
        close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--compare", type=int, nargs="*", default=[1, 2],
                    help="chunks per worker thread to time too (same session)")
    args = ap.parse_args()
    import distributed  # the dask extra

    sbs.header(f"bench_dask.py: dwl from {Path(dwl_cli.__file__).parent.parent}, {args.points} points, "
               f"{args.runs} runs x 1 condition")
    track, robot = Track(load_track("paper")), RobotConfig()
    data = sbs.sources(args.points, "novice", track, names="T")
    job = EvaluationJob(PolicyConfig(bandwidth=0.05), data, {"T": 0.0}, 0, paper_conditions(["T"])[:1])
    call = (evaluate_chunk, range(args.runs))
    shipped = (job, RacetrackDomain(track, robot))
    loopback = "127.0.0.1:0"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, protocol="tcp", host="127.0.0.1",
                                  dashboard_address=loopback, worker_dashboard_address=loopback) as cluster:
        address = cluster.scheduler_address
        with distributed.Client(address) as probe:
            pids = probe.run(lambda: __import__("os").getpid())

        def serial() -> list:
            return parallel.run_chunks(*call, args=shipped)

        def fresh() -> list:
            _new_session(address)
            return parallel.run_chunks(*call, scheduler=address, args=shipped)

        def kept() -> list:
            return parallel.run_chunks(*call, scheduler=address, args=shipped)

        def chunks_per_thread(k: int):
            def run() -> list:
                parallel.CHUNKS_PER_THREAD, per = k, parallel.CHUNKS_PER_THREAD
                try:
                    return kept()
                finally:
                    parallel.CHUNKS_PER_THREAD = per
            return run

        programs = {"serial": serial, "dask, new session": fresh, "dask, same session": kept}
        for k in args.compare:
            if getattr(parallel, "CHUNKS_PER_THREAD", k) != k:
                programs[f"dask, {k} chunks/thread"] = chunks_per_thread(k)
        from dwl_cli.experiments.evaluation import merge_evaluations

        reference = merge_evaluations(serial())
        for label, prog in programs.items():  # warm up (imports and compiled loops on the workers); check the numbers
            assert merge_evaluations(prog()) == reference, f"{label} differs from serial"
        print("results: dask equal to serial (new and same session)")
        def cold() -> list:  # points the workers have not seen: the first command on a store
            _new_session(address)
            obs, act = data["T"]
            fresh_points = {"T": (obs.copy(), act.copy())}
            fresh_points["T"][0][0, 0] += 1e-9
            return parallel.run_chunks(*call, scheduler=address, args=(replace(job, points=fresh_points), track, robot))

        for label, prog in (("dask, points new to the workers", cold), ("dask, new session", fresh),
                            ("dask, same session", kept)):
            before = received()
            prog()
            after = received()
            per = [after.get(p, 0) - before.get(p, 0) for p in pids.values()]
            print(f"bytes read per worker, one call, {label}: " + ", ".join(f"{b / 1e6:.2f} MB" for b in per))
        times: dict[str, list[float]] = {k: [] for k in programs}
        for r in range(args.rounds):
            for label, prog in (programs.items() if r % 2 == 0 else reversed(programs.items())):
                t = time.perf_counter()
                prog()
                times[label].append(time.perf_counter() - t)
        _new_session(address)
    for label, ts in times.items():
        print(f"{label:<24} median {statistics.median(ts):.3f} s   min {min(ts):.3f} s")
    for label in [k for k in times if k != "serial"]:
        ratios = [a / b for a, b in zip(times[label], times["serial"])]
        print(f"{label + ' / serial':<33} median {statistics.median(ratios):.2f}x   min {min(ratios):.2f}x")


if __name__ == "__main__":
    main()
