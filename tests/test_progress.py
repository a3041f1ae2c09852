"""Progress callbacks (dwl_cli.core.progress) and how the simulator, the experiments and run_chunks report
through them: monotone, ending at the total, and never changing a number."""

from __future__ import annotations

import fcntl
import os
import pty
import re
import select
import shlex
import shutil
import struct
import subprocess
import sys
import termios
import time
from pathlib import Path

import pytest
from helpers import dwl

from dwl_cli.core.progress import scaled, stages


class Recorder:
    """A progress callback that keeps every (done, total) it is given."""

    def __init__(self) -> None:
        self.calls: list[tuple[float, float]] = []

    def __call__(self, done: float, total: float) -> None:
        self.calls.append((float(done), float(total)))

    def check(self, total: float | None = None) -> None:
        """Reported at least once, never backwards, never past the total, and finished at it."""
        assert self.calls
        totals = {t for _, t in self.calls}
        assert len(totals) == 1 and (total is None or totals == {float(total)}), totals
        done = [d for d, _ in self.calls]
        assert all(a <= b + 1e-12 for a, b in zip(done, done[1:])), done
        assert 0 <= done[0] and done[-1] == pytest.approx(self.calls[-1][1])


def test_stages_map_each_part_into_its_share_of_the_whole():
    rec = Recorder()
    first, second = stages(rec, [1, 3])
    first(1, 2)
    first(2, 2)
    second(0, 10)
    second(5, 10)
    second(10, 10)
    assert rec.calls == [(0.5, 4), (1, 4), (1, 4), (2.5, 4), (4, 4)]
    assert stages(None, [1, 2]) == [None, None]


def test_scaled_clips_and_treats_an_empty_part_as_done():
    rec = Recorder()
    part = scaled(rec, 2, 3, 10)
    part(7, 5)  # past its own total: the part is done, no more
    part(0, 0)
    assert rec.calls == [(5, 10), (5, 10)]
    assert scaled(None, 0, 1, 1) is None


# ---------------------------------------------------------------- the commands' library calls
def _counted(chunk: list, progress=None) -> int:
    """A chunk's sum, reporting each item as done (a top-level function: it runs in worker processes too)."""
    for k in range(len(chunk)):
        if progress is not None:
            progress(k + 1, len(chunk))
    return sum(chunk)


@pytest.mark.slow
def test_run_chunks_reports_the_chunk_here_as_it_goes_and_the_others_when_done():
    from dwl_cli.app import parallel

    here = Recorder()
    assert parallel.run_chunks(_counted, range(4), progress=here) == [6]
    assert here.calls == [(1, 4), (2, 4), (3, 4), (4, 4)]
    pooled = Recorder()
    assert parallel.run_chunks(_counted, range(6), workers=2, weights=[1, 1, 1, 1, 1, 5], progress=pooled) == [10, 5]
    pooled.check(10)  # in units of the weights: the first chunk weighs 5, the second 5
    assert {d for d, _ in pooled.calls} <= {0, 5, 10}


def test_evaluate_and_relearn_report_progress_and_give_the_same_numbers(practiced, copy_store):
    from dwl_cli.app.evaluate import evaluate
    from dwl_cli.app.relearn import relearn_weights

    path = copy_store(practiced)
    rec = Recorder()
    watched = evaluate(path, conditions="paper", runs=3, record=False, progress=rec)
    rec.check()
    assert len(rec.calls) > 2  # the lockstep batch reports as it steps, not only at its end
    assert watched == evaluate(path, conditions="paper", runs=3, record=False)
    rec = Recorder()
    a = relearn_weights(path, runs=3, repeats=2, progress=rec)
    rec.check()
    assert len(rec.calls) >= 3
    b = relearn_weights(copy_store(practiced, "again.h5"), runs=3, repeats=2)
    assert {k: v for k, v in a.items() if k != "record"} == {k: v for k, v in b.items() if k != "record"}


# ---------------------------------------------------------------- the terminal (dwl_cli.cli.progress)
ROOT = Path(__file__).resolve().parents[1]


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": str(ROOT), "TERM": "xterm-256color", "COLUMNS": "100"}


def _on_a_pty(args: list[str]) -> tuple[str, str, int]:
    """``python -m dwl_cli ARGS`` with stderr on a pseudo-terminal (100 columns) and stdout on a pipe:
    (stdout, what the terminal received, exit code)."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
    proc = subprocess.Popen([sys.executable, "-m", "dwl_cli", *args], cwd=ROOT, env=_env(), stdout=subprocess.PIPE,
                            stderr=slave, stdin=subprocess.DEVNULL)
    os.close(slave)
    seen = bytearray()
    while True:
        ready, _, _ = select.select([master], [], [], 0.1)
        if ready:
            try:
                chunk = os.read(master, 65536)
            except OSError:  # the child closed the terminal
                break
            if not chunk:
                break
            seen += chunk
        elif proc.poll() is not None:
            break
    out = proc.stdout.read().decode()
    proc.wait(timeout=60)
    os.close(master)
    return out, seen.decode(errors="replace"), proc.returncode


@pytest.mark.slow
def test_the_bar_goes_to_a_terminal_stderr_only_and_stdout_stays_clean(practiced: Path, copy_store):
    """stderr a terminal, stdout a pipe: the bar is drawn on stderr and ends at 100%; stdout holds exactly the
    JSON Lines a run without a terminal prints; -q draws nothing; CliRunner (no terminal) shows no bar."""
    path = copy_store(practiced)
    args = ["evaluate", "--store", str(path), "--conditions", "paper", "--runs", "6", "--no-record", "--json"]
    plain = dwl(*args)
    assert plain.exit_code == 0 and plain.stderr == ""  # not a terminal: no bar
    out, terminal, code = _on_a_pty(args)
    assert code == 0 and out == plain.stdout
    assert "evaluating" in terminal and "100%" in terminal and "\x1b[" in terminal and '"condition"' not in terminal
    out, terminal, code = _on_a_pty([*args, "-q"])
    assert code == 0 and out == plain.stdout and terminal == ""


def _tmux(socket: str, *args: str) -> str:
    return subprocess.run(["tmux", "-L", socket, *args], capture_output=True, text=True, check=True).stdout


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("tmux") is None, reason="tmux is not installed")
@pytest.mark.parametrize("width", [80, 200])
def test_practice_lines_are_never_cut_by_the_bar_in_a_real_terminal(width: int, demonstrated: Path, copy_store):
    """`dwl practice` in tmux, stdout and stderr on the terminal: after the run, the screen (wrapped lines
    joined, and a line broken between its fields joined) is the header, one line per run with the fields
    printed without a terminal, then the finished bar."""
    expected = dwl("practice", "--store", copy_store(demonstrated, "piped.h5"), "--runs", 3).stdout.splitlines()
    path = copy_store(demonstrated)
    socket = f"dwl-test-{os.getpid()}-{width}"
    command = f"cd {shlex.quote(str(ROOT))} && {shlex.quote(sys.executable)} -m dwl_cli practice --store " \
              f"{shlex.quote(str(path))} --runs 3; echo EXIT=$?; sleep 60"
    env = " ".join(f"{k}={shlex.quote(v)}" for k, v in _env().items() if k in ("PYTHONPATH", "TERM"))
    _tmux(socket, "new-session", "-d", "-x", str(width), "-y", "50", f"env {env} sh -c {shlex.quote(command)}")
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            screen = [line.rstrip() for line in _tmux(socket, "capture-pane", "-p", "-J").splitlines() if line.strip()]
            if any(line.startswith("EXIT=") for line in screen):
                break
            time.sleep(0.3)
    finally:
        subprocess.run(["tmux", "-L", socket, "kill-server"], capture_output=True)
    assert screen[-1] == "EXIT=0", screen
    rows: list[list[str]] = []
    for line in screen[:-2]:  # a line too wide for the terminal goes on, indented, on the next ones
        if line.startswith("     ") and rows:
            rows[-1] += line.split()
        else:
            rows.append(line.split())
    assert rows == [line.split() for line in expected], screen
    assert re.fullmatch(r"practising ━+ 3/3 runs \d:\d\d:\d\d", screen[-2]), screen[-2]


@pytest.mark.parametrize("method", ["uniform", "sirius", "noise-em", "dwbc", "leave-one-out"])
def test_weigh_reports_progress_for_every_method_and_gives_the_same_weights(practiced, copy_store, method):
    from dwl_cli.app.weigh import weigh

    rec = Recorder()
    watched = weigh(copy_store(practiced), method=method, runs=2,
                    progress=rec)
    rec.check()
    if method in ("noise-em", "leave-one-out"):
        assert len(rec.calls) > 2  # the kernel sums, the EM's iterations, the evaluation runs report as they go
    unwatched = weigh(copy_store(practiced, "again"), method=method, runs=2)
    assert watched["weights"] == unwatched["weights"] and watched["detail"] == unwatched["detail"]


def test_export_reports_progress_and_writes_the_same_file(practiced, copy_store, tmp_path):
    from dwl_cli.app.export import export

    rec = Recorder()
    path = copy_store(practiced)
    export(path, out=tmp_path / "a.hdf5", format="robomimic", progress=rec)
    rec.check()
    export(path, out=tmp_path / "b.hdf5", format="robomimic")
    assert (tmp_path / "a.hdf5").read_bytes() == (tmp_path / "b.hdf5").read_bytes()


def test_check_reports_progress_and_finds_the_same(practiced):
    from dwl_cli.app.check import check_store

    rec = Recorder()
    assert check_store(practiced, progress=rec) == check_store(practiced)
    rec.check()
    assert len(rec.calls) > 3  # the checksums, then every run


@pytest.mark.slow
@pytest.mark.parametrize("args", [["weigh", "--method", "shapley", "--runs", "2"],
                                  ["export", "OUT", "--format", "minari"], ["check"]], ids=lambda a: a[0])
def test_weigh_and_export_draw_the_bar_on_a_terminal(practiced: Path, copy_store, tmp_path: Path, args: list[str]):
    path = copy_store(practiced)
    args = [str(tmp_path / "out") if a == "OUT" else a for a in args]
    out, terminal, code = _on_a_pty([*args, "--store", str(path)])
    assert code == 0 and out
    assert {"weigh": "weighing", "export": "exporting", "check": "checking"}[args[0]] in terminal and "100%" in terminal
    again = ["--force"] if args[0] == "export" else []  # OUT is there
    out, terminal, code = _on_a_pty([*args, "--store", str(copy_store(practiced, "quiet")), "-q", *again])
    assert code == 0 and terminal == ""
