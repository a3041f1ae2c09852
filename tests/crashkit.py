"""Helpers of the crash, concurrency and fault tests (imported as ``from crashkit import ...``): dwl in a
subprocess (through ``tests/launch_dwl.py`` when a test must stop or kill it at a stage of a commit), the
catalog read without dwl, plain h5py reads of every catalogued data file, and a store's digest.

Every subprocess runs on the short track :data:`SHORT_TRACK`, so that a practice run takes a tenth of a second.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
from helpers import SHORT_TRACK, dwl

from dwl_cli import store

ROOT = Path(__file__).resolve().parents[1]
LAUNCHER = Path(__file__).resolve().with_name("launch_dwl.py")


def make_short_store(d: Path, name: str = "store") -> Path:
    """A new store in ``d``: `dwl demonstrate --seed 3` on the short track (run 1); the track file is ``d/short.toml``."""
    d.mkdir(parents=True, exist_ok=True)
    (d / "short.toml").write_text(SHORT_TRACK)
    r = dwl("demonstrate", "--store", d / name, "--track", d / "short.toml", "--seed", 3, "-q")
    assert r.exit_code == 0, r.stderr
    return d / name


def child_env(**extra: str) -> dict[str, str]:
    """The environment of a dwl subprocess: this tree's dwl_cli first on the path, no DWL_ settings."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("DWL_")}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, (str(ROOT), os.environ.get("PYTHONPATH"))))
    return {**env, **extra}


def _default_sigint() -> None:
    """In the child: Ctrl-C acts, even when the test runner ignores SIGINT (a CI job in the background)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start(*args, pause: str | None = None, slow: float | None = None, hold: bool = False, trace: Path | None = None,
          env: dict[str, str] | None = None) -> subprocess.Popen:
    """``dwl ARGS...`` in a subprocess (text pipes); with ``pause``, ``hold``, ``slow`` or ``trace``, through the
    launcher's stage observer (see tests/launch_dwl.py)."""
    hooks = [*(["--pause", pause] if pause else []), *(["--hold"] if hold else []),
             *(["--slow", str(slow)] if slow else []), *(["--trace", str(trace)] if trace else [])]
    cmd = [sys.executable, str(LAUNCHER), *hooks, "--"] if hooks else [sys.executable, "-m", "dwl_cli"]
    return subprocess.Popen([*cmd, *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=env or child_env(), text=True, preexec_fn=_default_sigint)


def practice(path: Path, runs: int, **kw) -> subprocess.Popen:
    """`dwl practice --runs RUNS --seed 3 --json` on ``path`` in a subprocess (see :func:`start`)."""
    return start("practice", "--store", path, "--runs", runs, "--seed", 3, "--json", "--quiet", **kw)


def wait_for(p: Path, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    """Wait until file ``p`` exists (the process must still be running)."""
    deadline = time.monotonic() + timeout
    while not p.exists():
        assert proc.poll() is None, ("the process ended before the point awaited", proc.communicate())
        assert time.monotonic() < deadline, f"{p} never appeared"
        time.sleep(0.005)


def practice_ids(path: Path) -> list[int]:
    return [r.run_id for r in store.read_summary(path).runs if r.kind == "practice"]


def check_json(path: Path) -> dict:
    """`dwl check --json` on ``path``: it must pass; its report."""
    r = dwl("check", "--store", path, "--json")
    assert r.exit_code == 0, r.stdout + r.stderr
    report = json.loads(r.stdout)
    assert report["ok"] and report["problems"] == []
    return report


def assert_sound(path: Path) -> dict:
    """`dwl check` passes, having recomputed the weight update of every practice run; its report."""
    report = check_json(path)
    assert report["updates_checked"] == len(practice_ids(path)), report
    return report


# ---------------------------------------------------------------- the store read without dwl
ENTRY, CHECKPOINT = re.compile(r"[0-9]{20}\.json"), re.compile(r"[0-9]{20}\.checkpoint\.json")
"""The names of the log's entries and checkpoints."""


def catalog(path: Path) -> dict:
    """What the log of ``path`` says, read without dwl: ``files`` (every data file any entry names), ``runs`` (the
    run ids, in order) and ``version``.  Each entry is a JSON line and its SHA-256; the entries are read from
    version 1 on, every one of them."""
    names = sorted(n for n in os.listdir(path / "log") if ENTRY.fullmatch(n))
    files: dict[str, dict] = {}
    runs: list[int] = []
    for i, n in enumerate(names, 1):
        assert int(n[:20]) == i, names
        body, sha = (path / "log" / n).read_bytes().rstrip(b"\n").rsplit(b"\n", 1)
        assert hashlib.sha256(body).hexdigest().encode() == sha, n
        e = json.loads(body)
        assert e["version"] == i and not e.get("base")
        files |= e["files"]
        runs += [r["run_id"] for r in e["runs"]]
    return {"files": files, "runs": runs, "version": len(names)}


def h5py_read_all(path: Path, names) -> int:
    """Open each data file ``names`` of ``path`` with plain ``h5py.File(f, "r")`` (HDF5's default file locking) and
    read every dataset (each read checks its fletcher32 checksum); return the datasets read."""
    n = 0

    def visit(_: str, obj) -> None:
        nonlocal n
        if isinstance(obj, h5py.Dataset):
            np.asarray(obj[()])
            n += 1

    for name in names:
        with h5py.File(path / name, "r") as f:
            f.visititems(visit)
    return n


def digest(d: Path) -> dict[str, str]:
    """Every entry under ``d``: a regular file's SHA-256, else what it is (a store's contents, to compare)."""
    out: dict[str, str] = {}
    for p in sorted(d.rglob("*")):
        st = os.lstat(p)
        rel = str(p.relative_to(d))
        if stat.S_ISREG(st.st_mode):
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
        elif not stat.S_ISDIR(st.st_mode):
            out[rel] = "special"
    return out


def garbage_is_exactly_the_unnamed(path: Path, garbage) -> None:
    """``garbage`` (of :func:`dwl_cli.store.verify`) is every file of ``tmp/``, every file of ``data/`` that the
    catalog does not name, and every file of ``log/`` that is no entry: nothing named, nothing more."""
    named = set(catalog(path)["files"])
    expected = {f"tmp/{n}" for n in os.listdir(path / "tmp")}
    expected |= {f"data/{n}" for n in os.listdir(path / "data") if f"data/{n}" not in named}
    expected |= {f"log/{n}" for n in os.listdir(path / "log") if not (ENTRY.fullmatch(n) or CHECKPOINT.fullmatch(n))}
    assert {str(Path(g).relative_to(path)) for g in garbage} == expected


def assert_exposes_only_committed(path: Path) -> tuple[int, int]:
    """What a killed writer left: dwl and plain h5py read the catalogued version whole, `dwl check` calls it sound
    (counting the garbage), and the garbage is exactly the files no entry names.  Returns (the data files opened
    with h5py, the garbage files)."""
    cat = catalog(path)
    s = store.read_summary(path)
    assert [r.run_id for r in s.runs] == cat["runs"] == list(range(1, len(cat["runs"]) + 1)) and s.version == cat["version"]
    integrity = store.verify(path)
    assert integrity.problems == ()
    garbage_is_exactly_the_unnamed(path, integrity.garbage)
    h5py_read_all(path, cat["files"])
    report = assert_sound(path)
    assert report["garbage"] == len(integrity.garbage) and report["runs"] == len(cat["runs"])
    return len(cat["files"]), len(integrity.garbage)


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
