"""Faults of the disk and of paths: full disks, failed writes, read-only stores, symlinks, special files and
oversized inputs, and outputs that would replace the store.

A refusal is always one ``dwl: error:`` line on stderr (exit 2: bad input, exit 1: failed work), never a
traceback or an internal error; the store is unchanged to the byte (no data file, temp file or entry left);
the next command works once the fault is gone.  A full disk is a real one where the test may mount a small
tmpfs (as root); the faults of single calls are injected in-process: ``os.write``, ``os.fsync``, ``os.link``,
``os.replace`` or h5py's file creation fails with the errno a full, failing or limited disk gives, only for
files under the test's tmp_path.
"""

from __future__ import annotations

import errno
import os
import shutil
import stat
import subprocess
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path

import h5py
import pytest
from crashkit import assert_exposes_only_committed, catalog, digest, make_short_store
from helpers import copy_store, dwl, raised, refused

from dwl_cli import store
from dwl_cli.errors import InputError
from dwl_cli.files import fs as files

ROOT = Path(__file__).resolve().parents[1]
PAIRS = ROOT / "teachers" / "example-pairs.csv"


# ---------------------------------------------------------------- helpers
def one_line(r, code: int, *fragments: str) -> str:
    """A refusal: exit ``code``, one error line holding ``fragments``, no internal error."""
    msg = refused(r, *fragments, code=code)
    assert "internal error" not in msg and "Traceback" not in msg
    return msg


def listing(d: Path) -> dict[str, bytes | None]:
    """Every entry under ``d`` (hidden ones too) with its bytes (None for a directory or a special file)."""
    out: dict[str, bytes | None] = {}
    for p in sorted(d.rglob("*")):
        out[str(p.relative_to(d))] = p.read_bytes() if p.is_file() and not p.is_symlink() else None
    return out


def no_change(d: Path, before: dict[str, bytes | None]) -> None:
    after = listing(d)
    assert after == before, sorted(set(after) ^ set(before)) or "bytes differ"


def _under(fd_or_path, root: Path) -> bool:
    try:
        target = os.readlink(f"/proc/self/fd/{fd_or_path}") if isinstance(fd_or_path, int) else os.fspath(fd_or_path)
    except OSError:
        return False
    return os.path.abspath(target).startswith(str(root))


def _regular_fd(fd: int) -> bool:
    try:
        return stat.S_ISREG(os.fstat(fd).st_mode)
    except OSError:
        return False


@pytest.fixture(scope="module")
def demonstrated(tmp_path_factory) -> Path:
    """A demonstration on the short track (run 1). Never modified."""
    return make_short_store(tmp_path_factory.mktemp("faults"))


@pytest.fixture(scope="module")
def practiced(demonstrated: Path, tmp_path_factory) -> Path:
    """``demonstrated`` and `dwl practice --runs 2` (runs 2, 3). Never modified."""
    path = tmp_path_factory.mktemp("practiced") / "store"
    shutil.copytree(demonstrated, path)
    assert dwl("practice", "--store", path, "--runs", 2, "-q").exit_code == 0
    return path


@pytest.fixture(scope="module")
def unadvised(demonstrated: Path, tmp_path_factory) -> Path:
    """``demonstrated`` and `dwl practice --runs 1 --advisor none`: practice run 2 awaits advice. Never modified."""
    path = tmp_path_factory.mktemp("unadvised") / "store"
    shutil.copytree(demonstrated, path)
    assert dwl("practice", "--store", path, "--runs", 1, "--advisor", "none", "-q").exit_code == 0
    return path


@pytest.fixture
def fresh(practiced: Path, tmp_path: Path) -> Path:
    return copy_store(practiced, tmp_path)


WRITERS: dict[str, Callable[[Path], list]] = {
    "import": lambda s: ["demonstrate", "--store", s, "--teacher-file", PAIRS, "--source", "P", "-q"],
    "demonstrate-new": lambda s: ["demonstrate", "--store", s.with_name("new"), "--runs", "1", "-q"],
    "practice": lambda s: ["practice", "--store", s, "--runs", "1", "-q"],
    "evaluate": lambda s: ["evaluate", "--store", s, "--runs", "2", "-q"],
    "relearn-weights": lambda s: ["relearn-weights", "--store", s, "--runs", "1", "--repeats", "1", "-q"],
}


# ---------------------------------------------------------------- a full disk, for real
@pytest.fixture
def small_disk(tmp_path: Path):
    """A directory on a 8 MiB tmpfs of its own (mounting needs root: skipped elsewhere), unmounted at teardown."""
    d = tmp_path / "disk"
    d.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a small tmpfs needs root")
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=8m", "tmpfs", str(d)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here")
    try:
        yield d
    finally:
        if subprocess.run(["umount", str(d)], capture_output=True).returncode:
            subprocess.run(["umount", "-l", str(d)], capture_output=True)


def fill(d: Path) -> Path:
    """Fill the file system of ``d`` to the last byte with one file; return it (remove it to free the space)."""
    filler = d / "filler"
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT)
    try:
        for size in (1 << 20, 1 << 12, 1):
            try:
                while True:
                    os.write(fd, b"\0" * size)
            except OSError as e:
                assert e.errno == errno.ENOSPC
    finally:
        os.close(fd)
    return filler


@pytest.mark.parametrize("command", list(WRITERS))
@pytest.mark.slow
def test_a_full_disk_is_one_line_leaves_the_store_and_the_next_command_works(command: str, practiced: Path,
                                                                            small_disk: Path):
    path = small_disk / "store"
    shutil.copytree(practiced, path)
    before = digest(path)
    filler = fill(small_disk)
    one_line(dwl(*WRITERS[command](path)), 1, "No space left on device", "nothing was committed")
    assert digest(path) == before
    new = path.with_name("new")
    if command == "demonstrate-new":  # its directories may have been made: not a store yet, nor in the way
        assert not store.store_exists(new)
    filler.unlink()
    r = dwl(*WRITERS[command](path))
    assert r.exit_code == 0, r.stderr
    assert_exposes_only_committed(new if command == "demonstrate-new" else path)


# ---------------------------------------------------------------- one call of a commit fails
def _failing(monkeypatch, name: str, err: int, when: Callable[..., bool]) -> None:
    real = getattr(os, name)

    def call(*args, **kw):
        if when(*args):
            raise OSError(err, os.strerror(err))
        return real(*args, **kw)

    monkeypatch.setattr(os, name, call)


def inject(monkeypatch, fault: str, path: Path) -> None:
    """Make ``fault`` strike the commits to the store ``path``."""
    log, data, tmp = path / "log", path / "data", path / "tmp"
    if fault == "entry-write-enospc":  # the log entry's temp file cannot be written: the disk filled up
        _failing(monkeypatch, "write", errno.ENOSPC, lambda fd, *a: _regular_fd(fd) and _under(fd, log))
    elif fault == "entry-fsync-eio":
        _failing(monkeypatch, "fsync", errno.EIO, lambda fd: _regular_fd(fd) and _under(fd, log))
    elif fault == "data-fsync-eio":
        _failing(monkeypatch, "fsync", errno.EIO, lambda fd: _regular_fd(fd) and _under(fd, tmp))
    elif fault == "no-hard-links":  # a file system that makes none (some FUSE and SMB mounts)
        _failing(monkeypatch, "link", errno.EPERM, lambda src, dst, *a: _under(dst, log))
    elif fault == "rename-fails":
        _failing(monkeypatch, "replace", errno.EXDEV, lambda src, dst, *a: _under(dst, data))
    elif fault == "hdf5-enospc":  # HDF5 cannot create the data file (its own writes go through no os call)
        real = h5py.File

        def File(name, mode="r", *a, **k):
            if mode == "w" and _under(name, tmp):
                raise OSError(errno.ENOSPC, "Unable to synchronously create file (No space left on device)")
            return real(name, mode, *a, **k)

        monkeypatch.setattr(h5py, "File", File)
    else:  # pragma: no cover
        raise AssertionError(fault)


FAULTS = {"entry-write-enospc": "No space left on device", "entry-fsync-eio": "Input/output error",
          "data-fsync-eio": "Input/output error", "no-hard-links": "Operation not permitted",
          "rename-fails": "cross-device", "hdf5-enospc": "No space left on device"}


@pytest.mark.parametrize("command", ["import", "practice", "evaluate"])
@pytest.mark.parametrize("fault", list(FAULTS))
@pytest.mark.slow
def test_a_failed_call_in_a_commit_is_one_line_leaves_no_file_and_the_next_command_works(
        fault: str, command: str, fresh: Path, monkeypatch):
    if command == "evaluate" and fault in ("data-fsync-eio", "rename-fails", "hdf5-enospc"):
        pytest.skip("a record's commit writes no data file")
    before = digest(fresh)
    with monkeypatch.context() as m:
        inject(m, fault, fresh)
        one_line(dwl(*WRITERS[command](fresh)), 1, FAULTS[fault], "nothing was committed")
    assert digest(fresh) == before  # no entry, no data file, no temp file
    r = dwl(*WRITERS[command](fresh))
    assert r.exit_code == 0, r.stderr
    assert_exposes_only_committed(fresh)


def test_a_hard_link_made_but_reported_failed_is_a_commit_made(fresh: Path, monkeypatch):
    """On NFS a link whose reply was lost is sent again and fails with EEXIST although it was made; the temp file's
    link count says it was: the commit is kept, with its data file."""
    real = os.link

    def link(src, dst, *a, **k):
        real(src, dst, *a, **k)
        if _under(dst, fresh / "log"):
            raise FileExistsError(errno.EEXIST, os.strerror(errno.EEXIST), str(dst))

    monkeypatch.setattr(os, "link", link)
    r = dwl(*WRITERS["practice"](fresh))
    assert r.exit_code == 0, r.stderr
    monkeypatch.undo()
    assert [x.run_id for x in store.read_summary(fresh).runs] == [1, 2, 3, 4]
    assert store.verify(fresh).garbage == ()
    assert_exposes_only_committed(fresh)


def test_a_checkpoint_that_cannot_be_written_does_not_fail_the_commit_it_follows(fresh: Path, monkeypatch):
    while store.read_summary(fresh).version < 63:
        store.transaction(fresh, lambda tx: tx.put_record("note", {}))
    _failing(monkeypatch, "link", errno.ENOSPC, lambda src, dst, *a: str(dst).endswith(".checkpoint.json"))
    r = dwl(*WRITERS["practice"](fresh))
    assert r.exit_code == 0, r.stderr
    monkeypatch.undo()
    assert store.read_summary(fresh).version == 64 and not (fresh / "log" / f"{64:020d}.checkpoint.json").exists()
    assert store.verify(fresh).garbage == ()
    assert_exposes_only_committed(fresh)


# ---------------------------------------------------------------- read-only stores
def _chattr(flag: str, p: Path) -> bool:
    return shutil.which("chattr") is not None and subprocess.run(
        ["chattr", flag, str(p)], check=False, capture_output=True).returncode == 0


@pytest.fixture
def read_only(tmp_path: Path, practiced: Path):
    """``read_only(kind)``: a copy of ``practiced`` made read-only by ``kind``; ``read_only.undo()`` makes it
    writable again (and teardown does)."""
    writable: list[Callable[[], object]] = []
    unmount: list[Callable[[], object]] = []

    def make(kind: str) -> Path:
        d = tmp_path / "ro"
        d.mkdir()
        if kind == "read-only-mount":
            if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=8m", "tmpfs", str(d)],
                                                   capture_output=True).returncode:
                pytest.skip("mounting a tmpfs needs root")
            unmount.append(lambda: subprocess.run(["umount", "-l", str(d)], capture_output=True))
        path = d / "store"
        shutil.copytree(practiced, path)
        dirs = [d, path, path / "log", path / "data", path / "tmp"]  # the directory holding it too
        if kind == "immutable":
            if not all(_chattr("+i", p) for p in dirs):
                pytest.skip("chattr +i is not available here (not root, or a file system without it)")
            writable.append(lambda: [_chattr("-i", p) for p in dirs])
        elif kind == "read-only-mount":
            assert subprocess.run(["mount", "-o", "remount,ro", str(d)], capture_output=True).returncode == 0
            writable.append(lambda: subprocess.run(["mount", "-o", "remount,rw", str(d)], capture_output=True))
        else:
            if os.geteuid() == 0:
                pytest.skip("the permission bits do not stop root")
            for p in dirs:
                p.chmod(0o555)
            writable.append(lambda: [p.chmod(0o755) for p in dirs])
        return path

    def undo() -> None:
        while writable:
            writable.pop()()

    make.undo = undo  # type: ignore[attr-defined]
    yield make
    undo()
    for u in unmount:
        u()


READ_ONLY = {"immutable": "Operation not permitted", "read-only-mount": "Read-only file system",
             "dir-0555": "Permission denied"}


@pytest.mark.parametrize("command", ["import", "practice"])
@pytest.mark.parametrize("kind", list(READ_ONLY))
@pytest.mark.slow
def test_a_read_only_store_is_one_line_not_damaged_and_still_read(command: str, kind: str, read_only):
    path = read_only(kind)
    before = digest(path)
    msg = one_line(dwl(*WRITERS[command](path)), 1, READ_ONLY[kind], "nothing was committed")
    assert "damaged" not in msg and "backup" not in msg
    assert digest(path) == before
    r = dwl("info", "--store", path, "--json")
    assert r.exit_code == 0, r.stderr
    read_only.undo()
    r = dwl(*WRITERS[command](path))
    assert r.exit_code == 0, r.stderr
    assert_exposes_only_committed(path)


@pytest.mark.parametrize("kind", list(READ_ONLY))
def test_a_new_store_in_a_read_only_directory_is_one_line(kind: str, read_only):
    path = read_only(kind)
    before = listing(path.parent)
    one_line(dwl(*WRITERS["demonstrate-new"](path)), 1, READ_ONLY[kind], "cannot create the store")
    no_change(path.parent, before)


# ---------------------------------------------------------------- symlinks
def test_a_symlinked_store_is_written_through_to_its_target(demonstrated: Path, tmp_path: Path):
    real_dir, link_dir = tmp_path / "real", tmp_path / "links"
    real_dir.mkdir()
    link_dir.mkdir()
    real = real_dir / "store"
    shutil.copytree(demonstrated, real)
    link = link_dir / "link"
    link.symlink_to(os.path.relpath(real, link_dir))
    r = dwl(*WRITERS["import"](link))
    assert r.exit_code == 0, r.stderr
    assert link.is_symlink() and os.readlink(link) == os.path.relpath(real, link_dir)
    assert "P" in store.read_summary(real).source_names
    assert store.read_summary(link).source_names == store.read_summary(real).source_names
    r = dwl("practice", "--store", real, "--runs", 1, "-q")  # the versions of one log, by either name
    assert r.exit_code == 0, r.stderr
    assert store.read_summary(link).version == store.read_summary(real).version == 3
    assert sorted(p.name for p in link_dir.iterdir()) == ["link"] and sorted(p.name for p in real_dir.iterdir()) == ["store"]
    assert_exposes_only_committed(real)


# ---------------------------------------------------------------- special files
class Unblocker:
    """Opens ``fifo`` for writing after ``after`` s, so that a reader that blocked on it sees end of file
    (the test then fails instead of hanging); ``fired`` says whether that was needed."""

    def __init__(self, fifo: Path, after: float = 5.0):
        self.fifo, self.fired, self._stop = fifo, False, threading.Event()
        self._thread = threading.Thread(target=self._run, args=(after,), daemon=True)
        self._thread.start()

    def _run(self, after: float) -> None:
        if self._stop.wait(after):
            return
        while not self._stop.is_set():
            try:
                os.close(os.open(self.fifo, os.O_WRONLY | os.O_NONBLOCK))
                self.fired = True
            except OSError:
                pass
            self._stop.wait(0.05)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


def _special(kind: str, tmp_path: Path, name: str) -> Path:
    if kind == "fifo":
        p = tmp_path / name
        os.mkfifo(p)
        return p
    return Path({"dev-null": "/dev/null", "dev-zero": "/dev/zero", "dev-urandom": "/dev/urandom"}[kind])


STORE_USES = {
    "info": lambda s: ["info", "--store", s],
    "check": lambda s: ["check", "--store", s],
    "practice": lambda s: ["practice", "--store", s, "--runs", "1", "-q"],
    "demonstrate": lambda s: ["demonstrate", "--store", s, "--runs", "1", "-q"],
    "plot": lambda s: ["plot", "--store", s, "--figure", "weights", "--out", Path(tempfile.gettempdir()) / "never.png"],
}


@pytest.mark.parametrize("kind", ["fifo", "dev-null", "dev-zero"])
@pytest.mark.parametrize("use", list(STORE_USES))
def test_a_store_path_that_is_not_a_directory_is_refused_at_once(use: str, kind: str, tmp_path: Path):
    p = _special(kind, tmp_path, "fifo")
    siblings = set(os.listdir(p.parent))
    unblock = Unblocker(p) if kind == "fifo" else None
    try:
        msg = one_line(dwl(*STORE_USES[use](p)), 2, str(p), "not a dwl store")
    finally:
        if unblock:
            unblock.stop()
    assert not (unblock and unblock.fired), "dwl blocked on the FIFO"
    assert set(os.listdir(p.parent)) == siblings, "a file was made beside it"
    assert "character device" in msg or "FIFO" in msg


def test_a_single_file_store_of_an_older_dwl_is_refused_in_one_line(tmp_path: Path):
    old = tmp_path / "dwl.h5"
    with h5py.File(old, "w") as f:
        f.attrs["format"] = "dwl-store"
    before = old.read_bytes()
    for use in STORE_USES.values():
        one_line(dwl(*use(old)), 2, str(old), "single-file store of an older dwl")
    assert old.read_bytes() == before and os.listdir(tmp_path) == ["dwl.h5"]


INPUTS: dict[str, Callable[[Path, Path], list]] = {
    "track": lambda s, f: ["demonstrate", "--store", s.with_name("new"), "--track", f, "-q"],
    "profile": lambda s, f: ["demonstrate", "--store", s.with_name("new"), "--profile", f, "-q"],
    "robot": lambda s, f: ["demonstrate", "--store", s.with_name("new"), "--robot", f, "-q"],
    "teacher-file": lambda s, f: ["demonstrate", "--store", s, "--teacher-file", f, "--source", "P", "-q"],
    "advice": lambda s, f: ["advise", "--store", s, "--run", "2", "--file", f],
    "shard": lambda s, f: ["merge", f, "--store", s],
}


@pytest.mark.parametrize("kind", ["fifo", "dev-zero", "dev-urandom"])
@pytest.mark.parametrize("what", list(INPUTS))
@pytest.mark.slow
def test_an_input_that_is_not_a_regular_file_is_refused_without_reading(what: str, kind: str, unadvised: Path,
                                                                         tmp_path: Path):
    path = tmp_path / "store"
    shutil.copytree(unadvised, path)
    before = digest(path)
    p = _special(kind, tmp_path, "input.toml")
    unblock = Unblocker(p) if kind == "fifo" else None
    try:
        one_line(dwl(*INPUTS[what](path, p)), 2, str(p), "not a regular file")
    finally:
        if unblock:
            unblock.stop()
    assert not (unblock and unblock.fired), "dwl blocked on the FIFO"
    assert digest(path) == before and not path.with_name("new").exists()


@pytest.mark.parametrize("what, suffix", [("track", ".toml"), ("profile", ".toml"), ("teacher-file", ".csv"),
                                          ("advice", ".json"), ("shard", ".json")])
def test_an_input_past_the_size_cap_is_refused_naming_the_bound(what: str, suffix: str, unadvised: Path,
                                                                tmp_path: Path):
    path = tmp_path / "store"
    shutil.copytree(unadvised, path)
    big = tmp_path / f"big{suffix}"
    with open(big, "wb") as fh:  # sparse: no disk used, nothing read
        fh.truncate(files.TEXT_LIMIT + 1)
    one_line(dwl(*INPUTS[what](path, big)), 2, str(big), "256.0 MiB")


def test_the_size_cap_is_exact(tmp_path: Path):
    p = tmp_path / "t.toml"
    p.write_bytes(b"x" * 100)
    refused(raised(InputError, files.read_input, p, "a TOML file", 99), "is 100 bytes, more than the 99 bytes")
    assert files.read_input(p, "a TOML file", 100) == b"x" * 100


# ---------------------------------------------------------------- outputs that are the store, or in it
@pytest.mark.parametrize("how", ["itself", "dot-path", "symlink-to-store", "store-via-symlink", "a-data-file",
                                 "in-tmp", "directory-holding-it", "minari-in-the-store"])
def test_export_never_replaces_the_store_or_a_file_of_it(how: str, demonstrated: Path, tmp_path: Path):
    path = tmp_path / "store"
    shutil.copytree(demonstrated, path)
    fmt, out, store_arg = "robomimic", path, path
    if how == "dot-path":
        out = tmp_path / "." / "store"
    elif how == "symlink-to-store":
        out = tmp_path / "out.h5"
        out.symlink_to(path)
    elif how == "store-via-symlink":
        store_arg = tmp_path / "link"
        store_arg.symlink_to(path)
    elif how == "a-data-file":
        out = path / min(catalog(path)["files"])
    elif how == "in-tmp":
        out = path / "tmp" / "export.hdf5"
    elif how == "directory-holding-it":
        fmt, out = "minari", tmp_path
    elif how == "minari-in-the-store":
        fmt, out = "minari", path / "data"
    before = listing(tmp_path)
    one_line(dwl("export", "--store", store_arg, "--format", fmt, "--force", out), 2, "would replace the store")
    no_change(tmp_path, before)


# ---------------------------------------------------------------- output files under disk faults
OUT_FAULTS = ("write-enospc", "fsync-eio", "rename-fails", "no-temp-file")
"""Where the disk fails for an output: os.write gets ENOSPC; fsync gets EIO; the rename over
the target fails; the temp file cannot be made (a read-only or full directory)."""
OUT_EXPECTED = {"write-enospc": "No space left on device",
                "fsync-eio": "Input/output error", "rename-fails": "cross-device", "no-temp-file": "Permission denied"}


def inject_output(monkeypatch, fault: str, root: Path) -> None:
    """Make ``fault`` strike every write of an output under ``root``."""
    if fault == "write-enospc":
        _failing(monkeypatch, "write", errno.ENOSPC, lambda fd, *a: _under(fd, root) and _regular_fd(fd))
    elif fault == "fsync-eio":
        _failing(monkeypatch, "fsync", errno.EIO, lambda fd: _under(fd, root) and _regular_fd(fd))
    elif fault == "rename-fails":
        for name in ("replace", "rename"):
            _failing(monkeypatch, name, errno.EXDEV, lambda src, dst, *a: _under(dst, root))
    elif fault == "no-temp-file":
        _failing(monkeypatch, "open", errno.EACCES, lambda path, flags, *a: bool(flags & os.O_CREAT) and _under(path, root))
        for name in ("mkstemp", "mkdtemp"):
            def refuse(*a, **k):
                raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(k.get("dir")))

            monkeypatch.setattr(tempfile, name, refuse)
    else:  # pragma: no cover
        raise AssertionError(fault)


def _shard_out(s: Path, out: Path) -> list:
    return ["evaluate", "--store", s, "--runs", "2", "--shard", "0/2", "--shard-out", out, "-q"]


OUTPUTS: dict[str, tuple[str, Callable[[Path, Path], list]]] = {
    "plot": ("fig.png", lambda s, o: ["plot", "--store", s, "--figure", "weights", "--out", o]),
    "export-robomimic": ("d.hdf5", lambda s, o: ["export", "--store", s, "--format", "robomimic", o]),
    "export-minari": ("ds", lambda s, o: ["export", "--store", s, "--format", "minari", o]),
    "shard-out": ("sh.json", _shard_out),
}


@pytest.mark.parametrize("output, fault", [(o, f) for o in OUTPUTS for f in OUT_FAULTS])
@pytest.mark.slow
def test_a_disk_fault_while_writing_an_output_leaves_no_partial_file(
        output: str, fault: str, practiced: Path, monkeypatch, tmp_path: Path):
    name, args = OUTPUTS[output]
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    before = digest(practiced)
    inject_output(monkeypatch, fault, out_dir)
    one_line(dwl(*args(practiced, out_dir / name)), 1, OUT_EXPECTED[fault], name)
    assert list(out_dir.iterdir()) == []  # no OUT, no temp file
    assert digest(practiced) == before


@pytest.mark.parametrize("output", ["plot", "export-robomimic", "export-minari"])
def test_a_disk_fault_while_replacing_an_output_keeps_the_old_one(
        output: str, practiced: Path, monkeypatch, tmp_path: Path):
    name, args = OUTPUTS[output]
    out = tmp_path / name
    if output == "export-minari":
        (out / "data").mkdir(parents=True)
        (out / "data" / "old").write_bytes(b"old")
    else:
        out.write_bytes(b"old")
    before = listing(tmp_path)
    inject_output(monkeypatch, "write-enospc", tmp_path)
    one_line(dwl(*args(practiced, out), "--force"), 1, "No space left on device")
    no_change(tmp_path, before)


@pytest.mark.parametrize("output", ["plot", "export-robomimic"])
def test_force_replaces_a_symlinked_output_never_its_target(output: str, practiced: Path, tmp_path: Path):
    name, args = OUTPUTS[output]
    victim = tmp_path / ("victim" + Path(name).suffix)
    victim.write_bytes(b"keep")
    out = tmp_path / name
    out.symlink_to(victim)
    one_line(dwl(*args(practiced, out)), 2, "already exists", "--force")
    assert dwl(*args(practiced, out), "--force").exit_code == 0
    assert not out.is_symlink() and out.stat().st_size > 1000 and victim.read_bytes() == b"keep"


def test_plot_refuses_an_existing_out_without_force(practiced: Path, tmp_path: Path):
    out = tmp_path / "fig.png"
    out.write_bytes(b"keep")
    one_line(dwl("plot", "--store", practiced, "--figure", "weights", "--out", out), 2, "already exists", "--force")
    assert out.read_bytes() == b"keep"
    dangling = tmp_path / "gone.png"
    dangling.symlink_to(tmp_path / "nowhere.png")
    one_line(dwl("plot", "--store", practiced, "--figure", "weights", "--out", dangling), 2, "already exists")
    assert not (tmp_path / "nowhere.png").exists()
    r = dwl("plot", "--store", practiced, "--figure", "weights", "--out", out, "--force")
    assert r.exit_code == 0, r.stderr
    assert out.read_bytes()[:4] == b"\x89PNG" and sorted(p.name for p in tmp_path.iterdir()) == ["fig.png", "gone.png"]


@pytest.mark.parametrize("how", ["store-named-png", "in-the-store", "directory"])
def test_plot_refuses_an_out_that_is_the_store_in_it_or_a_directory(how: str, practiced: Path, tmp_path: Path):
    path = tmp_path / "store"
    shutil.copytree(practiced, path)
    if how == "store-named-png":
        path = path.rename(tmp_path / "dwl.png")
        out, fragment = path, "is a directory"
    elif how == "in-the-store":
        out, fragment = path / "data" / "fig.png", "would replace the store"
    else:
        out, fragment = tmp_path / "d.png", "is a directory"
        out.mkdir()
    before = listing(tmp_path)
    one_line(dwl("plot", "--store", path, "--figure", "weights", "--out", out, "--force"), 2, fragment)
    no_change(tmp_path, before)


def test_a_shard_file_is_given_the_usual_mode(practiced: Path, tmp_path: Path):
    out = tmp_path / "sh.json"
    r = dwl(*_shard_out(practiced, out))
    assert r.exit_code == 0, r.stderr
    assert stat.S_IMODE(out.stat().st_mode) == 0o666 & ~files.current_umask()
