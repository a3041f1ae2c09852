"""Shared helpers of the tests (imported as ``from helpers import ...``): run `dwl`, check a refusal, parse JSON Lines."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any, Callable

import pytest
from typer.testing import CliRunner

from dwl_cli.cli import app
from dwl_cli.errors import DwlError

_runner = CliRunner()
ROOT = Path(__file__).resolve().parents[1]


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
"""A short track (a straight, a 60-degree arc, a straight) on which a practice run takes a tenth of a second."""


def dwl(*args, env: dict | None = None):
    """``dwl ARGS...`` through typer's CliRunner (arguments made strings; ``env`` added to the environment)."""
    return _runner.invoke(app, [str(a) for a in args], env=env)


def copy_store(src: Path, tmp_path: Path) -> Path:
    """A copy of the store ``src`` as ``tmp_path/store`` (for a test that changes it)."""
    path = tmp_path / "store"
    shutil.copytree(src, path)
    return path


def commit_elsewhere(path: Path) -> None:
    """A commit to the store ``path`` by another process: ``python -m dwl_cli demonstrate --seed 1`` of this tree
    (a new run and its T points)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, (str(ROOT), os.environ.get("PYTHONPATH"))))}
    r = subprocess.run([sys.executable, "-m", "dwl_cli", "demonstrate", "--store", str(path), "--seed", "1", "-q"],
                       env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr


def refused(result_or_exc: Any, *fragments: str, code: int = 2) -> str:
    """Check a refusal and return its message.

    ``result_or_exc`` is the result of :func:`dwl` (exit ``code``, one `dwl: error:` line on stderr,
    nothing on stdout, no traceback) or a :class:`~dwl_cli.errors.DwlError` (or pytest's ExceptionInfo
    of one; see :func:`raised`) whose message is one line and whose exit code is ``code``.  Every
    fragment must be in the message.
    """
    if isinstance(result_or_exc, pytest.ExceptionInfo):
        result_or_exc = result_or_exc.value
    if isinstance(result_or_exc, BaseException):
        assert isinstance(result_or_exc, DwlError), repr(result_or_exc)
        msg = str(result_or_exc)
        assert "\n" not in msg, f"an error is one line: {msg!r}"
        assert result_or_exc.exit_code == code, (result_or_exc.exit_code, msg)
    else:
        r = result_or_exc
        assert r.exit_code == code, (r.exit_code, r.stdout, r.stderr, r.exception)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("dwl: error: "), r.stderr
        assert "Traceback" not in r.stderr and r.stdout == ""
        msg = lines[0]
    for f in fragments:
        assert f in msg, (f, msg)
    return msg


def raised(expected: type[DwlError], fn: Callable[..., Any], *args: Any, **kw: Any) -> DwlError:
    """The ``expected`` error ``fn(*args, **kw)`` raises (the test fails if it raises none), for :func:`refused`."""
    with pytest.raises(expected) as ei:
        fn(*args, **kw)
    return ei.value




def store_bytes(path: Path) -> dict[str, bytes | None]:
    """Every file under the store (a directory) ``path`` by relative name, with its bytes (None for a
    directory): equal before and after a command = the command left the store as it was."""
    path = Path(path)
    return {p.relative_to(path).as_posix(): None if p.is_dir() else p.read_bytes() for p in sorted(path.rglob("*"))}


def log_entries(path: Path) -> list[Path]:
    """The log entries of the store ``path`` (not its checkpoints), oldest first."""
    return sorted(p for p in (Path(path) / "log").iterdir() if p.name[:20].isdigit() and p.name[20:] == ".json")


def rewrite_log(path: Path, version: int, edit: Callable[[dict], Any]) -> None:
    """Edit entry ``version`` of the store's log as JSON (``edit(dict)``) and seal it again with its checksum,
    and every entry after it with its new parent, as a hand editor who knows the format would."""
    import hashlib

    from dwl_cli.store.catalog import seal

    parent = None
    for p in log_entries(path)[version - 1:]:
        e = json.loads(p.read_bytes().split(b"\n")[0])
        if parent is None:
            edit(e)
        else:
            e["parent"] = parent
        body = json.dumps(e).encode()
        p.write_bytes(seal(body))
        parent = hashlib.sha256(body).hexdigest()


def json_lines(text: str) -> list[dict]:
    """Every line of ``text`` parsed as JSON."""
    return [json.loads(line) for line in text.splitlines()]


def dist_info(where: Path) -> Path:
    """The distribution's metadata as a wheel built from this tree installs it: the ``.dist-info``
    directory that the build backend's PEP 517 hook (hatchling's ``prepare_metadata_for_build_wheel``)
    writes into ``where``.  Put ``where`` on ``sys.path`` and ``importlib.metadata`` finds it."""
    build = pytest.importorskip("hatchling.build")
    here = os.getcwd()
    os.chdir(ROOT)  # the hook reads pyproject.toml from the working directory
    try:
        return Path(where) / build.prepare_metadata_for_build_wheel(str(where))
    finally:
        os.chdir(here)


PENDULUM_EXPERT = "policy:dwl_cli.envs.experts:pendulum"
PENDULUM = ("--env", "Pendulum-v1", "--teacher", PENDULUM_EXPERT, "--return-bounds=-1500,0", "--success-return=-400")
"""`dwl demonstrate`'s options for a store of Pendulum-v1 taught by the shipped expert."""


def ok_rows(r) -> list[dict]:
    """The JSON lines of a result that exited 0."""
    assert r.exit_code == 0, r.stderr
    return [json.loads(line) for line in r.stdout.splitlines()]


def pendulum_store(path: Path) -> Path:
    """A store of Pendulum-v1 at ``path``: one run of the expert (source E), one graded (N, noise 0.5, lag 2), seed 3."""
    ok_rows(dwl("demonstrate", "--store", path, "-q", *PENDULUM, "--runs", 1, "--seed", 3, "--source", "E", "--json"))
    ok_rows(dwl("demonstrate", "--store", path, "-q", *PENDULUM[:4], "--runs", 1, "--seed", 3, "--source", "N",
                "--profile", "noise=0.5,lag=2", "--json"))
    return path
