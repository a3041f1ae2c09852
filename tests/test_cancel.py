"""Cooperative cancellation (dwl_cli.cancel): a Ctrl-C raises at once, except inside a commit, where it sets a flag
that the loops check between runs and steps; every command's Ctrl-C line says what it left on disk.

In process and deterministic, most tests send SIGINT to their own process at a chosen moment (the k-th step of
the simulator, a weakref callback, after a committed run), which Python delivers to the handler before the next
bytecode.  The others send a real Ctrl-C to a dwl subprocess (through ``tests/launch_dwl.py`` to land it inside a
commit): finished runs are kept, the interrupted run is committed whole or not at all.
"""

from __future__ import annotations

import dataclasses
import gc
import os
import signal
import subprocess
import sys
import time
import weakref
from pathlib import Path

import pytest
from crashkit import (
    alive,
    assert_exposes_only_committed,
    child_env,
    digest,
    make_short_store,
    pool_workers,
    practice_ids,
    start,
    wait_for,
)
from crashkit import practice as practice_process
from helpers import copy_store, dwl, json_lines, store_bytes

from dwl_cli import cancel, store
from dwl_cli.app.practice import practice
from dwl_cli.core import sim

NOTHING = "dwl: interrupted; nothing was written.\n"


def kept(n: int) -> str:
    """A practice's Ctrl-C line after ``n`` committed runs."""
    return f"dwl: interrupted; the {n} finished run{'s were' if n != 1 else ' was'} kept.\n"


TOTAL = 30


@pytest.fixture(scope="module")
def practiced(tmp_path_factory) -> Path:
    """A demonstration on the short track (run 1) and `dwl practice --runs 2` (runs 2, 3). Never modified."""
    path = make_short_store(tmp_path_factory.mktemp("cancel"))
    assert dwl("practice", "--store", path, "--runs", 2, "--seed", 0, "-q").exit_code == 0
    return path


@pytest.fixture
def fresh(practiced: Path, tmp_path: Path) -> Path:
    return copy_store(practiced, tmp_path)


def ctrl_c() -> None:
    os.kill(os.getpid(), signal.SIGINT)


@pytest.fixture(autouse=True)
def pythons_own_sigint():
    """Each test starts with Python's own Ctrl-C handler, even under a runner that ignores SIGINT."""
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)


def test_a_first_ctrl_c_raises_at_once_outside_a_commit():
    with pytest.raises(cancel.Cancelled):
        with cancel.cooperative():
            ctrl_c()
            pytest.fail("not reached: the Ctrl-C raises where it lands")
    assert not cancel.requested() and signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_inside_a_commit_a_first_ctrl_c_only_sets_the_flag_and_check_raises():
    with pytest.raises(cancel.Cancelled):
        with cancel.cooperative():
            with cancel.held():
                ctrl_c()
                assert cancel.requested()
            cancel.check()
    assert not cancel.requested() and signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_second_ctrl_c_raises_at_once():
    with pytest.raises(KeyboardInterrupt) as ei:
        with cancel.cooperative(), cancel.held():
            ctrl_c()
            ctrl_c()
            pytest.fail("not reached: the second Ctrl-C raises where it lands")
    assert type(ei.value) is KeyboardInterrupt


def test_a_block_that_ends_after_an_unchecked_ctrl_c_reports_it():
    done = []
    with pytest.raises(cancel.Cancelled):
        with cancel.cooperative():
            with cancel.held():
                ctrl_c()
            done.append(1)
    assert done == [1]


def test_outside_a_cooperative_block_ctrl_c_is_pythons_own():
    with pytest.raises(KeyboardInterrupt) as ei:
        ctrl_c()
        pytest.fail("not reached")
    assert type(ei.value) is KeyboardInterrupt
    cancel.check()  # no flag outside a block


def test_nested_blocks_share_the_outer_handler():
    with pytest.raises(cancel.Cancelled):
        with cancel.cooperative():
            with cancel.cooperative(), cancel.held():
                ctrl_c()
            assert cancel.requested()  # the inner block's end neither raised nor cleared the flag
            cancel.check()


def test_a_ctrl_c_in_a_weakref_callback_is_not_lost():
    """The failure of issue 15: a KeyboardInterrupt raised inside a weakref callback (as h5py's are) is
    printed as "Exception ignored" and the work carries on.  The flag survives the callback."""
    class Obj:
        pass

    with pytest.raises(cancel.Cancelled):
        with cancel.cooperative():
            o = Obj()
            weakref.finalize(o, ctrl_c)
            del o
            gc.collect()
            assert cancel.requested()
            cancel.check()


@pytest.fixture
def interrupt_at_step(monkeypatch: pytest.MonkeyPatch):
    """Send a Ctrl-C when the simulator reaches its k-th step from now: the step function and the compiled
    episode loops (whose last two arguments are their steps t0, t1) are wrapped, not changed."""
    from dwl_cli.core import jit

    def arm(k: int) -> None:
        count = [0]
        real_step = sim.step

        def advance(n: int) -> None:
            if count[0] < k <= count[0] + n:
                ctrl_c()
            count[0] += n

        def step(*a, **kw):
            advance(1)
            return real_step(*a, **kw)

        def looped(real):
            def loop(*a):
                advance(a[-1] - a[-2])
                return real(*a)
            return loop

        monkeypatch.setattr(sim, "step", step)
        for name in ("episode", "teach"):
            monkeypatch.setattr(jit, name, looped(getattr(jit, name)))

    return arm


@pytest.mark.parametrize("args", [
    ["practice", "--runs", "3"],
    ["demonstrate", "--runs", "2"],
    ["evaluate", "--runs", "3"],
    ["relearn-weights", "--runs", "2", "--repeats", "2", "--save"],
], ids=lambda a: a[0])
def test_a_ctrl_c_inside_a_run_stops_the_command_and_writes_nothing(fresh: Path, interrupt_at_step, args: list[str]):
    before = digest(fresh)
    interrupt_at_step(40)
    r = dwl(*args, "--store", fresh, "-q")
    assert (r.exit_code, r.stdout, r.stderr) == (130, "", "dwl: interrupted; no run had finished; nothing was written.\n"
                                                 if args[0] == "practice" else
                                                 "dwl: interrupted; nothing was stored.\n" if args[0] == "demonstrate" else NOTHING)
    assert digest(fresh) == before  # not a byte, not a temp file


@pytest.mark.slow
def test_reproduce_stops_inside_its_first_phase(tmp_path: Path, interrupt_at_step):
    interrupt_at_step(100)
    r = dwl("reproduce", "--out", tmp_path / "out", "--practice-runs", "2", "--evaluate-runs", "2",
            "--relearn-runs", "2", "--relearn-repeats", "1", "-q")
    assert (r.exit_code, r.stderr) == (130, NOTHING)  # inside the first store's first demonstrations
    assert not [p for p in (tmp_path / "out").rglob("*") if p.is_file()]


@pytest.mark.slow
def test_reproduce_stopped_later_says_it_kept_its_stores(tmp_path: Path, interrupt_at_step):
    interrupt_at_step(3000)  # past the demonstrations: the store is committed
    r = dwl("reproduce", "--out", tmp_path / "out", "--practice-runs", "4", "--eval-runs", "2",
            "--relearn-runs", "2", "--relearn-repeats", "1", "-q")
    assert (r.exit_code, r.stderr) == (130, f"dwl: interrupted; what the unfinished experiment wrote to {tmp_path / 'out'} "
                                            "was kept (no report.md); `--force` starts it again.\n")
    assert (tmp_path / "out" / "store").is_dir() and not (tmp_path / "out" / "report.md").exists()


def test_practice_stops_between_runs_keeping_the_finished_ones(fresh: Path):
    path = fresh
    rows = []

    def on_run(row) -> None:
        rows.append(row.run)
        if len(rows) == 2:
            ctrl_c()  # after run 5 is committed: run 6 never starts

    with pytest.raises(cancel.Cancelled):
        practice(path, runs=10, seed=4, on_run=on_run)
    assert rows == [4, 5]
    assert [r.run_id for r in store.read_summary(path).runs if r.kind == "practice"] == [2, 3, 4, 5]
    assert dwl("check", "--store", path).exit_code == 0
    assert store.verify(path).garbage == ()


@pytest.fixture
def ctrl_c_after_commit(monkeypatch: pytest.MonkeyPatch):
    """``arm(k)``: a Ctrl-C lands inside the k-th commit from now, once it is made and counted."""
    def arm(k: int) -> None:
        count = [0]
        real = cancel.committed

        def counted() -> None:
            real()
            count[0] += 1
            if count[0] == k:
                ctrl_c()

        monkeypatch.setattr(cancel, "committed", counted)
    return arm


def test_practice_says_how_many_finished_runs_it_kept(fresh: Path, ctrl_c_after_commit):
    done = practice_ids(fresh)
    ctrl_c_after_commit(2)
    r = dwl("practice", "--store", fresh, "--runs", 5, "-q")
    assert (r.exit_code, r.stderr) == (130, kept(2))
    assert practice_ids(fresh) == [*done, done[-1] + 1, done[-1] + 2]


@pytest.mark.parametrize("args, said", [
    (["weigh", "--method", "uniform"], "the weights record was kept"),
    (["evaluate", "--runs", "2"], "the evaluation record was kept"),
    (["relearn-weights", "--runs", "2", "--repeats", "1"], "the relearn record was kept"),
], ids=lambda a: a[0] if isinstance(a, list) else "")
def test_a_ctrl_c_inside_the_last_commit_says_the_record_was_kept(fresh: Path, ctrl_c_after_commit, args, said):
    before = store_bytes(fresh)
    ctrl_c_after_commit(1)
    r = dwl(*args, "--store", fresh, "-q")
    assert (r.exit_code, r.stdout, r.stderr) == (130, "", f"dwl: interrupted; {said}.\n")
    assert store_bytes(fresh) != before and dwl("check", "--store", fresh).exit_code == 0  # the record, whole


@pytest.mark.parametrize("command", ["weigh", "export"])
def test_a_ctrl_c_before_anything_is_written_says_so_and_the_store_is_unchanged(fresh: Path, tmp_path: Path,
                                                                              monkeypatch: pytest.MonkeyPatch, command):
    if command == "weigh":
        from dwl_cli.experiments.weighing import METHODS

        def interrupted(inp):
            raise KeyboardInterrupt

        monkeypatch.setitem(METHODS, "noise-em", dataclasses.replace(METHODS["noise-em"], fn=interrupted))
        args = ["weigh", "--method", "noise-em"]
    else:
        import dwl_cli.formats as formats

        real = formats.writer

        def writer(fmt):
            class Interrupted:
                OPTIONS, DIRECTORY = real(fmt).OPTIONS, real(fmt).DIRECTORY
                check_options = staticmethod(real(fmt).check_options)

                @staticmethod
                def write(*a, **kw):
                    raise KeyboardInterrupt
            return Interrupted

        monkeypatch.setattr(formats, "writer", writer)
        args = ["export", tmp_path / "out.hdf5", "--format", "robomimic"]
    before = store_bytes(fresh)
    r = dwl(*args, "--store", fresh, "-q")
    assert (r.exit_code, r.stdout, r.stderr) == (130, "", NOTHING)
    assert store_bytes(fresh) == before and not (tmp_path / "out.hdf5").exists()


def test_a_process_that_ignores_ctrl_c_goes_on_ignoring_it():
    """Started by nohup or as a shell's background job, SIGINT is ignored: dwl does not make it act."""
    before = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with cancel.cooperative():
            ctrl_c()
            assert not cancel.requested() and signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        cancel.install()
        ctrl_c()
        assert not cancel.requested() and signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, before)


# ---------------------------------------------------------------- a real Ctrl-C to a dwl process
@pytest.mark.slow
def test_sigint_during_a_practice_exits_130_and_keeps_the_finished_runs(fresh: Path):
    """A Ctrl-C lands in a run (or, rarely, in its commit): the runs printed are stored, the interrupted one is
    stored whole (its commit had begun) or not at all, and nothing else is left."""
    done = len(practice_ids(fresh))
    proc = practice_process(fresh, 2000)  # far more than it can finish before the signal, however loaded the machine
    for _ in range(2):
        assert proc.stdout.readline()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    printed, stored = 2 + len(json_lines(out)), len(practice_ids(fresh)) - done
    assert (proc.returncode, err) == (130, kept(stored))
    assert stored - printed in (0, 1)
    assert practice_ids(fresh) == list(range(2, 2 + done + stored))
    assert store.verify(fresh).garbage == ()
    assert_exposes_only_committed(fresh)


@pytest.mark.slow
def test_sigint_inside_a_commit_lets_it_finish_then_stops(fresh: Path, tmp_path: Path):
    """Cooperative cancellation (dwl_cli.cancel): a run whose commit has begun is committed, and no later run starts."""
    done = len(practice_ids(fresh))
    marker = tmp_path / "paused"
    proc = practice_process(fresh, TOTAL, pause=f"written:3:{marker}")
    wait_for(marker, proc)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert (proc.returncode, err) == (130, kept(3))
    assert len(json_lines(out)) == 3 and practice_ids(fresh) == list(range(2, 2 + done + 3))
    assert store.verify(fresh).garbage == ()
    assert_exposes_only_committed(fresh)


@pytest.mark.slow
def test_a_second_sigint_inside_a_stuck_commit_leaves_the_store_before_it(fresh: Path, tmp_path: Path):
    done = len(practice_ids(fresh))
    marker = tmp_path / "paused"
    proc = practice_process(fresh, TOTAL, pause=f"written:3:{marker}", hold=True)
    wait_for(marker, proc)
    proc.send_signal(signal.SIGINT)
    wait_for(tmp_path / "paused.interrupted", proc)  # the first was seen: the commit goes on being stuck
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert (proc.returncode, err) == (130, kept(2))
    assert len(json_lines(out)) == 2 and practice_ids(fresh) == list(range(2, 2 + done + 2))
    assert store.verify(fresh).garbage == ()  # the interrupted commit removed its data file
    assert_exposes_only_committed(fresh)


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs /proc to see the worker processes")
def test_sigint_while_workers_run_stops_them_and_writes_nothing(fresh: Path):
    """The parent, waiting for its workers, passes the Ctrl-C on: they stop between two steps, all exit."""
    before = digest(fresh)
    proc = start("evaluate", "--store", fresh, "--runs", 10_000, "--workers", 2, "--quiet")  # far more than it finishes
    deadline = time.monotonic() + 120
    while len(pool_workers(proc.pid)) < 2:  # the pool's two workers are up
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.05)
    time.sleep(1.0)  # the workers are stepping runs
    workers = pool_workers(proc.pid)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert (proc.returncode, out, err) == (130, "", NOTHING)
    assert len(workers) == 2 and not [w for w in workers if alive(w)]
    assert digest(fresh) == before


def test_ctrl_c_while_dwl_starts_up_is_one_line_and_exit_130():
    """A Ctrl-C that lands while the command line is still being imported: no traceback.  Deterministic: the
    import of dwl_cli.cli is made to raise KeyboardInterrupt, as a signal landing there would."""
    code = ("import sys, importlib.abc\n"
            "class Interrupt(importlib.abc.MetaPathFinder):\n"
            "    def find_spec(self, name, path, target=None):\n"
            "        if name == 'dwl_cli.cli':\n"
            "            raise KeyboardInterrupt\n"
            "sys.meta_path.insert(0, Interrupt())\n"
            "from dwl_cli.entry import main\n"
            "main()\n")
    r = subprocess.run([sys.executable, "-c", code, "info"], capture_output=True, text=True, timeout=120, env=child_env())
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
