"""Committing in place with a rollback journal (dwl_cli/store/journal.py): the journal's bytes, putting
a killed commit back, readers under a shared lock, and where a commit copies instead."""

from __future__ import annotations

import errno
import fcntl
import hashlib
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import dwl, raised, refused
from hypothesis import given, settings
from hypothesis import strategies as st

from dwl_cli import store
from dwl_cli.errors import StoreError
from dwl_cli.store import journal
from dwl_cli.store.journal import Journal, decode, encode, journal_path
from dwl_cli.store.overlay import PAGE, Overlay

ROOT = Path(__file__).resolve().parents[1]
PAIRS = ROOT / "teachers" / "example-pairs.csv"


def add_pairs(path: Path, source: str = "P") -> None:
    r = dwl("demonstrate", "--store", path, "--teacher-file", PAIRS, "--source", source, "-q")
    assert r.exit_code == 0, r.stderr


# ---------------------------------------------------------------- the journal's bytes
pages_st = st.lists(st.tuples(st.integers(0, 2**40), st.binary(max_size=64)), max_size=6)


@given(old_size=st.integers(0, 2**40), pages=pages_st)
@settings(max_examples=60, deadline=None)
def test_a_journal_decodes_to_what_was_encoded_and_a_cut_or_damaged_one_to_none(old_size: int, pages) -> None:
    j = Journal(old_size, tuple(pages))
    data = encode(j)
    assert decode(data) == j
    for cut in {0, 1, len(data) // 2, len(data) - 1}:
        assert decode(data[:cut]) is None  # a writer killed while writing it: the store was not touched
    if len(data) > 72:
        damaged = bytearray(data)
        damaged[-1] ^= 1
        assert decode(bytes(damaged)) is None
    body = data[72:]  # a whole body whose header counts more entries than it holds: refused, not an error
    assert decode(journal._HEAD.pack(journal.MAGIC, old_size, len(pages) + 1, len(body),
                                     hashlib.blake2b(body, digest_size=32).digest()) + body) is None


# ---------------------------------------------------------------- a commit in place, and putting one back
edits_st = st.lists(st.one_of(
    st.tuples(st.just("write"), st.integers(0, 5 * PAGE), st.binary(min_size=1, max_size=2 * PAGE)),
    st.tuples(st.just("truncate"), st.integers(0, 5 * PAGE), st.just(b""))), min_size=1, max_size=8)


@given(original=st.binary(min_size=0, max_size=4 * PAGE), edits=edits_st)
@settings(max_examples=40, deadline=None)
def test_in_place_the_file_becomes_the_new_version_and_a_killed_commit_is_put_back(
        tmp_path_factory, original: bytes, edits) -> None:
    d = tmp_path_factory.mktemp("j")
    real = d / "s.h5"
    real.write_bytes(original)
    base = os.open(real, os.O_RDONLY)
    try:
        over = Overlay(base, len(original))
        for op, at, data in edits:
            over.seek(at)
            over.write(data) if op == "write" else over.truncate(at)
        over.seek(0)
        new = over.read(over.size) if over.size else b""
        crash: dict[str, bytes] = {}

        def killed(stage: str) -> None:  # what the disk holds when the writer dies at this stage
            if stage == "journaled":  # whoever may read the store may read its journal
                assert os.stat(journal_path(real)).st_mode & 0o777 == os.stat(real).st_mode & 0o666
            if stage in ("journaled", "synced"):
                crash[stage] = real.read_bytes()
                crash[stage + " journal"] = journal_path(real).read_bytes()

        assert journal.commit(real, base, over, real, killed)
        assert real.read_bytes() == new and not journal_path(real).exists()
        assert crash["journaled"] == original  # the store is touched only once its journal is on the disk
        for stage in ("journaled", "synced"):  # a writer killed there: the next opener puts the old bytes back
            real.write_bytes(crash[stage])
            journal_path(real).write_bytes(crash[stage + " journal"])
            assert journal.recover(real, real)
            assert real.read_bytes() == original and not journal_path(real).exists()
    finally:
        os.close(base)


def test_a_commit_in_place_keeps_the_store_file_and_gives_what_copying_gives(practiced: Path, copy_store,
                                                                             monkeypatch) -> None:
    in_place, copied = copy_store(practiced), copy_store(practiced, name="copied.h5")
    ino = in_place.stat().st_ino
    monkeypatch.setenv("DWL_COMMIT", "in-place")
    add_pairs(in_place)
    monkeypatch.setenv("DWL_COMMIT", "copy")
    add_pairs(copied)
    assert in_place.stat().st_ino == ino and copied.stat().st_ino != ino  # patched, not replaced
    assert store.temp_files(in_place) == [] and not journal_path(in_place).exists()
    a, b = store.read_summary(in_place), store.read_summary(copied)
    assert a.source_names == b.source_names and a.runs == b.runs
    for (n1, (o1, a1)), (n2, (o2, a2)) in zip(store.read_all_points(in_place).items(),
                                              store.read_all_points(copied).items()):
        assert n1 == n2
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(a1, a2)
    assert dwl("check", "--store", in_place).exit_code == 0


# ---------------------------------------------------------------- readers
@pytest.mark.parametrize("reader", ["dwl", "h5py"])
def test_a_store_open_for_reading_makes_the_commit_copy_and_the_reader_keeps_its_version(
        reader: str, practiced: Path, copy_store, monkeypatch) -> None:
    """A reader holds a shared flock while it has the store open: dwl's own readers, and HDF5's file
    locking (h5py's default).  The commit then copies, and the reader reads on, undisturbed."""
    monkeypatch.setenv("DWL_COMMIT", "in-place")
    path = copy_store(practiced)
    ino = path.stat().st_ino
    if reader == "dwl":
        with store.stored_points(path) as points:
            before = {k: np.asarray(o) for k, (o, _) in points.items()}
            add_pairs(path)
            assert {k: np.asarray(o) for k, (o, _) in points.items()}.keys() == before.keys()  # still its version
            assert "P" not in points
    else:  # another process (HDF5 refuses to open one file twice in a process with other locking flags)
        code = "import h5py, sys; f = h5py.File(sys.argv[1], 'r'); print(len(f['sources']), flush=True); sys.stdin.read()"
        proc = subprocess.Popen([sys.executable, "-c", code, str(path)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                text=True)
        try:
            assert proc.stdout.readline().strip() == str(len(store.read_summary(path).sources))
            add_pairs(path)
        finally:
            proc.communicate("", timeout=30)
        assert proc.returncode == 0
    assert path.stat().st_ino != ino  # copied and renamed over
    assert "P" in store.read_summary(path).source_names
    ino = path.stat().st_ino
    add_pairs(path, "Q")  # no reader now: in place again
    assert path.stat().st_ino == ino


def test_a_reader_waits_while_a_commit_patches_the_store(practiced: Path, copy_store) -> None:
    path = copy_store(practiced)
    fd = os.open(path, os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX)  # a writer between its journal and its removal
    got: list[float] = []
    t = threading.Thread(target=lambda: (store.read_summary(path), got.append(time.monotonic())))
    t.start()
    time.sleep(0.3)
    assert not got  # still waiting
    released = time.monotonic()
    os.close(fd)
    t.join(30)
    assert got and got[0] >= released


def test_a_reader_puts_back_a_killed_commit_before_it_reads(practiced: Path, copy_store) -> None:
    path = copy_store(practiced)
    original = path.read_bytes()
    size = len(original)
    journal_path(path).write_bytes(encode(Journal(size, ((0, original[:8192]), (size - 100, original[-100:])))))
    with open(path, "r+b") as fh:  # the pages half-written by the killed commit
        fh.write(b"\xff" * 8192)
        fh.seek(size - 100)
        fh.write(b"\0" * 5000)
    s = store.read_summary(path)
    assert path.read_bytes() == original and not journal_path(path).exists()
    assert [r.run_id for r in s.runs] == [r.run_id for r in store.read_summary(practiced).runs]


def test_a_journal_cut_short_leaves_the_store_as_it_is_and_the_next_writer_removes_it(practiced: Path, copy_store) -> None:
    path = copy_store(practiced)
    original = path.read_bytes()
    journal_path(path).write_bytes(encode(Journal(len(original), ((0, b"\0" * 4096),)))[:50])  # killed while writing it
    assert store.read_summary(path).runs and path.read_bytes() == original  # read as it is: it was not touched
    assert journal_path(path).exists()  # a reader removes nothing it need not
    add_pairs(path)
    assert not journal_path(path).exists() and "P" in store.read_summary(path).source_names


def test_a_killed_commit_that_cannot_be_put_back_is_one_clear_line(practiced: Path, copy_store, monkeypatch) -> None:
    """A reader who may not write the store (a read-only store: os.open for writing refused, as it is for
    anyone but root) cannot put a killed commit back: one line saying who can, and nothing changed."""
    path = copy_store(practiced)
    journal_path(path).write_bytes(encode(Journal(path.stat().st_size, ((0, path.read_bytes()[:4096]),))))
    before = path.read_bytes()
    real_open = os.open

    def no_writing(p, flags, *a, **k):
        if os.fspath(p) == str(path) and flags & (os.O_WRONLY | os.O_RDWR):
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(p))
        return real_open(p, flags, *a, **k)

    monkeypatch.setattr(os, "open", no_writing)
    msg = refused(dwl("info", "--store", path), "killed while committing", str(journal_path(path)),
                  "Permission denied", "as a user who may write it", code=2)
    assert "Traceback" not in msg
    assert path.read_bytes() == before and journal_path(path).exists()


def test_an_unreadable_journal_is_one_line_for_readers_and_writers(practiced: Path, copy_store) -> None:
    path = copy_store(practiced)
    before = path.read_bytes()
    journal_path(path).mkdir()  # not a file: cannot be read
    e = raised(StoreError, journal.recover, path, path)
    assert str(journal_path(path)) in str(e)
    refused(dwl("info", "--store", path), str(journal_path(path)), "cannot be read", code=2)
    refused(dwl("demonstrate", "--store", path, "--teacher-file", PAIRS, "--source", "P"), str(journal_path(path)),
            "cannot be read", code=2)
    assert path.read_bytes() == before


# ---------------------------------------------------------------- where a commit copies
@pytest.mark.parametrize("env, fs, copies", [
    ({}, "ext4", False), ({}, "tmpfs", False), ({}, "nfs4", True), ({}, "lustre", True), ({}, None, True),
    ({"DWL_COMMIT": "copy"}, "ext4", True), ({"DWL_LOCK": "lockfile"}, "ext4", True),
    ({"DWL_COMMIT": "in-place"}, "nfs4", False), ({"DWL_COMMIT": "in-place", "DWL_LOCK": "lockfile"}, "ext4", True)])
def test_where_a_commit_copies(env: dict, fs: str | None, copies: bool, practiced: Path, copy_store, monkeypatch) -> None:
    for k in ("DWL_COMMIT", "DWL_LOCK"):
        monkeypatch.delenv(k, raising=False)
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    monkeypatch.setattr(journal, "file_system", lambda d: fs)
    path = copy_store(practiced)
    ino = path.stat().st_ino
    add_pairs(path)
    assert (path.stat().st_ino != ino) == copies


def test_the_file_system_is_read_from_the_mount_table(tmp_path: Path) -> None:
    kind = journal.file_system(tmp_path)
    assert kind is not None and kind == journal.file_system(tmp_path / "not-yet")
    assert journal.file_system(Path("/proc")) == "proc"


def test_a_commit_mode_that_does_not_exist_is_refused(practiced: Path, copy_store, monkeypatch) -> None:
    monkeypatch.setenv("DWL_COMMIT", "fast")
    path = copy_store(practiced)
    before = path.read_bytes()
    refused(dwl("demonstrate", "--store", path, "--teacher-file", PAIRS, "--source", "P"), "DWL_COMMIT",
            "auto, copy, in-place", "'fast'", code=2)
    assert path.read_bytes() == before


def test_removing_a_store_removes_its_journal(practiced: Path, copy_store) -> None:
    path = copy_store(practiced)
    shutil.copyfile(path, path.with_name("keep.h5"))
    journal_path(path).write_bytes(encode(Journal(path.stat().st_size, ())))
    store.remove(path)
    assert not path.exists() and not journal_path(path).exists()
