"""Crash safety and concurrent writers: SIGKILL at 20 moments of a practice, Ctrl-C, 8 writers at once, lock timeouts.

Every subprocess runs ``sys.executable -m dwl_cli`` on a short track so that runs take a tenth of a
second.  Kills inside a commit run dwl through the test launcher ``tests/launch_dwl.py``, which sets the
store's stage observer (:data:`dwl_cli.store.commit.on_stage`): with ``--pause STAGE:N:MARKER`` the
writer stops at a chosen stage of its n-th transaction and is killed there; with ``--slow S`` every
commit takes S seconds more.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import dwl, json_lines

from dwl_cli import store
from dwl_cli.store.journal import journal_path
from dwl_cli.store.locking import store_lock

SHORT_TRACK = """
name = "short"
width = 0.8
[[pieces]]
type = "straight"
length = 1.0
[[pieces]]
type = "arc"
radius = 1.0
angle_deg = 60
direction = "left"
[[pieces]]
type = "straight"
length = 0.5
"""
TOTAL = 30  # practice runs the killed practice must end up with




def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("DWL_")}
    return {**env, "DWL_LOCK": "flock", **extra}


LAUNCHER = Path(__file__).resolve().with_name("launch_dwl.py")


def start(*args, pause: str | None = None, slow: float | None = None, hold: bool = False, **env: str) -> subprocess.Popen:
    """``dwl ARGS...`` in a subprocess; with ``pause`` or ``slow``, through the launcher's stage observer."""
    hooks = [*(["--pause", pause] if pause else []), *(["--hold"] if hold else []), *(["--slow", str(slow)] if slow else [])]
    cmd = [sys.executable, str(LAUNCHER), *hooks, "--"] if hooks else [sys.executable, "-m", "dwl_cli"]
    return subprocess.Popen([*cmd, *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=_env(**env), text=True, preexec_fn=_default_sigint)


def _default_sigint() -> None:
    """In the child: Ctrl-C acts, even when the test runner ignores SIGINT (a CI job in the background),
    which every child would inherit and dwl respects."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def practice(path: Path, runs: int, **kw) -> subprocess.Popen:
    return start("practice", "--store", path, "--runs", runs, "--seed", 3, "--json", "--quiet", **kw)


def wait_for(p: Path, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not p.exists():
        assert proc.poll() is None, ("writer ended before the kill point", proc.communicate())
        assert time.monotonic() < deadline, "kill point never reached"
        time.sleep(0.005)


def practice_ids(path: Path) -> list[int]:
    return [r.run_id for r in store.read_summary(path).runs if r.kind == "practice"]


def assert_sound(path: Path) -> None:
    """`dwl check` passes, having recomputed the weight update of every practice run."""
    r = dwl("check", "--store", path, "--json")
    assert r.exit_code == 0, r.stdout + r.stderr
    assert json.loads(r.stdout)["updates_checked"] == len(practice_ids(path))


@pytest.fixture(scope="module")
def demo_store(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("hard")
    (d / "short.toml").write_text(SHORT_TRACK)
    path = d / "base.h5"
    r = dwl("demonstrate", "--store", path, "--track", d / "short.toml", "--seed", 3)
    assert r.exit_code == 0, r.stderr
    return path


@pytest.fixture
def fresh(demo_store: Path, tmp_path: Path) -> Path:
    path = tmp_path / "dwl.h5"
    shutil.copyfile(demo_store, path)
    return path


# ---------------------------------------------------------------- SIGKILL
STAGES = store.TRANSACTION_STAGES
COPY_STAGES = tuple(s for s in STAGES if s != "journaled")  # a commit that copies writes no journal
# (stage of a commit, which commit of the process) for kills inside a transaction, and
# (lines printed, then seconds) for kills at a moment of the work (startup, a run, a commit).
TIMED_KILLS = [(0, 0.05), (0, 0.3), (1, 0.0), (1, 0.03), (2, 0.06), (1, 0.09), (2, 0.12), (1, 0.15), (3, 0.02), (2, 0.2)]


@pytest.mark.parametrize("commit_mode", ["in-place", "copy"])
def test_sigkill_at_every_stage_and_10_moments_loses_nothing_and_shows_nothing_half_written(fresh: Path, commit_mode: str):
    """Killed at each stage of its first and second commit (and in place, at 10 timed moments), a practice loses no
    committed run and leaves nothing half-written: in place, a killed commit's journal is put back by the
    next reader; copying, its temp file is removed by the next writer."""
    reference = fresh.with_name("reference.h5")
    shutil.copyfile(fresh, reference)
    stages = STAGES if commit_mode == "in-place" else COPY_STAGES
    plan = [("commit", (stage, n)) for n in (1, 2) for stage in stages]
    if commit_mode == "in-place":  # the default; copying was timed-killed as the default before
        plan += [("timed", k) for k in TIMED_KILLS]
    plan = [plan[i] for i in np.random.default_rng(6).permutation(len(plan))]  # interleaved
    marker = fresh.with_name("paused")
    hot = journal_path(fresh)
    for how, (a, b) in plan:
        before = practice_ids(fresh)
        done = len(before)
        assert before == list(range(2, 2 + done))
        if how == "commit":
            marker.unlink(missing_ok=True)
            left_over = len(store.temp_files(fresh))  # by an earlier kill; removed under the next lock
            proc = practice(fresh, TOTAL - done, pause=f"{a}:{b}:{marker}", DWL_COMMIT=commit_mode)
            wait_for(marker, proc)
            proc.send_signal(signal.SIGKILL)
            out, _ = proc.communicate(timeout=30)
            finished = b if a == "replaced" else b - 1  # renamed over the store, or its journal removed = committed
            assert len(json_lines(out)) == b - 1
            assert hot.exists() == (commit_mode == "in-place" and a in ("journaled", "synced")), (a, b)  # killed in place
            assert practice_ids(fresh) == list(range(2, 2 + done + finished)), (a, b)  # (the reader put it back)
            assert not hot.exists()
            orphans = store.temp_files(fresh)
            kept = left_over if (a, b) == ("locked", 1) else 0
            copying = commit_mode == "copy" and a in ("copied", "written", "synced")
            assert len(orphans) == kept + copying, (a, b, orphans)
        else:
            proc = practice(fresh, TOTAL - done, slow=0.05, DWL_COMMIT=commit_mode)  # runs take ms: keep it at work
            watchdog = threading.Timer(60, proc.kill)
            watchdog.start()
            for _ in range(a):
                assert proc.stdout.readline()
            time.sleep(b)
            proc.send_signal(signal.SIGKILL)
            out, _ = proc.communicate(timeout=30)
            watchdog.cancel()
            printed = a + len(json_lines(out))
            now = practice_ids(fresh)
            # every run it printed is there, at most one more (committed, killed before printing)
            assert now[: done + printed] == list(range(2, 2 + done + printed)) and len(now) - done - printed in (0, 1)
        assert proc.returncode == -signal.SIGKILL
        assert_sound(fresh)
    # practice continues the numbering; the temp files of killed writers are gone
    proc = practice(fresh, TOTAL - len(practice_ids(fresh)), DWL_COMMIT=commit_mode)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert practice_ids(fresh) == list(range(2, 2 + TOTAL))
    assert store.temp_files(fresh) == []
    assert_sound(fresh)
    # and the store is the one an uninterrupted practice makes: same runs, weights and data
    r = dwl("practice", "--store", reference, "--runs", TOTAL, "--seed", 3, "--json")
    assert r.exit_code == 0, r.stderr
    got, want = store.read_summary(fresh), store.read_summary(reference)
    assert got.runs == want.runs and got.log_weights == want.log_weights
    for (name, (o1, a1)), (name2, (o2, a2)) in zip(store.read_all_points(fresh).items(), store.read_all_points(reference).items()):
        assert name == name2
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(a1, a2)


def test_stale_lockfile_of_a_killed_writer_times_out_clearly_then_recovers(fresh: Path):
    marker = fresh.with_name("paused")
    proc = start("demonstrate", "--store", fresh, "--seed", 3, "--quiet", DWL_LOCK="lockfile",
                 pause=f"written:1:{marker}")
    wait_for(marker, proc)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)
    lck = fresh.with_name(fresh.name + ".lck")
    assert lck.exists() and len(store.temp_files(fresh)) == 1
    before = fresh.read_bytes()
    later = start("demonstrate", "--store", fresh, "--lock-timeout", 0.3, "--quiet", DWL_LOCK="lockfile")
    out, err = later.communicate(timeout=60)
    assert later.returncode == 1 and out == ""
    assert err.count("\n") == 1 and str(lck) in err and "delete the lock file" in err and "Traceback" not in err
    assert fresh.read_bytes() == before
    lck.unlink()
    ok = start("demonstrate", "--store", fresh, "--quiet", DWL_LOCK="lockfile")
    assert ok.wait(timeout=60) == 0
    assert [r.run_id for r in store.read_summary(fresh).runs] == [1, 2] and store.temp_files(fresh) == []
    assert_sound(fresh)


# ---------------------------------------------------------------- Ctrl-C
def test_sigint_during_a_run_exits_130_and_keeps_finished_runs(fresh: Path):
    proc = practice(fresh, 2000)  # far more than it can finish before the signal, however loaded the machine
    for _ in range(2):
        assert proc.stdout.readline()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert err == "dwl: interrupted; finished work was kept.\n"
    printed = 2 + len(json_lines(out))
    assert practice_ids(fresh)[:printed] == list(range(2, 2 + printed)) and len(practice_ids(fresh)) - printed in (0, 1)
    assert store.temp_files(fresh) == []
    assert_sound(fresh)


def test_sigint_inside_a_commit_lets_it_finish_then_stops(fresh: Path):
    """Cooperative cancellation (dwl_cli.cancel): a run whose commit has begun is committed, and no later run starts."""
    marker = fresh.with_name("paused")
    proc = practice(fresh, TOTAL, pause=f"written:3:{marker}")
    wait_for(marker, proc)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and err == "dwl: interrupted; finished work was kept.\n"
    assert len(json_lines(out)) == 3 and practice_ids(fresh) == [2, 3, 4]
    assert store.temp_files(fresh) == []
    assert_sound(fresh)


def test_a_second_sigint_inside_a_stuck_commit_leaves_the_store_before_it(fresh: Path):
    marker = fresh.with_name("paused")
    proc = practice(fresh, TOTAL, pause=f"written:3:{marker}", hold=True)
    wait_for(marker, proc)
    proc.send_signal(signal.SIGINT)
    wait_for(marker.with_name("paused.interrupted"), proc)  # the first was seen: the commit goes on being stuck
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and err == "dwl: interrupted; finished work was kept.\n"
    assert len(json_lines(out)) == 2 and practice_ids(fresh) == [2, 3]
    assert store.temp_files(fresh) == []  # the interrupted transaction removed its temp file
    assert_sound(fresh)


def pool_workers(pid: int) -> list[int]:
    """The live multiprocessing workers of process ``pid`` (not its resource tracker), read from /proc."""
    kids = [int(c) for t in Path(f"/proc/{pid}/task").iterdir() for c in proc_file(t / "children").split()]
    return [k for k in kids if alive(k) and "spawn_main" in proc_file(Path(f"/proc/{k}/cmdline"))]


def alive(pid: int) -> bool:
    status = proc_file(Path(f"/proc/{pid}/status"))
    return bool(status) and "zombie" not in status


def proc_file(p: Path) -> str:
    """A /proc file's text, or "" for a process (or thread) that has gone meanwhile."""
    try:
        return p.read_bytes().decode(errors="replace")
    except (FileNotFoundError, ProcessLookupError):
        return ""


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs /proc to see the worker processes")
def test_sigint_while_workers_run_stops_them_and_writes_nothing(fresh: Path):
    """The parent, waiting for its workers, passes the Ctrl-C on: they stop between two steps, all exit."""
    before = fresh.read_bytes()
    proc = start("evaluate", "--store", fresh, "--runs", 10_000, "--workers", 2, "--quiet")  # some 15 s of work
    deadline = time.monotonic() + 60
    while len(pool_workers(proc.pid)) < 2:  # the pool's two workers are up
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.05)
    time.sleep(1.0)  # the workers are stepping runs
    workers = pool_workers(proc.pid)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert (proc.returncode, out, err) == (130, "", "dwl: interrupted; finished work was kept.\n")
    assert len(workers) == 2 and not [w for w in workers if alive(w)]
    assert fresh.read_bytes() == before


@pytest.mark.parametrize("how", [signal.SIGTERM, signal.SIGKILL])
def test_workers_end_when_their_parent_is_killed(fresh: Path, how: signal.Signals):
    """A parent killed while its pool works (SIGTERM or SIGKILL run no cleanup) leaves no worker behind."""
    before = fresh.read_bytes()
    proc = start("evaluate", "--store", fresh, "--runs", 10_000, "--workers", 2, "--quiet")
    deadline = time.monotonic() + 60
    while len(pool_workers(proc.pid)) < 2:
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.05)
    workers = pool_workers(proc.pid)
    proc.send_signal(how)
    proc.communicate(timeout=60)
    deadline = time.monotonic() + 30
    while [w for w in workers if alive(w)] and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [w for w in workers if alive(w)]
    assert fresh.read_bytes() == before


# ---------------------------------------------------------------- concurrent writers
WRITERS = 8
LONG_WAIT = 600
"""The writers' --lock-timeout: each waits for the others' transactions (a practice holds the lock for its
run), which on a loaded 2-core machine took more than the default 30 s for the eighth."""


def test_8_concurrent_demonstrations_create_one_store_with_all_8(tmp_path: Path, demo_store: Path):
    path = tmp_path / "new.h5"  # created by whichever writer gets the lock first
    track = demo_store.with_name("short.toml")
    procs = [start("demonstrate", "--store", path, "--track", track, "--seed", 9, "--quiet", "--json",
                   "--lock-timeout", LONG_WAIT) for _ in range(WRITERS)]
    outs = [p.communicate(timeout=2 * LONG_WAIT) for p in procs]
    assert [p.returncode for p in procs] == [0] * WRITERS, [e for _, e in outs]
    rows = [json_lines(o)[0] for o, _ in outs]
    assert sorted(r["run"] for r in rows) == list(range(1, WRITERS + 1))
    s = store.read_summary(path)
    assert [r.run_id for r in s.runs] == list(range(1, WRITERS + 1))
    assert [r.run_index for r in s.runs] == list(range(1, WRITERS + 1))  # each its own seed stream
    assert s.source_names == ("T",) and s.sources[0].n_points == sum(r["points"] for r in rows)
    assert store.temp_files(path) == []
    assert_sound(path)


def test_a_create_race_between_two_tracks_keeps_one_and_refuses_the_other(tmp_path: Path, demo_store: Path):
    """Two demonstrations creating one new store for different tracks, started together (issue 15, item 1):
    whoever comes second, before or after the store appears, is refused; the store holds one track's run."""
    short = demo_store.with_name("short.toml")
    for k in range(3):
        path = tmp_path / f"new{k}.h5"
        procs = [start("demonstrate", "--store", path, "--track", t, "--seed", 9, "--quiet", "--json") for t in (short, "paper")]
        outs = [p.communicate(timeout=120) for p in procs]
        codes = sorted(p.returncode for p in procs)
        assert codes == [0, 2], outs
        loser = next(e for p, (_, e) in zip(procs, outs) if p.returncode == 2)
        assert loser.count("\n") == 1 and "track" in loser
        s = store.read_summary(path)
        assert len(s.runs) == 1 and s.runs[0].run_id == 1
        assert store.read_run(path, 1).track == s.track.name
        assert_sound(path)


def test_8_concurrent_practices_with_lockfile_locks_all_commit(fresh: Path):
    procs = [start("practice", "--store", fresh, "--runs", 1, "--quiet", "--json", "--lock-timeout", LONG_WAIT,
                   DWL_LOCK="lockfile") for _ in range(WRITERS)]
    outs = [p.communicate(timeout=2 * LONG_WAIT) for p in procs]
    assert [p.returncode for p in procs] == [0] * WRITERS, [e for _, e in outs]
    assert sorted(json_lines(o)[0]["run"] for o, _ in outs) == list(range(2, 2 + WRITERS))
    assert practice_ids(fresh) == list(range(2, 2 + WRITERS))
    assert not fresh.with_name(fresh.name + ".lck").exists()
    assert_sound(fresh)  # each practice run's update chained on the weights the one before committed


@pytest.mark.parametrize(("method", "suffix"), [("flock", ".lock"), ("lockfile", ".lck")])
def test_lock_held_too_long_is_a_clear_error_and_no_change(fresh: Path, monkeypatch: pytest.MonkeyPatch,
                                                            method: str, suffix: str):
    monkeypatch.setenv("DWL_LOCK", method)
    before = fresh.read_bytes()
    with store_lock(fresh, 1.0):  # another dwl process, as far as the lock can tell
        t0 = time.monotonic()
        r = dwl("practice", "--store", fresh, "--runs", 1, "--lock-timeout", 0.4)
        waited = time.monotonic() - t0
    assert r.exit_code == 1 and r.stdout == ""
    line = r.stderr.strip()
    assert "\n" not in line and line.startswith("dwl: error: ") and str(fresh) in line
    assert f"more than 0.4 s (lock file {fresh}{suffix})" in line and "raise --lock-timeout" in line
    assert waited >= 0.4
    assert fresh.read_bytes() == before and store.temp_files(fresh) == []


# ---------------------------------------------------------------- the crash hooks stay in the tests
def test_production_reads_no_test_hook_and_sets_no_stage_observer():
    from dwl_cli.store import commit

    package = Path(store.__file__).resolve().parents[1]
    assert not [p for p in package.rglob("*.py") if "DWL_TEST" in p.read_text()]
    assert commit.on_stage is None  # only tests/launch_dwl.py sets it, in its own process
    assert store.TRANSACTION_STAGES == ("locked", "copied", "written", "journaled", "synced", "replaced")


def test_ctrl_c_while_dwl_starts_up_is_one_line_and_exit_130():
    """A Ctrl-C that lands while the command line is still being imported (issue 15, item 2): no traceback.
    Deterministic: the import of dwl_cli.cli is made to raise KeyboardInterrupt, as a signal landing there would."""
    code = ("import sys, importlib.abc\n"
            "class Interrupt(importlib.abc.MetaPathFinder):\n"
            "    def find_spec(self, name, path, target=None):\n"
            "        if name == 'dwl_cli.cli':\n"
            "            raise KeyboardInterrupt\n"
            "sys.meta_path.insert(0, Interrupt())\n"
            "from dwl_cli.entry import main\n"
            "main()\n")
    r = subprocess.run([sys.executable, "-c", code, "info"], capture_output=True, text=True, timeout=60, env=_env())
    assert r.returncode == 130 and r.stderr == "dwl: interrupted before any work was done.\n" and r.stdout == ""


def test_ctrl_c_while_the_command_line_is_parsed_is_one_line_and_exit_130(monkeypatch: pytest.MonkeyPatch):
    """typer turns a Ctrl-C that lands while it parses (and lazily imports its own modules) into a silent exit
    130; dwl says what happened, as at start-up."""
    from typer.core import TyperGroup

    def interrupted(self, *args, **kw):
        raise KeyboardInterrupt

    monkeypatch.setattr(TyperGroup, "make_context", interrupted)
    r = dwl("info")
    assert (r.exit_code, r.stdout, r.stderr) == (130, "", "dwl: interrupted before any work was done.\n")
