"""What a store costs as it grows (issue 16, item 4): a practice commit, `dwl check`, `dwl export` and
`dwl info` at 10, 100 and 1,000 stored runs.

    python benchmarks/bench_commit.py [--quick] [--sizes 10 100 1000] [--repeat 5] [--dir DIR] [--only TASK...]

The stores are built fast, not practised: a seed store is made by `dwl demonstrate` and one `dwl
practice` run with the scripted advisor (the paper's track: about 600-700 steps a run, with its
feedback points); a store of N runs is that store with its practice run, its feedback points and its
feedback record written again N - 2 times through one transaction (each copy numbered as the run it
becomes), so every size has realistic runs and sources.

**A commit** is what `dwl practice` does for one run minus the simulation: one transaction that reads
the summary and every point (the learner's inputs), adds the run (the seed store's practice trace), its
feedback points and record and the new weights, and reads the summary for the output row: the calls of
:func:`dwl_cli.app.practice.practice`'s loop, with a finished :class:`~dwl_cli.core.practice.PracticeResult`.
**A commit (copying)** is the same commit made by copying the store file (``DWL_COMMIT=copy``, the only
protocol before commits in place), run alternately with it in this process, so that their ratio at each
size is a side-by-side one.  Also timed on its own: the whole-file part of it (reading the store's bytes into memory and writing them
to a temp file with fsync), which is O(the store's bytes) however the rest is done.

**The practice commit as practice sees it**: one `dwl practice` run in this process (the library call,
:func:`dwl_cli.app.practice.practice`), less the time of its simulation (``practice_run``, timed inside):
what practice spends on the store around a run.  Its transaction holds the simulation, so the copy of the
store file, made beside the transaction's work, costs it nothing where the simulation takes longer.

`check`, `export` (robomimic, to a temp file), `export (minari)` and `info` are the library calls behind the commands
(:func:`~dwl_cli.app.check.check_store`, :func:`~dwl_cli.app.export.export`,
:func:`~dwl_cli.app.info.info`), in this process; ``export (read)`` is export's reading alone (the store
cut into episodes, about 14 per run here, each of which the robomimic file holds as a group of 5
datasets); `check` and `info` are also timed as fresh `dwl check` and `dwl info --json` processes
(interpreter start and imports included), as a user runs them.

Every figure is the median (and min) of ``--repeat`` samples, the sizes measured in turn within each
round, so a slow minute of the shared machine falls on all sizes alike; the targets (commit at 1,000 runs
within 2x of commit at 10; check and export under 1.5 s and info under 0.7 s at 1,000 runs) are printed
beside them, with the machine and the hour.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from machine import machine

TARGETS = {"commit ratio": 2.0, "check": 1.5, "export": 1.5, "info": 0.7}


def seed_store(d: Path) -> Path:
    """The paper's track: one novice demonstration (run 1) and one practice run with the scripted advisor (run 2)."""
    from dwl_cli.app.demonstrate import demonstrate
    from dwl_cli.app.practice import practice

    path = d / "seed.h5"
    demonstrate(path, seed=1)
    practice(path, runs=1, seed=1)
    return path


def practice_result(path: Path, run_id: int = 2):
    """The stored practice run ``run_id`` as a finished PracticeResult (trace, feedback points, weights after)."""
    from dwl_cli import store
    from dwl_cli.core.practice import PracticeResult

    trace = store.read_run(path, run_id)
    points, origins = store.read_all_points(path), store.read_point_origins(path)
    new_data = {}
    for name, (o_run, o_step) in origins.items():
        rows = o_run == run_id
        if rows.any():
            obs, act = points[name]
            new_data[name] = (obs[rows], act[rows], o_step[rows])
    weights = dict(zip(trace.source_names, map(float, trace.log_weights_after)))
    feedback = store.read_records(path, "feedback")[-1]
    return PracticeResult(trace, feedback, new_data, (), weights)


def grown(seed: Path, out: Path, runs: int, res) -> Path:
    """``seed`` with its practice run (and its feedback points and record) written again until it has ``runs`` runs."""
    from dataclasses import replace

    from dwl_cli import store
    from dwl_cli.app.practice import commit_feedback

    shutil.copyfile(seed, out)
    with store.transaction(out) as tx:
        for run_id in range(tx.next_run_id(), runs + 1):
            got = tx.add_run(replace(res.trace, run_index=run_id))
            assert got == run_id
            commit_feedback(tx, run_id, res.new_data, {"C": "confirmation", "A": "advice"}, res.log_weights)
            tx.put_record("feedback", dict(res.feedback, run=run_id))
    return out


def commit(path: Path, res) -> None:
    """One practice commit of ``res`` (the loop body of :func:`dwl_cli.app.practice.practice` minus the run)."""
    from dataclasses import replace

    from dwl_cli import store
    from dwl_cli.app.practice import _learner_inputs, commit_feedback, practice_row

    with store.transaction(path) as tx:
        s, points, log_w = _learner_inputs(tx, path)
        run_id = tx.next_run_id()
        history = [r.history_entry() for r in s.runs if r.kind == "practice"]
        assert len(history) >= 1 and len(points) == 3 and log_w
        got = tx.add_run(replace(res.trace, run_index=run_id))
        assert got == run_id
        new_points = commit_feedback(tx, run_id, res.new_data, {"C": "confirmation", "A": "advice"}, res.log_weights)
        tx.put_record("feedback", dict(res.feedback, run=run_id))
        practice_row(tx, run_id, res.trace.episode, new_points)


def commit_copying(path: Path, res) -> None:
    """:func:`commit` made by copying the store file (``DWL_COMMIT=copy``: the protocol before commits in
    place), to run alternately with it."""
    before = os.environ.get("DWL_COMMIT")
    os.environ["DWL_COMMIT"] = "copy"
    try:
        commit(path, res)
    finally:
        if before is None:
            del os.environ["DWL_COMMIT"]
        else:
            os.environ["DWL_COMMIT"] = before


def commit_how(d: Path) -> str:
    """How this dwl commits to a store in ``d``: in place (with a journal) or by copying the file."""
    try:
        from dwl_cli.store import journal
    except ImportError:
        return "by copying the store file (this dwl has no journal)"
    where = journal.file_system(d)
    return (f"in place, with a rollback journal ({where})" if journal.in_place_allowed(d / "x.h5")
            else f"by copying the store file ({where})")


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


def whole_file(path: Path) -> None:
    """The O(bytes) floor of a copy-on-write commit: the store read into memory, written to a temp file, fsynced."""
    image = path.read_bytes()
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    try:
        view = memoryview(image)
        while view:
            view = view[os.write(fd, view):]
        os.fsync(fd)
    finally:
        os.close(fd)
        os.unlink(tmp)


def check(path: Path) -> None:
    from dwl_cli.app.check import check_store

    report = check_store(path)
    assert report.runs >= 10, report


def export(path: Path, fmt: str = "robomimic") -> None:
    import shutil

    from dwl_cli.app.export import export as export_store

    out = path.with_suffix(f".{fmt}.out")
    rows = export_store(path, fmt=fmt, out=out, force=True)
    assert sum(r.episodes for r in rows) > 0
    shutil.rmtree(out) if out.is_dir() else out.unlink()


def export_read(path: Path) -> None:
    """What export reads: the store cut into episodes (:func:`dwl_cli.app.export.export_data`), nothing written."""
    from dwl_cli.app.export import export_data

    assert export_data(path).episodes


def info(path: Path) -> None:
    from dwl_cli.app.info import info as info_of

    assert info_of(path)["runs"]["total"] >= 10


def _tree() -> Path:
    """Where the dwl_cli this process imported lies: a child started there by ``python -m dwl_cli`` imports
    the same one (``-m`` puts the working directory first on the path)."""
    import dwl_cli

    return Path(dwl_cli.__file__).resolve().parents[1]


_TREE = _tree()


def info_process(path: Path) -> None:
    subprocess.run([sys.executable, "-m", "dwl_cli", "info", "--store", str(path), "--json"], check=True,
                   stdout=subprocess.DEVNULL, cwd=_TREE)


def check_process(path: Path) -> None:
    """`dwl check` as a user runs it: a fresh process (interpreter start, imports and loading included)."""
    subprocess.run([sys.executable, "-m", "dwl_cli", "check", "--store", str(path)], check=True,
                   stdout=subprocess.DEVNULL, cwd=_TREE)


def seconds(fn, *args) -> float:
    t = time.perf_counter()
    out = fn(*args)
    return out if isinstance(out, float) else time.perf_counter() - t


def copy_method(d: Path) -> str:
    """How this dwl makes a commit's copy of the store file in ``d`` (FICLONE or a copy), if it says."""
    try:
        from dwl_cli.store import overlay
    except ImportError:
        return "the store read into memory and written whole (this dwl has no overlay)"
    a, b = d / ".probe-a", d / ".probe-b"
    a.write_bytes(b"x" * 4096)
    src, dst = os.open(a, os.O_RDONLY), os.open(b, os.O_RDWR | os.O_CREAT, 0o600)
    try:
        return "FICLONE (the file system clones)" if overlay._clone(dst, src) else "copy_file_range (no clone here)"
    finally:
        os.close(src)
        os.close(dst)
        a.unlink()
        b.unlink()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="sizes 10 and 100, 2 rounds: a smoke run")
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 1000])
    ap.add_argument("--repeat", type=int, default=5, help="rounds (samples per figure)")
    ap.add_argument("--keep", type=Path, default=None, help="build the stores in this directory and keep them; "
                    "stores kept there by an earlier run (seed.h5 and runsN.h5 of every size) are reused, not built again")
    ap.add_argument("--dir", type=Path, default=None, help="build the stores in a temp directory under DIR "
                    "(another file system: e.g. one that clones)")
    ap.add_argument("--only", nargs="+", default=None, metavar="TASK",
                    help="time only these (commit, 'commit (copying)', 'practice - its run', 'whole-file copy', check, 'check (process)', "
                         "'export (read)', export, 'export (minari)', info, 'info (process)')")
    args = ap.parse_args()
    sizes, rounds = ([10, 100], 2) if args.quick else (sorted(args.sizes), args.repeat)
    import dwl_cli

    print(f"bench_commit: dwl from {Path(dwl_cli.__file__).parent}\n{machine()}\n")
    d = args.keep or Path(tempfile.mkdtemp(prefix="dwl-bench-commit-", dir=args.dir))
    d.mkdir(parents=True, exist_ok=True)
    try:
        t = time.perf_counter()
        kept = {n: d / f"runs{n}.h5" for n in sizes}
        reuse = args.keep is not None and (d / "seed.h5").is_file() and all(p.is_file() for p in kept.values())
        seed = d / "seed.h5" if reuse else seed_store(d)
        res = practice_result(seed)
        stores = kept if reuse else {n: grown(seed, d / f"runs{n}.h5", n, res) for n in sizes}
        print(f"{'reused the stores kept in ' + str(d) + ' of' if reuse else 'built stores of'} "
              f"{', '.join(map(str, sizes))} runs in {time.perf_counter() - t:.1f} s "
              f"({res.trace.episode.steps} steps a run, "
              f"{sum(len(v[0]) for v in res.new_data.values())} feedback points a run)")
        for n, p in stores.items():
            print(f"  {n:5d} runs: {p.stat().st_size / 2**20:7.1f} MiB")
        print(f"  a commit here: {commit_how(d)}; a commit's copy of the store file: {copy_method(d)}")
        tasks = {"commit": lambda p: commit(p, res), "commit (copying)": lambda p: commit_copying(p, res),
                 "practice - its run": practice_rest, "whole-file copy": whole_file,
                 "check": check, "check (process)": check_process, "export (read)": export_read, "export": export,
                 "export (minari)": lambda p: export(p, "minari"), "info": info,
                 "info (process)": info_process}
        if args.only:
            tasks = {k: v for k, v in tasks.items() if k in args.only}
        times: dict[str, dict[int, list[float]]] = {k: {n: [] for n in sizes} for k in tasks}
        for name, fn in tasks.items():  # warm up (imports, caches)
            fn(stores[sizes[0]])
        for r in range(rounds):
            order = sizes if r % 2 == 0 else sizes[::-1]
            for name, fn in tasks.items():
                for n in order:
                    times[name][n].append(seconds(fn, stores[n]))
        print(f"\nseconds, median (min) of {rounds} rounds\n")
        print(f"{'':18s}" + "".join(f"{f'{n} runs':>20s}" for n in sizes))
        for name in tasks:
            print(f"{name:18s}" + "".join(f"{statistics.median(v):11.3f} ({min(v):6.3f})" for v in times[name].values()))
        small, big = sizes[0], sizes[-1]
        print()
        if "commit" in tasks and "commit (copying)" in tasks:
            for n in sizes:
                ratio = [a / b for a, b in zip(times["commit"][n], times["commit (copying)"][n])]
                print(f"commit / commit (copying) at {n} runs, the two run alternately: {statistics.median(ratio):.2f}x "
                      f"(min {min(ratio):.2f}x)")
        for name in ("commit", "commit (copying)", "practice - its run"):
            if name in tasks:
                ratio = [b / a for a, b in zip(times[name][small], times[name][big])]
                print(f"{name} at {big} runs / at {small} runs: {statistics.median(ratio):.2f}x "
                      f"(min {min(ratio):.2f}x); target within {TARGETS['commit ratio']:g}x")
        for name in ("check", "check (process)", "export (read)", "export", "export (minari)", "info", "info (process)"):
            if name in tasks:
                m = statistics.median(times[name][big])
                target = TARGETS[name.split()[0]]
                print(f"{name} at {big} runs: {m:.3f} s, target under {target:g} s ({m / target:.2f} of it)")
        if "commit" in tasks and "whole-file copy" in tasks:
            share = statistics.median(times["whole-file copy"][big]) / statistics.median(times["commit"][big])
            print(f"the whole-file copy (read, write, fsync) would be {share:.0%} of a commit at {big} runs")
    finally:
        if args.keep is None:
            shutil.rmtree(d, ignore_errors=True)


if __name__ == "__main__":
    main()
