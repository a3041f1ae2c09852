"""Faults of the disk and of paths (issue 15, items 3 and 4): full disks, failed writes, read-only and
immutable files, symlinks, special files and oversized inputs.

Each class of input is parametrized over the commands it reaches and the point where it strikes.  A
refusal is always one ``dwl: error:`` line on stderr (exit 2: bad input, exit 1: failed work), never a
traceback or an internal error; the store's bytes are unchanged; no partial output or temp file is
left.  Faults of the disk are injected in-process (the test cannot fill the real disk): ``os.statvfs``
reports no free space, or ``os.write``, ``os.fsync``, ``os.replace``/``os.rename`` or ``mkstemp``
fails with the errno a full or read-only disk gives, only for files under the test's tmp_path.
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

import pytest
from helpers import dwl, raised, refused

from dwl_cli import store
from dwl_cli.errors import InputError
from dwl_cli.io import files

ROOT = Path(__file__).resolve().parents[1]
PAIRS = ROOT / "teachers" / "example-pairs.csv"
ADVICE = ROOT / "teachers" / "example-advice.json"


# ---------------------------------------------------------------- helpers
def listing(d: Path) -> dict[str, bytes | None]:
    """Every entry under ``d`` (hidden ones too) with its bytes (None for a directory or a special file)."""
    out: dict[str, bytes | None] = {}
    for p in sorted(d.rglob("*")):
        rel = str(p.relative_to(d))
        out[rel] = p.read_bytes() if p.is_file() and not p.is_symlink() else None
    return out


def no_change(d: Path, before: dict[str, bytes | None], allowed: tuple[str, ...] = ()) -> None:
    """``d`` holds what it held (a lock file named in ``allowed`` may have appeared)."""
    after = listing(d)
    for name in allowed:
        after.pop(name, None)
        before = {k: v for k, v in before.items() if k != name}
    assert after == before, sorted(set(after) ^ set(before)) or "bytes differ"


def one_line(r, code: int, *fragments: str) -> str:
    """A refusal: exit ``code``, one error line holding ``fragments``, no internal error."""
    msg = refused(r, *fragments, code=code)
    assert "internal error" not in msg and "Traceback" not in msg
    return msg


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


FAULTS = ("no-space", "write-enospc", "fsync-eio", "rename-fails", "no-temp-file")
"""Where the disk fails: statvfs says full; os.write gets ENOSPC; fsync gets EIO; the rename over the
target fails; the temp file cannot be made (a read-only or full directory)."""


def inject(monkeypatch, fault: str, root: Path) -> None:
    """Make ``fault`` strike every write dwl makes under ``root``."""
    if fault == "no-space":
        real = os.statvfs

        def statvfs(p):
            st = real(p)
            if not _under(p, root):
                return st
            return os.statvfs_result((st.f_bsize, st.f_frsize, st.f_blocks, 0, 0, st.f_files, st.f_ffree,
                                      st.f_favail, st.f_flag, st.f_namemax))

        monkeypatch.setattr(os, "statvfs", statvfs)
    elif fault == "write-enospc":
        real_write = os.write

        def write(fd, data):
            if _under(fd, root) and _regular_fd(fd):
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            return real_write(fd, data)

        monkeypatch.setattr(os, "write", write)
    elif fault == "fsync-eio":
        real_fsync = os.fsync

        def fsync(fd):
            if _under(fd, root) and _regular_fd(fd):
                raise OSError(errno.EIO, os.strerror(errno.EIO))
            return real_fsync(fd)

        monkeypatch.setattr(os, "fsync", fsync)
    elif fault == "rename-fails":
        for name in ("replace", "rename"):
            real_move = getattr(os, name)

            def move(src, dst, *a, _real=real_move, **k):
                if _under(dst, root):
                    raise OSError(errno.EXDEV, os.strerror(errno.EXDEV), str(dst))
                return _real(src, dst, *a, **k)

            monkeypatch.setattr(os, name, move)
    elif fault == "no-temp-file":
        for name in ("mkstemp", "mkdtemp"):
            def refuse(*a, **k):
                raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(k.get("dir")))

            monkeypatch.setattr(tempfile, name, refuse)
    else:  # pragma: no cover
        raise AssertionError(fault)


EXPECTED = {"no-space": "not enough free space", "write-enospc": "No space left on device",
            "fsync-eio": "Input/output error", "rename-fails": "cross-device", "no-temp-file": "Permission denied"}


# ---------------------------------------------------------------- store transactions under disk faults
WRITERS: dict[str, Callable[[Path], list]] = {
    "import": lambda s: ["demonstrate", "--store", s, "--teacher-file", PAIRS, "--source", "P", "-q"],
    "demonstrate-new": lambda s: ["demonstrate", "--store", s.with_name("new.h5"), "--runs", "1", "-q"],
    "practice": lambda s: ["practice", "--store", s, "--runs", "1", "-q"],
    "evaluate": lambda s: ["evaluate", "--store", s, "--runs", "2", "-q"],
    "relearn-weights": lambda s: ["relearn-weights", "--store", s, "--runs", "1", "--repeats", "1", "-q"],
}
TRANSACTION_CASES = ([("import", f) for f in FAULTS if f != "rename-fails"] + [("import", "rename-fails")]
                     + [(c, "write-enospc") for c in WRITERS if c != "import"] + [("demonstrate-new", "no-space")])
COPY_ONLY = ("rename-fails", "no-temp-file")
"""Faults only a commit that copies meets (a commit in place makes no temp file and renames nothing)."""


@pytest.mark.parametrize("command, fault, commit_mode", [
    (c, f, mode) for c, f in TRANSACTION_CASES for mode in ("in-place", "copy")
    if mode == "copy" or (f not in COPY_ONLY and c != "demonstrate-new")])  # a new store is always written whole
def test_a_disk_fault_in_a_transaction_is_one_line_and_leaves_the_store(
        command: str, fault: str, commit_mode: str, practiced: Path, copy_store, monkeypatch, tmp_path: Path):
    monkeypatch.setenv("DWL_COMMIT", commit_mode)
    path = copy_store(practiced)
    before = listing(tmp_path)
    inject(monkeypatch, fault, tmp_path)
    one_line(dwl(*WRITERS[command](path)), 1, EXPECTED[fault])
    no_change(tmp_path, before, allowed=("dwl.h5.lock", "new.h5.lock"))
    assert store.temp_files(path) == []


@pytest.mark.parametrize("fault", ["write", "fsync"])
def test_a_fault_while_patching_the_store_in_place_puts_the_old_version_back(
        fault: str, practiced: Path, copy_store, monkeypatch, tmp_path: Path):
    """The journal is written; then the store file's own write or fsync fails: the old bytes go back,
    the journal is removed, and the error says nothing was changed."""
    monkeypatch.setenv("DWL_COMMIT", "in-place")
    path = copy_store(practiced)
    before = listing(tmp_path)
    ino = path.stat().st_ino
    real = getattr(os, fault)
    failed = []

    def failing(fd, *a):
        if not failed and os.fstat(fd).st_ino == ino:  # the store file's first write (or fsync), after the journal's
            failed.append(fd)
            raise OSError(errno.EIO, os.strerror(errno.EIO))
        return real(fd, *a)

    monkeypatch.setattr(os, fault, failing)
    one_line(dwl(*WRITERS["practice"](path)), 1, "Input/output error", "nothing was changed")
    assert failed
    no_change(tmp_path, before, allowed=("dwl.h5.lock",))
    assert path.stat().st_ino == ino


def test_the_space_check_comes_before_the_work_and_again_before_the_write(
        demonstrated: Path, copy_store, monkeypatch, tmp_path: Path):
    path = copy_store(demonstrated)
    size = path.stat().st_size
    free = iter([size + (8 << 20), 0])  # enough to start, too little at the write
    monkeypatch.setattr(files, "free_bytes", lambda d: next(free))
    msg = one_line(dwl(*WRITERS["import"](path)), 1, "not enough free space", "Nothing was changed")
    assert "0 bytes free" in msg
    assert store.temp_files(path) == [] and path.stat().st_size == size


@pytest.mark.parametrize("commit_mode", ["copy", "in-place"])
def test_the_space_check_wants_a_margin_and_the_store_size_when_it_copies(
        commit_mode: str, demonstrated: Path, copy_store, monkeypatch):
    """Before any work: a commit that copies the store wants its size plus SPACE_MARGIN free, one in place
    (its journal and what it adds: well under the margin here) the margin only."""
    path = copy_store(demonstrated)
    from dwl_cli.store import commit

    monkeypatch.setenv("DWL_COMMIT", commit_mode)
    size = path.stat().st_size
    monkeypatch.setattr(files, "free_bytes", lambda d: commit.SPACE_MARGIN - 1)
    one_line(dwl(*WRITERS["practice"](path)), 1, "not enough free space")
    monkeypatch.setattr(files, "free_bytes", lambda d: path.stat().st_size + commit.SPACE_MARGIN - 1)
    if commit_mode == "copy":
        one_line(dwl(*WRITERS["practice"](path)), 1, "not enough free space")
        assert path.stat().st_size == size
    else:
        assert dwl(*WRITERS["practice"](path)).exit_code == 0
    monkeypatch.setattr(files, "free_bytes", lambda d: path.stat().st_size + commit.SPACE_MARGIN + (1 << 20))
    assert dwl(*WRITERS["import"](path)).exit_code == 0


@pytest.mark.parametrize("commit_mode, failing, made", [("copy", {1}, True), ("in-place", {2}, True),
                                                         ("in-place", {1}, False)])
def test_a_failed_directory_fsync_says_whether_the_change_was_made(
        commit_mode: str, failing: set[int], made: bool, demonstrated: Path, copy_store, monkeypatch, tmp_path: Path):
    """Copying, the directory is fsynced once, after the rename.  In place, twice: after the journal is
    made (a failure there: nothing was changed, the journal is removed) and after it is removed (the
    change was made)."""
    monkeypatch.setenv("DWL_COMMIT", commit_mode)
    path = copy_store(demonstrated)
    real_fsync = os.fsync
    seen = []

    def fsync(fd):
        if stat.S_ISDIR(os.fstat(fd).st_mode) and _under(fd, tmp_path):
            seen.append(fd)
            if len(seen) in failing:
                raise OSError(errno.EIO, os.strerror(errno.EIO))
        return real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    one_line(dwl(*WRITERS["import"](path)), 1, "was written, but may be lost" if made else "nothing was changed")
    assert ("P" in store.read_summary(path).source_names) == made
    assert store.temp_files(path) == [] and not any(p.name.endswith(".journal") for p in tmp_path.iterdir())


# ---------------------------------------------------------------- output files under disk faults
def _shard_out(s: Path, out: Path) -> list:
    return ["evaluate", "--store", s, "--runs", "2", "--shard", "0/2", "--shard-out", out, "-q"]


OUTPUTS: dict[str, tuple[str, Callable[[Path, Path], list]]] = {
    "plot": ("fig.png", lambda s, o: ["plot", "--store", s, "--figure", "weights", "--out", o]),
    "export-robomimic": ("d.hdf5", lambda s, o: ["export", "--store", s, "--format", "robomimic", o]),
    "export-minari": ("ds", lambda s, o: ["export", "--store", s, "--format", "minari", o]),
    "shard-out": ("sh.json", _shard_out),
}


@pytest.mark.parametrize("output, fault", [(o, f) for o in OUTPUTS for f in FAULTS])
def test_a_disk_fault_while_writing_an_output_leaves_no_partial_file(
        output: str, fault: str, practiced: Path, monkeypatch, tmp_path: Path):
    name, args = OUTPUTS[output]
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    inject(monkeypatch, fault, out_dir)
    one_line(dwl(*args(practiced, out_dir / name)), 1, EXPECTED[fault], name)
    assert list(out_dir.iterdir()) == []  # no OUT, no temp file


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
    inject(monkeypatch, "write-enospc", tmp_path)
    one_line(dwl(*args(practiced, out), "--force"), 1, "No space left on device")
    no_change(tmp_path, before)


# ---------------------------------------------------------------- read-only and immutable stores
def _chattr(flag: str, p: Path) -> bool:
    return shutil.which("chattr") is not None and subprocess.run(
        ["chattr", flag, str(p)], check=False, capture_output=True).returncode == 0


@pytest.fixture
def read_only(tmp_path: Path, demonstrated: Path):
    """``read_only(kind)``: a copy of ``demonstrated`` made read-only by ``kind``; undone at teardown."""
    undo: list[Callable[[], None]] = []

    def make(kind: str) -> Path:
        d = tmp_path / "ro"
        d.mkdir()
        path = d / "dwl.h5"
        shutil.copyfile(demonstrated, path)
        target = path if kind in ("file-0444", "file-immutable") else d
        if kind.endswith("immutable"):
            if not _chattr("+i", target):
                pytest.skip("chattr +i is not available here (not root, or a file system without it)")
            undo.append(lambda: _chattr("-i", target))
        else:
            target.chmod(0o444 if target == path else 0o555)
            undo.append(lambda: target.chmod(0o644 if target == path else 0o755))
        return path

    yield make
    for u in reversed(undo):
        u()


READ_ONLY = ("file-0444", "dir-0555", "file-immutable", "dir-immutable")
RO_CASES = [(c, k) for c in ("import", "practice") for k in READ_ONLY] + [
    ("demonstrate-new", k) for k in READ_ONLY if k.startswith("dir")]  # a new store in a read-only directory


@pytest.mark.parametrize("command, kind", RO_CASES)
def test_a_read_only_store_or_directory_is_read_only_not_damaged(command: str, kind: str, read_only, tmp_path: Path):
    path = read_only(kind)
    before = listing(tmp_path)
    msg = one_line(dwl(*WRITERS[command](path)), 1, "read-only")
    assert "damaged" not in msg and "backup" not in msg
    no_change(tmp_path, before)  # no lock file either: refused before the lock


@pytest.mark.parametrize("kind", READ_ONLY)
def test_a_read_only_store_can_still_be_read(kind: str, read_only):
    path = read_only(kind)
    r = dwl("info", "--store", path, "--json")
    assert r.exit_code == 0, r.stderr


# ---------------------------------------------------------------- symlinks
def test_a_symlinked_store_is_written_through_to_its_target(demonstrated: Path, tmp_path: Path):
    real_dir, link_dir = tmp_path / "real", tmp_path / "links"
    real_dir.mkdir()
    link_dir.mkdir()
    real = real_dir / "real.h5"
    shutil.copyfile(demonstrated, real)
    link = link_dir / "link.h5"
    link.symlink_to(os.path.relpath(real, link_dir))
    r = dwl(*WRITERS["import"](link))
    assert r.exit_code == 0, r.stderr
    assert link.is_symlink() and os.readlink(link) == os.path.relpath(real, link_dir)
    assert "P" in store.read_summary(real).source_names
    assert store.read_summary(link).source_names == store.read_summary(real).source_names
    assert sorted(p.name for p in real_dir.iterdir()) == ["real.h5", "real.h5.lock"]  # locked and replaced there
    assert sorted(p.name for p in link_dir.iterdir()) == ["link.h5"]
    assert store.temp_files(link) == []


def test_two_names_of_one_store_share_its_lock(demonstrated: Path, tmp_path: Path):
    real = tmp_path / "real.h5"
    shutil.copyfile(demonstrated, real)
    (tmp_path / "link.h5").symlink_to("real.h5")
    from dwl_cli.store.locking import store_lock

    with store_lock(real, 1.0):
        one_line(dwl(*WRITERS["import"](tmp_path / "link.h5"), "--lock-timeout", "0.2"), 1, "held the store's lock")


@pytest.mark.parametrize("method, suffix", [("flock", ".lock"), ("lockfile", ".lck")])
@pytest.mark.parametrize("target", ["missing", "existing"])
def test_a_planted_lock_symlink_is_refused_never_followed(method: str, suffix: str, target: str,
                                                          demonstrated: Path, copy_store, tmp_path: Path):
    path = copy_store(demonstrated)
    victim = tmp_path / "victim"
    if target == "existing":
        victim.write_bytes(b"keep")
    (tmp_path / f"dwl.h5{suffix}").symlink_to(victim)
    before = listing(tmp_path)
    one_line(dwl(*WRITERS["import"](path), env={"DWL_LOCK": method}), 1, "symbolic link", f"dwl.h5{suffix}")
    no_change(tmp_path, before)
    assert victim.exists() == (target == "existing")


@pytest.mark.parametrize("squatter", ["directory", "fifo", "symlink"])
def test_something_else_on_a_temp_file_name_is_refused_not_deleted(squatter: str, demonstrated: Path,
                                                                   copy_store, tmp_path: Path):
    path = copy_store(demonstrated)
    name = tmp_path / ".dwl.h5.ab12cd_9.tmp"
    {"directory": name.mkdir, "fifo": lambda: os.mkfifo(name), "symlink": lambda: name.symlink_to(path)}[squatter]()
    before = listing(tmp_path)
    one_line(dwl(*WRITERS["import"](path)), 1, "name of a dwl temp file", "Move or remove it")
    no_change(tmp_path, before, allowed=("dwl.h5.lock",))


@pytest.mark.parametrize("method, suffix", [("flock", ".lock"), ("lockfile", ".lck")])
@pytest.mark.parametrize("squatter", ["directory", "fifo"])
def test_something_else_on_the_lock_file_name_is_refused(squatter: str, method: str, suffix: str,
                                                         demonstrated: Path, copy_store, tmp_path: Path):
    path = copy_store(demonstrated)
    lock = tmp_path / f"dwl.h5{suffix}"
    lock.mkdir() if squatter == "directory" else os.mkfifo(lock)
    before = listing(tmp_path)
    one_line(dwl(*WRITERS["import"](path), "--lock-timeout", "5", env={"DWL_LOCK": method}), 1,
             "cannot take the store's lock", "remove it")
    no_change(tmp_path, before)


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
    "practice": lambda s: ["practice", "--store", s, "--runs", "1", "-q"],
    "demonstrate": lambda s: ["demonstrate", "--store", s, "--runs", "1", "-q"],
    "plot": lambda s: ["plot", "--store", s, "--figure", "weights", "--out", Path(tempfile.gettempdir()) / "never.png"],
}


@pytest.mark.parametrize("kind", ["fifo", "dev-null", "dev-zero"])
@pytest.mark.parametrize("use", list(STORE_USES))
def test_a_store_path_that_is_not_a_regular_file_is_refused_at_once(use: str, kind: str, tmp_path: Path):
    p = _special(kind, tmp_path, "fifo.h5")
    siblings = set(os.listdir(p.parent))
    unblock = Unblocker(p) if kind == "fifo" else None
    try:
        msg = one_line(dwl(*STORE_USES[use](p)), 2, str(p), "not a regular file" if use in ("info", "practice", "plot")
                       else "not a dwl store file")
    finally:
        if unblock:
            unblock.stop()
    assert not (unblock and unblock.fired), "dwl blocked on the FIFO"
    assert set(os.listdir(p.parent)) == siblings, "a lock or temp file was made beside it"
    assert "character device" in msg or "FIFO" in msg


INPUTS: dict[str, Callable[[Path, Path], list]] = {
    "track": lambda s, f: ["demonstrate", "--store", s.with_name("new.h5"), "--track", f, "-q"],
    "profile": lambda s, f: ["demonstrate", "--store", s.with_name("new.h5"), "--profile", f, "-q"],
    "robot": lambda s, f: ["demonstrate", "--store", s.with_name("new.h5"), "--robot", f, "-q"],
    "teacher-file": lambda s, f: ["demonstrate", "--store", s, "--teacher-file", f, "--source", "P", "-q"],
    "advice": lambda s, f: ["advise", "--store", s, "--run", "2", "--file", f],
    "shard": lambda s, f: ["merge", f, "--store", s],
}


@pytest.mark.parametrize("kind", ["fifo", "dev-zero", "dev-urandom"])
@pytest.mark.parametrize("what", list(INPUTS))
def test_an_input_that_is_not_a_regular_file_is_refused_without_reading(what: str, kind: str, unadvised: Path,
                                                                         copy_store, tmp_path: Path):
    path = copy_store(unadvised)
    before_store = path.read_bytes()
    p = _special(kind, tmp_path, "input.toml")
    unblock = Unblocker(p) if kind == "fifo" else None
    try:
        one_line(dwl(*INPUTS[what](path, p)), 2, str(p), "not a regular file")
    finally:
        if unblock:
            unblock.stop()
    assert not (unblock and unblock.fired), "dwl blocked on the FIFO"
    assert path.read_bytes() == before_store and not path.with_name("new.h5").exists()


@pytest.mark.parametrize("what, suffix", [("track", ".toml"), ("profile", ".toml"), ("teacher-file", ".csv"),
                                          ("advice", ".json"), ("shard", ".json")])
def test_an_input_past_the_size_cap_is_refused_naming_the_bound(what: str, suffix: str, unadvised: Path,
                                                                copy_store, tmp_path: Path):
    path = copy_store(unadvised)
    big = tmp_path / f"big{suffix}"
    with open(big, "wb") as fh:  # sparse: no disk used, nothing read
        fh.truncate(files.TEXT_LIMIT + 1)
    one_line(dwl(*INPUTS[what](path, big)), 2, str(big), "256.0 MiB")


def test_the_size_cap_is_exact(tmp_path: Path):
    p = tmp_path / "t.toml"
    p.write_bytes(b"x" * 100)
    refused(raised(InputError, files.read_input, p, "a TOML file", 99), "is 100 bytes, more than the 99 bytes")
    assert files.read_input(p, "a TOML file", 100) == b"x" * 100


# ---------------------------------------------------------------- outputs that are the store, or exist
@pytest.mark.parametrize("how", ["itself", "dot-path", "symlink-to-store", "store-via-symlink",
                                 "directory-holding-it"])  # a store is a directory: no hard link to it
def test_export_never_replaces_the_store(how: str, demonstrated: Path, copy_store, tmp_path: Path):
    path = copy_store(demonstrated)
    fmt, out, store_arg = "robomimic", path, path
    if how == "dot-path":
        out = tmp_path / "." / "dwl.h5"
    elif how == "symlink-to-store":
        out = tmp_path / "out.h5"
        out.symlink_to(path)
    elif how == "store-via-symlink":
        store_arg = tmp_path / "link.h5"
        store_arg.symlink_to(path)
    elif how == "directory-holding-it":
        fmt, out = "minari", tmp_path
    before = listing(tmp_path)
    one_line(dwl("export", "--store", store_arg, "--format", fmt, "--force", out), 2, "would replace the store")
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


@pytest.mark.parametrize("how", ["store-named-png", "directory"])
def test_plot_refuses_an_out_that_is_the_store_or_a_directory(how: str, practiced: Path, tmp_path: Path):
    if how == "store-named-png":
        path = tmp_path / "dwl.png"
        shutil.copyfile(practiced, path)
        out, fragment = path, "would replace the store"
    else:
        path, out, fragment = practiced, tmp_path / "d.png", "is a directory"
        out.mkdir()
    before = listing(tmp_path)
    one_line(dwl("plot", "--store", path, "--figure", "weights", "--out", out, "--force"), 2, fragment)
    no_change(tmp_path, before)


def test_a_shard_file_is_given_the_usual_mode(practiced: Path, tmp_path: Path):
    out = tmp_path / "sh.json"
    r = dwl(*_shard_out(practiced, out))
    assert r.exit_code == 0, r.stderr
    assert stat.S_IMODE(out.stat().st_mode) == 0o666 & ~files.current_umask()
