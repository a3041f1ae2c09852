"""Readers and writers of one store: readers (dwl's and plain h5py's) never fail or block while another process
commits; writers serialize through the log (put-if-absent, the change run again on the newer version): 8 at once,
creating a store at once, and on a file system where locks fail; the store needs no lock, fcntl or ctypes.

Every subprocess runs ``sys.executable -m dwl_cli`` (or ``tests/launch_dwl.py`` with ``--trace``, to count how
often each writer ran its change) on the short track.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from crashkit import (
    alive,
    assert_exposes_only_committed,
    assert_sound,
    catalog,
    child_env,
    digest,
    make_short_store,
    pool_workers,
    practice_ids,
    start,
)
from helpers import json_lines, raised, refused

from dwl_cli import store
from dwl_cli.errors import LockTimeout

LONG_WAIT = 600
"""The writers' --lock-timeout: how long each may keep losing the race to the others (never reached here)."""


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    """One demonstration on the short track (run 1); the track is ``base.parent / "short.toml"``. Never modified."""
    return make_short_store(tmp_path_factory.mktemp("hard"))


@pytest.fixture
def fresh(base: Path, tmp_path: Path) -> Path:
    path = tmp_path / "store"
    shutil.copytree(base, path)
    return path


def finish(procs: list[subprocess.Popen], timeout: float = 2 * LONG_WAIT) -> list[str]:
    outs = [p.communicate(timeout=timeout) for p in procs]
    assert [p.returncode for p in procs] == [0] * len(procs), [e for _, e in outs]
    return [o for o, _ in outs]


def changes_and_commits(traces: list[Path]) -> tuple[int, int]:
    """How often the traced writers ran a change, and how many commits they made."""
    seen = Counter(s for t in traces for s in t.read_text().split())
    return seen["changed"], seen["committed"]


# ---------------------------------------------------------------- readers while a writer commits
READER = r"""
import hashlib, json, os, sys
import h5py
import numpy as np
from dwl_cli import store

path, stop = sys.argv[1], sys.argv[2]
opens = reads = 0
failures, versions = [], set()

def catalogued():
    names = sorted(n for n in os.listdir(os.path.join(path, "log")) if len(n) == 25 and n.endswith(".json"))
    files = set()
    for n in names:
        with open(os.path.join(path, "log", n), "rb") as f:
            body, sha = f.read().rstrip(b"\n").rsplit(b"\n", 1)
        assert hashlib.sha256(body).hexdigest().encode() == sha, n
        files |= set(json.loads(body)["files"])
    return files

print("ready", flush=True)
while not os.path.exists(stop):
    try:
        for name in sorted(catalogued()):
            with h5py.File(os.path.join(path, name), "r") as f:  # HDF5's default file locking
                f.visititems(lambda k, o: np.asarray(o[()]) if isinstance(o, h5py.Dataset) else None)
            opens += 1
        s = store.read_summary(path)
        with store.snapshot(path) as snap:
            snap.all_points()
            snap.run(len(s.runs))
        versions.add(s.version)
        reads += 1
    except Exception as e:
        failures.append(f"{type(e).__name__}: {e}")
print(json.dumps({"opens": opens, "reads": reads, "failures": failures, "versions": sorted(versions)}))
"""


@pytest.mark.slow
def test_readers_never_fail_while_another_process_commits(fresh: Path, tmp_path: Path):
    """A loop of plain h5py readers, opening every data file the catalog names and reading every dataset, and of
    dwl readers (summary, every point, the newest run), while `dwl practice` commits 12 versions: no failure."""
    stop = tmp_path / "stop"
    reader = subprocess.Popen([sys.executable, "-c", READER, str(fresh), str(stop)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=child_env())
    assert reader.stdout.readline() == "ready\n"
    writer = start("practice", "--store", fresh, "--runs", 12, "--seed", 3, "--quiet")
    finish([writer])
    stop.touch()
    out, err = reader.communicate(timeout=300)
    assert reader.returncode == 0, err
    got = json.loads(out)
    assert got["failures"] == [] and got["opens"] > 0 and got["reads"] > 0
    assert len(got["versions"]) > 1  # it read while the versions came
    assert practice_ids(fresh) == list(range(2, 14))
    assert_exposes_only_committed(fresh)
    print(f"\n[readers] {got['opens']} plain h5py opens of catalogued data files and {got['reads']} dwl reads "
          f"during 12 commits, versions {got['versions'][0]}..{got['versions'][-1]} seen: 0 failures")


# ---------------------------------------------------------------- writers serialize through the log
WRITERS = 8


@pytest.mark.slow
def test_8_concurrent_practices_each_commit_every_run_exactly_once(fresh: Path, tmp_path: Path):
    """8 `dwl practice --runs 2` at once: runs 2..17 without a gap or a repeat, each printed by the writer that
    committed it; every update chained on the weights the commit before it made (`dwl check` recomputes them all);
    a writer that lost the race ran its change again and left nothing behind."""
    traces = [tmp_path / f"trace{i}" for i in range(WRITERS)]
    procs = [start("practice", "--store", fresh, "--runs", 2, "--seed", 3, "--json", "--quiet", "--lock-timeout",
                   LONG_WAIT, trace=t) for t in traces]
    outs = finish(procs)
    printed = sorted(row["run"] for o in outs for row in json_lines(o))
    assert printed == list(range(2, 2 + 2 * WRITERS))
    assert practice_ids(fresh) == printed and catalog(fresh)["runs"] == [1, *printed]
    assert store.verify(fresh).garbage == ()  # each lost attempt removed its data file
    assert_sound(fresh)
    changes, commits = changes_and_commits(traces)
    assert commits == 2 * WRITERS and changes >= commits
    print(f"\n[8 writers] {commits} commits, {changes - commits} changes run again after losing the race")


@pytest.mark.slow
def test_concurrent_demonstrations_create_one_store_and_the_others_append(base: Path, tmp_path: Path):
    """4 `dwl demonstrate` creating one new store at once: exactly one creates it (the only entry with settings
    is version 1's), the others append their run to it; each run its own seed stream."""
    path = tmp_path / "new"
    track = base.parent / "short.toml"
    procs = [start("demonstrate", "--store", path, "--track", track, "--seed", 9, "--quiet", "--json",
                   "--lock-timeout", LONG_WAIT) for _ in range(4)]
    outs = finish(procs)
    assert sorted(json_lines(o)[0]["run"] for o in outs) == [1, 2, 3, 4]
    entries = [json.loads((path / "log" / f"{v:020d}.json").read_bytes().split(b"\n")[0]) for v in (1, 2, 3, 4)]
    assert [("created" in e["settings"]) for e in entries] == [True, False, False, False]
    s = store.read_summary(path)
    assert [(r.run_id, r.run_index) for r in s.runs] == [(i, i) for i in (1, 2, 3, 4)]
    assert s.track.name == "short"
    assert store.verify(path).garbage == ()
    assert_sound(path)


@pytest.mark.slow
def test_a_create_race_between_two_tracks_keeps_one_and_refuses_the_other_in_one_line(base: Path, tmp_path: Path):
    """Two demonstrations creating one new store for different tracks, started together: whoever comes second,
    before or after the store appears, is refused with one line naming the track; the store holds one run."""
    short = base.parent / "short.toml"
    for k in range(3):
        path = tmp_path / f"new{k}"
        procs = [start("demonstrate", "--store", path, "--track", t, "--seed", 9, "--quiet", "--json")
                 for t in (short, "paper")]
        outs = [p.communicate(timeout=300) for p in procs]
        assert sorted(p.returncode for p in procs) == [0, 2], outs
        (_, loser), = [(o, e) for p, (o, e) in zip(procs, outs) if p.returncode == 2]
        assert loser.count("\n") == 1 and loser.startswith("dwl: error: ") and "track" in loser, loser
        s = store.read_summary(path)
        assert [r.run_id for r in s.runs] == [1] and store.read_run(path, 1).track == s.track.name
        assert store.verify(path).garbage == ()
        assert_sound(path)


def test_a_change_runs_again_on_the_version_another_writer_committed_first(fresh: Path):
    """A writer whose version was taken meanwhile discards its data file and runs its change again, on the
    newer version: what it commits is computed from what the other writer committed."""
    seen = []

    def change(tx: store.Transaction) -> int:
        seen.append(len(tx.records("evaluation")))
        if len(seen) == 1:  # another writer commits between this one's reading and its commit
            store.transaction(fresh, lambda other: other.put_record("evaluation", {"by": "other"}))
        tx.add_source("P", "teacher")
        tx.add_points("P", np.full((3, 5), 0.1 * len(seen)), np.zeros((3, 2)))
        return tx.put_record("evaluation", {"by": "me", "saw": seen[-1]})

    assert store.transaction(fresh, change) == 2
    assert seen == [0, 1]
    assert store.read_records(fresh, "evaluation") == [{"by": "other"}, {"by": "me", "saw": 1}]
    assert store.read_points(fresh, "P")[0].tolist() == [[0.2] * 5] * 3  # the second run's points
    assert store.verify(fresh).garbage == ()  # the first run's data file is gone
    assert_exposes_only_committed(fresh)


def test_a_writer_that_keeps_losing_gives_up_after_its_timeout_in_one_line_having_written_nothing(fresh: Path):
    def change(tx: store.Transaction) -> None:
        store.transaction(fresh, lambda other: other.put_record("note", {"by": "other"}))  # always first
        tx.put_record("note", {"by": "me"})

    refused(raised(LockTimeout, store.transaction, fresh, change, timeout=0.2), "other writers kept committing",
            "nothing was written", code=1)
    notes = store.read_records(fresh, "note")
    assert notes and {"by": "me"} not in notes
    assert store.verify(fresh).garbage == ()


# ---------------------------------------------------------------- no locks, no fcntl, no ctypes
NO_LOCKS_PY = '''\
"""Test-only sitecustomize: every lock of Python's fcntl module fails, as on a network file system without locks."""
import errno
import fcntl

def _refuse(*args, **kwargs):
    raise OSError(errno.ENOLCK, "No locks available (a test's file system without locks)")

_real = fcntl.fcntl
_LOCKS = {fcntl.F_SETLK, fcntl.F_SETLKW, fcntl.F_GETLK, *(getattr(fcntl, n) for n in
          ("F_OFD_SETLK", "F_OFD_SETLKW", "F_OFD_GETLK") if hasattr(fcntl, n))}

def _fcntl(fd, cmd, *args):
    if cmd in _LOCKS:
        _refuse()
    return _real(fd, cmd, *args)

fcntl.flock = fcntl.lockf = _refuse
fcntl.fcntl = _fcntl
'''
NO_LOCKS_C = r"""
#define _GNU_SOURCE
#include <dlfcn.h>
#include <errno.h>
#include <fcntl.h>
#include <stdarg.h>
#include <sys/types.h>

/* Every lock of the C library fails with ENOLCK, as on a network file system without locks. */
int flock(int fd, int op) { (void)fd; (void)op; errno = ENOLCK; return -1; }
int lockf(int fd, int cmd, off_t len) { (void)fd; (void)cmd; (void)len; errno = ENOLCK; return -1; }
int lockf64(int fd, int cmd, off_t len) { (void)fd; (void)cmd; (void)len; errno = ENOLCK; return -1; }

static int is_lock(int cmd) {
    return cmd == F_SETLK || cmd == F_SETLKW || cmd == F_GETLK
        || cmd == F_OFD_SETLK || cmd == F_OFD_SETLKW || cmd == F_OFD_GETLK;
}

#define WRAP(name) \
int name(int fd, int cmd, ...) { \
    va_list ap; va_start(ap, cmd); void *arg = va_arg(ap, void *); va_end(ap); \
    if (is_lock(cmd)) { errno = ENOLCK; return -1; } \
    static int (*real)(int, int, ...); \
    if (!real) real = (int (*)(int, int, ...))dlsym(RTLD_NEXT, #name); \
    return real(fd, cmd, arg); \
}
WRAP(fcntl)
WRAP(fcntl64)
"""


def no_lock_env(tmp_path: Path) -> tuple[dict[str, str], bool]:
    """The environment of a process on a file system where every lock fails: Python's fcntl (a sitecustomize on
    PYTHONPATH) and, where a C compiler is at hand, the C library's (an LD_PRELOAD library, which HDF5 meets too).
    Returns it and whether the C library's locks fail as well."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(NO_LOCKS_PY)
    env = child_env()
    env["PYTHONPATH"] = os.pathsep.join([str(site), env["PYTHONPATH"]])
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc and sys.platform.startswith("linux"):
        (tmp_path / "nolocks.c").write_text(NO_LOCKS_C)
        lib = tmp_path / "nolocks.so"
        if subprocess.run([cc, "-shared", "-fPIC", "-o", str(lib), str(tmp_path / "nolocks.c"), "-ldl"],
                          capture_output=True).returncode == 0:
            env["LD_PRELOAD"] = str(lib)
    return env, "LD_PRELOAD" in env


PROBE = r"""
import errno, fcntl, os, sys
import h5py
fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT)
try:
    fcntl.flock(fd, fcntl.LOCK_EX)
    print("flock works")
except OSError as e:
    print("flock fails", errno.errorcode[e.errno])
try:
    h5py.File(sys.argv[2], "r").close()  # HDF5's own file locking (h5py's default), from C
    print("hdf5 locking works")
except OSError as e:
    print("hdf5 locking fails")
"""


@pytest.mark.slow
def test_writers_are_correct_where_every_lock_fails(fresh: Path, tmp_path: Path):
    """On a file system where flock, lockf and fcntl's locks fail (NFS without a lock daemon gives ENOLCK): a probe
    shows they fail there (Python's, and with LD_PRELOAD the C library's, so a plain h5py open with HDF5's default
    locking fails); 4 concurrent writers and `dwl check` still work, and the store is what 4 writers make."""
    env, c_level = no_lock_env(tmp_path)
    data_file = fresh / min(catalog(fresh)["files"])
    probe = subprocess.run([sys.executable, "-c", PROBE, str(tmp_path / "probe"), str(data_file)], capture_output=True,
                           text=True, env=env, timeout=120)
    assert probe.returncode == 0, probe.stderr
    assert "flock fails ENOLCK" in probe.stdout
    assert ("hdf5 locking fails" in probe.stdout) == c_level, probe.stdout
    procs = [start("practice", "--store", fresh, "--runs", 2, "--seed", 3, "--json", "--quiet", "--lock-timeout",
                   LONG_WAIT, env=env) for _ in range(4)]
    outs = finish(procs)
    assert sorted(row["run"] for o in outs for row in json_lines(o)) == list(range(2, 10))
    check = subprocess.run([sys.executable, "-m", "dwl_cli", "check", "--store", str(fresh), "--json"],
                           capture_output=True, text=True, env=env, timeout=300)
    assert check.returncode == 0 and json.loads(check.stdout)["updates_checked"] == 8, check.stdout + check.stderr
    assert practice_ids(fresh) == list(range(2, 10))
    assert_exposes_only_committed(fresh)
    print(f"\n[no locks] 4 writers, 8 commits; locks refused in Python{' and in the C library' if c_level else ''}")


BLOCKED = r"""
import sys
for name in ("fcntl", "ctypes", "msvcrt", "termios"):
    sys.modules[name] = None  # `import fcntl` raises ImportError, as on a system without it
from dwl_cli import store
path = sys.argv[1]
s = store.read_summary(path)
with store.snapshot(path) as snap:
    snap.all_points(), snap.point_origins(), snap.run(len(s.runs)), snap.records("feedback")
store.transaction(path, lambda tx: tx.put_record("note", {"by": "a process without fcntl"}))
integrity = store.verify(path)
assert integrity.problems == () and integrity.garbage == (), integrity
print(len(s.runs), store.read_summary(path).version)
"""


@pytest.mark.slow
def test_the_store_is_read_and_written_without_fcntl_or_ctypes(fresh: Path):
    """In a fresh process where fcntl, ctypes, msvcrt and termios cannot be imported (numpy and h5py do without
    them), a store is read, written and verified.  (With them importable, numpy itself imports ctypes and h5py
    imports subprocess, which imports fcntl, so their presence in sys.modules says nothing about dwl.)"""
    r = subprocess.run([sys.executable, "-c", BLOCKED, str(fresh)], capture_output=True, text=True, env=child_env(),
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["1", "2"]



def test_production_reads_no_test_hook_and_sets_no_stage_observer():
    from dwl_cli.store import writer

    package = Path(store.__file__).resolve().parents[1]
    sources = {p: p.read_text() for p in package.rglob("*.py")}
    for word in ("DWL_TEST", "DWL_COMMIT", "DWL_LOCK"):
        assert not [p for p, text in sources.items() if word in text], word
    assert writer.on_stage is None  # only tests/launch_dwl.py sets it, in its own process
    assert store.TRANSACTION_STAGES == ("changed", "written", "placed", "committed")


# ---------------------------------------------------------------- worker processes of a killed parent
@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs /proc to see the worker processes")
@pytest.mark.parametrize("how", [signal.SIGTERM, signal.SIGKILL])
def test_workers_end_when_their_parent_is_killed(fresh: Path, how: signal.Signals):
    """A parent killed while its pool works (SIGTERM or SIGKILL run no cleanup) leaves no worker behind, and the
    store as it was."""
    before = digest(fresh)
    proc = start("evaluate", "--store", fresh, "--runs", 10_000, "--workers", 2, "--quiet")
    deadline = time.monotonic() + 120
    while len(pool_workers(proc.pid)) < 2:
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.05)
    workers = pool_workers(proc.pid)
    proc.send_signal(how)
    proc.communicate(timeout=60)
    deadline = time.monotonic() + 60
    while [w for w in workers if alive(w)] and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [w for w in workers if alive(w)]
    assert digest(fresh) == before

