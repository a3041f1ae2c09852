"""Crash safety of the store: a writer SIGKILLed at each stage of a commit and at 50 random moments loses no
committed run and exposes no uncommitted one, to dwl or to plain h5py; a backup restored with ``cp -r`` is what
every later command reads; planted, truncated, huge and FIFO side files never damage the store, never hang a
command and are never read whole.

The writers are `dwl practice` subprocesses on the short track, run through ``tests/launch_dwl.py``, whose stage
observer pauses a commit at a stage of :data:`dwl_cli.store.TRANSACTION_STAGES` (to kill it exactly there), slows
every commit (``--slow``) and traces the stages reached (``--trace``), so that a test knows where a timed kill
landed.  After every kill the store is read by dwl (:func:`crashkit.assert_exposes_only_committed`) and compared
with an uninterrupted practice of the same seed: run ``i`` of a practice draws its numbers from (seed, ``i``), so a
killed-and-resumed practice is a prefix of the uninterrupted one, run for run and point for point.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import h5py
import numpy as np
import pytest
from crashkit import (
    assert_exposes_only_committed,
    catalog,
    check_json,
    child_env,
    digest,
    make_short_store,
    practice,
    practice_ids,
    wait_for,
)
from helpers import copy_store, dwl, json_lines

from dwl_cli import store
from dwl_cli.store.schema import number_key

STAGES = store.TRANSACTION_STAGES
TOTAL = 40
"""The practice runs of the uninterrupted reference; a killed practice never gets this far."""


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    """One demonstration on the short track (run 1). Never modified."""
    return make_short_store(tmp_path_factory.mktemp("crash"))


@pytest.fixture(scope="module")
def reference(base: Path, tmp_path_factory) -> Path:
    """``base`` and an uninterrupted `dwl practice --runs TOTAL --seed 3`: what every killed practice is a prefix of."""
    path = tmp_path_factory.mktemp("reference") / "store"
    shutil.copytree(base, path)
    r = dwl("practice", "--store", path, "--runs", TOTAL, "--seed", 3, "-q")
    assert r.exit_code == 0, r.stderr
    return path


@pytest.fixture
def fresh(base: Path, tmp_path: Path) -> Path:
    return copy_store(base, tmp_path)


def assert_prefix_of(path: Path, ref: Path) -> None:
    """The store at ``path`` holds exactly the first runs of the uninterrupted practice ``ref``: the same runs, the
    points taken from them and no other, and the weights after its last run."""
    got, want = store.read_summary(path), store.read_summary(ref)
    k = len(got.runs)
    assert got.runs == want.runs[:k]
    points, ref_points, ref_origins = store.read_all_points(path), store.read_all_points(ref), store.read_point_origins(ref)
    for name, (obs, act) in ref_points.items():
        keep = ref_origins[name][0] <= k
        if name not in points:
            assert not keep.any(), name
            continue
        np.testing.assert_array_equal(points[name][0], obs[keep])
        np.testing.assert_array_equal(points[name][1], act[keep])
    last = store.read_run(ref, k)
    if last.kind == "practice":
        assert {n: got.log_weights[n] for n in last.source_names} == dict(zip(last.source_names,
                                                                            map(float, last.log_weights_after)))


def garbage(path: Path) -> set[str]:
    return {str(Path(g).relative_to(path)) for g in store.verify(path).garbage}


def repair_with_the_cli(path: Path) -> int:
    """`dwl check --repair` after making the garbage two hours old (it removes only what is older than an hour)."""
    files = store.verify(path).garbage
    old = time.time() - 7200
    for f in files:
        os.utime(f, (old, old), follow_symlinks=False)
    r = dwl("check", "--store", path, "--repair", "--json")
    assert r.exit_code == 0, r.stdout + r.stderr
    assert f'"removed": {len(files)}' in r.stdout and '"garbage": 0' in r.stdout
    assert store.verify(path).garbage == ()
    return len(files)


def kill(proc: subprocess.Popen) -> str:
    proc.send_signal(signal.SIGKILL)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL, (proc.returncode, err)
    return out


# ---------------------------------------------------------------- SIGKILL at each stage
@pytest.mark.slow
def test_sigkill_at_each_stage_of_a_commit_loses_nothing_and_exposes_nothing(fresh: Path, reference: Path, tmp_path: Path):
    """Killed at each stage of its first and second commit: the runs committed before are there, the one being
    committed is there exactly when its log entry was made ("committed"), and what the killed commit wrote is
    garbage (its data file in tmp/ once "written", in data/ once "placed"), holding a run no reader shows."""
    plan = [(stage, n) for n in (1, 2) for stage in STAGES]
    plan = [plan[i] for i in np.random.default_rng(6).permutation(len(plan))]
    marker = tmp_path / "paused"
    for stage, n in plan:
        done, left = len(practice_ids(fresh)), garbage(fresh)
        marker.unlink(missing_ok=True)
        proc = practice(fresh, TOTAL - done, pause=f"{stage}:{n}:{marker}")
        wait_for(marker, proc)
        out = kill(proc)
        assert len(json_lines(out)) == n - 1
        committed = n - 1 + (stage == "committed")
        assert practice_ids(fresh) == list(range(2, 2 + done + committed)), (stage, n)
        new = garbage(fresh) - left
        where = {"written": "tmp", "placed": "data"}.get(stage)
        assert [g.split("/")[0] for g in new] == ([where] if where else []), (stage, new)
        for g in new:  # the killed commit's whole data file: its run is in it, and in no reader
            uncommitted = 1 + done + n
            with h5py.File(fresh / g, "r") as f:
                assert f"runs/{number_key(uncommitted)}/obs" in f
            assert len(store.read_summary(fresh).runs) == uncommitted - 1
        assert_exposes_only_committed(fresh)
        assert_prefix_of(fresh, reference)
    assert repair_with_the_cli(fresh) == 4  # two kills at "written", two at "placed"
    assert len(practice_ids(fresh)) == 6  # (n - 1) + 1 at "committed", summed over the kills
    r = dwl("practice", "--store", fresh, "--runs", 3, "--seed", 3, "-q")  # the next writer
    assert r.exit_code == 0, r.stderr
    assert practice_ids(fresh) == list(range(2, 2 + 6 + 3))
    assert_exposes_only_committed(fresh)
    assert_prefix_of(fresh, reference)


@pytest.mark.slow
def test_a_kill_after_the_entry_of_a_checkpoint_version_leaves_a_readable_log_without_its_checkpoint(fresh: Path):
    """Version 64 is committed with its checkpoint; killed between the two, the log has no checkpoint, which is
    only a shortcut: every reader reads the entries, and the next writer goes on."""
    for i in range(62):  # versions 2..63
        store.transaction(fresh, lambda tx, i=i: tx.put_record("note", {"i": i}))
    assert store.read_summary(fresh).version == 63
    marker = fresh.with_name("paused")
    proc = practice(fresh, 3, pause=f"committed:1:{marker}")
    wait_for(marker, proc)
    kill(proc)
    assert store.read_summary(fresh).version == 64 and practice_ids(fresh) == [2]
    assert not (fresh / "log" / f"{64:020d}.checkpoint.json").exists()
    assert_exposes_only_committed(fresh)
    r = dwl("practice", "--store", fresh, "--runs", 1, "--seed", 3, "-q")
    assert r.exit_code == 0, r.stderr
    assert practice_ids(fresh) == [2, 3] and store.read_summary(fresh).version == 65
    assert_exposes_only_committed(fresh)


# ---------------------------------------------------------------- SIGKILL at 50 random moments
STORES, KILLS_PER_STORE = 5, 10
SLOW = 0.02
"""Seconds every commit of a timed-killed writer sleeps between writing its data file and placing it."""


def stages_reached(trace: Path) -> list[str]:
    return trace.read_text().split() if trace.exists() else []


@pytest.mark.slow
def test_sigkill_at_50_random_moments_loses_nothing_and_exposes_nothing(base: Path, reference: Path, tmp_path: Path):
    """50 kills at moments drawn from a seeded generator, on 5 stores: 1 in 5 at a time after the writer started
    (start-up, reading, the first run; before its second commit), the others at a time after its first or second
    commit began (inside the commit or the next run).  After each: every run the writer printed is stored, a run is stored exactly when
    its log entry was made (the trace says which stage the writer last reached), every catalogued file reads
    whole in h5py, `dwl check` is sound, and the store is a prefix of the uninterrupted practice."""
    rng = np.random.default_rng(27)
    landed: Counter[str] = Counter()
    checked = opened = left = 0
    for k in range(STORES):
        path = tmp_path / f"store{k}"
        shutil.copytree(base, path)
        for _ in range(KILLS_PER_STORE):
            done, waste_before = len(practice_ids(path)), len(store.verify(path).garbage)
            trace = tmp_path / "trace"
            trace.unlink(missing_ok=True)
            after_start = rng.random() < 0.2
            nth, delay = int(rng.integers(1, 3)), float(rng.uniform(0, 2.0) if after_start else rng.uniform(0, 0.08))
            proc = practice(path, TOTAL - done, slow=SLOW, trace=trace)
            started, deadline = time.monotonic(), time.monotonic() + 120
            if after_start:  # but before its second commit begins: a writer commits at most two runs per kill
                while time.monotonic() < started + delay and stages_reached(trace).count("changed") < 2:
                    time.sleep(0.002)
            else:
                while stages_reached(trace).count("changed") < nth:
                    assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
                    time.sleep(0.002)
                time.sleep(delay)
            out = kill(proc)
            seen = stages_reached(trace)
            landed[seen[-1] if seen else "start"] += 1
            commits, printed, now = seen.count("committed"), len(json_lines(out)), len(practice_ids(path)) - done
            # between placing its file and tracing "committed" a writer may or may not have made its entry
            assert now - commits in ((0, 1) if seen[-1:] == ["placed"] else (0,)), (seen, now)
            assert printed <= now <= printed + 1
            assert practice_ids(path) == list(range(2, 2 + done + now))
            files, waste = assert_exposes_only_committed(path)
            opened, left, checked = opened + files, left + waste - waste_before, checked + 1
            assert_prefix_of(path, reference)
        repair_with_the_cli(path)
        r = dwl("practice", "--store", path, "--runs", 1, "--seed", 3, "-q")  # the next writer
        assert r.exit_code == 0, r.stderr
        assert_exposes_only_committed(path)
        assert_prefix_of(path, reference)
    assert checked == STORES * KILLS_PER_STORE == 50
    print(f"\n[random kills] {checked} kills on {STORES} stores; last stage reached: {dict(landed)}; "
          f"{opened} opens of catalogued data files with h5py after the kills, 0 failures; {left} files left as garbage "
          "by the kills (reported by check, removed by --repair)")


# ---------------------------------------------------------------- restoring a backup
def cp_r(src: Path, dst: Path) -> None:
    """Restore ``dst`` from the backup ``src`` as a person does: remove it, then ``cp -r``."""
    shutil.rmtree(dst)
    subprocess.run(["cp", "-r", str(src), str(dst)], check=True)


def info_runs(path: Path) -> int:
    r = subprocess.run([sys.executable, "-m", "dwl_cli", "info", "--store", str(path), "--json"], capture_output=True,
                       text=True, env=child_env(), timeout=120)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)["runs"]["total"]


@pytest.mark.slow
def test_a_backup_restored_with_cp_r_after_a_killed_commit_is_what_every_command_reads(fresh: Path, reference: Path,
                                                                                       tmp_path: Path):
    """A writer is killed mid-commit (its file placed in data/, its entry not made); the store is then restored from
    a backup with ``cp -r``, a newer backup and then an older one.  `dwl info` and `dwl check` show exactly the
    backup's runs, neither changes a byte, and the next writer numbers its run after the backup's.  This process
    wrote the store (its writer's cache knows a newer version than either backup), and still reads the backup."""
    oldest = tmp_path / "backup-oldest"
    subprocess.run(["cp", "-r", str(fresh), str(oldest)], check=True)  # run 1
    assert dwl("practice", "--store", fresh, "--runs", 3, "--seed", 3, "-q").exit_code == 0
    marker = tmp_path / "paused"
    proc = practice(fresh, 5, pause=f"placed:1:{marker}")
    wait_for(marker, proc)
    kill(proc)
    newer = tmp_path / "backup-newer"  # taken after the kill: the killed writer's file is in it, as garbage
    subprocess.run(["cp", "-r", str(fresh), str(newer)], check=True)
    assert dwl("practice", "--store", fresh, "--runs", 2, "--seed", 3, "-q").exit_code == 0  # runs 5, 6
    marker.unlink()
    proc = practice(fresh, 5, pause=f"placed:1:{marker}")  # and killed again, mid-commit
    wait_for(marker, proc)
    kill(proc)
    assert practice_ids(fresh) == [2, 3, 4, 5, 6]
    for backup, runs in ((newer, 4), (oldest, 1)):
        cp_r(backup, fresh)
        before = digest(fresh)
        assert info_runs(fresh) == runs
        report = check_json(fresh)
        assert report["runs"] == runs and report["garbage"] == (1 if backup == newer else 0)
        assert [r.run_id for r in store.read_summary(fresh).runs] == list(range(1, runs + 1))
        assert digest(fresh) == before == digest(backup)  # read commands change nothing; nothing undoes the restore
        assert_prefix_of(fresh, reference)
        r = dwl("practice", "--store", fresh, "--runs", 1, "--seed", 3, "-q")  # in this process, after its own commits
        assert r.exit_code == 0, r.stderr
        assert [r.run_id for r in store.read_summary(fresh).runs] == list(range(1, runs + 2))
        assert_exposes_only_committed(fresh)
        assert_prefix_of(fresh, reference)
        assert all(digest(fresh)[k] == v for k, v in before.items())  # the writer only added files


def test_a_restore_to_another_history_of_the_same_length_is_read_as_it_is(fresh: Path, tmp_path: Path):
    """Restored to a backup whose newest version has the number, but not the entry, that this process last
    committed, a writer here reads the restored entry (its cache is checked against the entry's checksum)."""
    backup = tmp_path / "backup"
    shutil.copytree(fresh, backup)
    assert dwl("practice", "--store", fresh, "--runs", 1, "--seed", 3, "-q").exit_code == 0  # version 2 here
    assert dwl("practice", "--store", backup, "--runs", 1, "--seed", 4, "-q").exit_code == 0  # another version 2
    cp_r(backup, fresh)
    assert dwl("practice", "--store", fresh, "--runs", 1, "--seed", 3, "-q").exit_code == 0
    runs = store.read_summary(fresh).runs
    assert runs[1] == store.read_summary(backup).runs[1] and len(runs) == 3
    assert_exposes_only_committed(fresh)


# ---------------------------------------------------------------- planted side files
HUGE = 2 * 2**30
RSS_LIMIT = 2**30
"""The most memory (peak RSS) a command may use on a store beside a planted 2 GiB file: it must not read it."""


def run_measured(*args, timeout: float = 180.0) -> tuple[int, str, str, int]:
    """``python -m dwl_cli ARGS...``: exit code, stdout, stderr and the child's peak RSS in bytes (os.wait4); a
    command still running after ``timeout`` seconds is killed and the test fails (it hung)."""
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen([sys.executable, "-m", "dwl_cli", *map(str, args)], stdout=out, stderr=err,
                                stdin=subprocess.DEVNULL, env=child_env())
        deadline = time.monotonic() + timeout
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.monotonic() > deadline:
                proc.kill()
                os.wait4(proc.pid, 0)
                proc.returncode = -9
                pytest.fail(f"dwl {' '.join(map(str, args))} hung for {timeout} s")
            time.sleep(0.02)
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        return proc.returncode, out.read(), err.read(), usage.ru_maxrss * 1024


def one_line(err: str, *fragments: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dwl: error: "), err
    assert "Traceback" not in err and "internal error" not in err
    for f in fragments:
        assert f in lines[0], (f, lines[0])
    return lines[0]


def next_entry(path: Path) -> Path:
    return path / "log" / f"{catalog(path)['version'] + 1:020d}.json"


def a_data_file(path: Path) -> Path:
    return path / min(catalog(path)["files"])


def huge(p: Path) -> None:
    with open(p, "wb") as f:
        f.truncate(HUGE)  # sparse: no disk used


def junk(p: Path, n: int = 5000) -> None:
    p.write_bytes(np.random.default_rng(len(str(p))).bytes(n))


def plant_junk(path: Path) -> list[Path]:
    """Random files with names no entry has, in the store's directory and in data/, log/ and tmp/, and FIFOs."""
    planted = [path / "junk.bin", path / "data" / "junk.h5", path / "data" / "notes.txt", path / "log" / "junk.json",
               path / "log" / ("0" * 19 + "1.json~"), path / "log" / ("0" * 19 + "2.json\n"),
               path / "log" / ("\u0661" * 20 + ".json"), path / "log" / ("0" * 19 + ".json"), path / "tmp" / "x.h5"]
    for p in planted:
        junk(p)
    for p in (path / "fifo", path / "log" / "fifo", path / "tmp" / "fifo.h5"):
        os.mkfifo(p)
        planted.append(p)
    return planted


def plant_old_journal(path: Path) -> list[Path]:
    """What the single-file store of an older dwl kept beside itself: a journal, here random bytes and a FIFO."""
    beside, inside = path.with_name(f".{path.name}.journal"), path / f".{path.name}.journal"
    junk(beside, 70_000)
    os.mkfifo(inside)
    return [beside, inside]


def move_aside(p: Path, make) -> Path:
    """Move the catalogued file ``p`` aside and make ``make(p)`` in its place; return where it went."""
    aside = p.with_name(p.name + ".aside")
    os.rename(p, aside)
    make(p)
    return aside


def truncated_next_entry(path: Path) -> list[Path]:
    p = next_entry(path)
    p.write_bytes((path / "log" / f"{1:020d}.json").read_bytes()[:300])
    return [p]


def made(make, where):
    """A planter: ``make(p)`` at the path ``where(store)``."""
    def plant(path: Path) -> list[Path]:
        p = where(path)
        make(p)
        return [p]
    return plant


def replacing_a_data_file(make):
    """A planter: a catalogued data file moved aside and ``make(p)`` in its place."""
    def plant(path: Path) -> tuple[list[Path], Path]:
        p = a_data_file(path)
        return [p], move_aside(p, make)
    return plant


CASES = {  # name: (plant(store) -> the planted paths [, where the file it replaces went], behaviour, the problem)
    "old journal": (plant_old_journal, "ignored", None),
    "junk": (plant_junk, "garbage", None),
    "truncated next entry": (truncated_next_entry, "refused", "fails its checksum"),
    "huge next entry": (made(huge, next_entry), "refused", "MiB dwl reads from a log entry"),
    "FIFO at the next entry": (made(os.mkfifo, next_entry), "refused", "named pipe (FIFO)"),
    "entry of version 10**9": (made(junk, lambda s: s / "log" / f"{10**9:020d}.json"), "refused",
                               "the log has no entry for version"),
    "huge unnamed data file": (made(huge, lambda s: s / "data" / ("ab" * 16 + ".h5")), "garbage", None),
    "FIFO unnamed data file": (made(os.mkfifo, lambda s: s / "data" / ("cd" * 16 + ".h5")), "garbage", None),
    "huge at a data file": (replacing_a_data_file(huge), "damaged", f"has {HUGE} bytes, the catalog says"),
    "FIFO at a data file": (replacing_a_data_file(os.mkfifo), "damaged", "named pipe (FIFO)"),
}


@pytest.fixture(scope="module")
def practiced(base: Path, tmp_path_factory) -> Path:
    """``base`` and `dwl practice --runs 2`: practice runs, points of three sources, records. Never modified."""
    path = tmp_path_factory.mktemp("planted") / "store"
    shutil.copytree(base, path)
    assert dwl("practice", "--store", path, "--runs", 2, "--seed", 3, "-q").exit_code == 0
    return path


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_a_planted_side_file_never_damages_the_store_never_hangs_and_is_never_read_whole(case: str, practiced: Path,
                                                                                        tmp_path: Path):
    """`dwl info`, `dwl check` and a writer (`dwl practice`) each finish (no FIFO blocks them), in little memory
    (nothing planted is read whole).  A file no entry names is ignored (beside the store, or in its directory) or
    counted as garbage (in data/, log/, tmp/), which `repair` removes; a damaged or planted entry at the newest
    version refuses every command with one line, as does a catalogued data file replaced by something else for
    the commands that read it; moving the planted file aside restores the store, byte for byte."""
    path = tmp_path / "store"
    shutil.copytree(practiced, path)
    before = digest(path)
    plant, behaviour, fragment = CASES[case]
    got = plant(path)
    planted, aside = got if isinstance(got, tuple) else (got, None)
    runs = len(store.read_summary(practiced).runs)
    results = {cmd: run_measured(*args) for cmd, args in (
        ("info", ("info", "--store", path)), ("check", ("check", "--store", path, "--json")),
        ("practice", ("practice", "--store", path, "--runs", 1, "--seed", 3, "-q")))}
    for cmd, (code, out, err, rss) in results.items():
        assert rss < RSS_LIMIT, (cmd, rss)
    print(f"\n[planted {case}] peak RSS {max(r[3] for r in results.values()) / 2**20:.0f} MiB")
    (info, _, info_err, _), (check, check_out, check_err, _), (writer, _, writer_err, _) = results.values()
    if behaviour in ("ignored", "garbage"):
        assert (info, check, writer) == (0, 0, 0), (info_err, check_err, writer_err)
        assert len(store.read_summary(path).runs) == runs + 1
        waste = {p for p in planted if p.parent.name in ("data", "log", "tmp")} if behaviour == "garbage" else set()
        assert set(store.verify(path).garbage) == waste
        assert f'"garbage": {len(waste)}' in check_out
        assert set(store.repair(path, tuple(waste), age=0)) == waste
        assert all(os.path.lexists(p) for p in set(planted) - waste)  # what is outside the layout is not dwl's to remove
        assert all(digest(path).get(k) == v for k, v in before.items())  # the store's files: unchanged
        assert_exposes_only_committed(path)
        return
    assert check == 1 and '"ok": false' in check_out and check_out.count(fragment) == 1, check_out
    one_line(check_err, "1 problem(s) found")
    one_line(writer_err, fragment, "damaged dwl store")
    assert writer == 2
    if behaviour == "refused":  # the catalog cannot be read to its newest version: nothing is
        assert info == 2
        one_line(info_err, fragment)
    else:  # info reads the catalog only
        assert info == 0, info_err
    for p in planted:
        os.unlink(p)
    if aside is not None:
        os.rename(aside, planted[0])
    assert digest(path) == before
    assert_exposes_only_committed(path)
