"""Cooperative cancellation (dwl_cli.cancel): a Ctrl-C sets a flag that the loops check between runs and steps.

In process and deterministic: the tests send SIGINT to their own process at a chosen moment (the k-th
step of the simulator, a weakref callback, after a committed run), which Python delivers to the
handler before the next bytecode.  The subprocess tests of a real Ctrl-C are in test_hardening.py.
"""

from __future__ import annotations

import gc
import os
import signal
import weakref
from pathlib import Path

import pytest
from helpers import dwl

from dwl_cli import cancel, store
from dwl_cli.app.practice import practice
from dwl_cli.core import sim

INTERRUPTED = "dwl: interrupted; finished work was kept.\n"


def ctrl_c() -> None:
    os.kill(os.getpid(), signal.SIGINT)


@pytest.fixture(autouse=True)
def pythons_own_sigint():
    """Each test starts with Python's own Ctrl-C handler, even under a runner that ignores SIGINT."""
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)


def test_a_first_ctrl_c_only_sets_the_flag_and_check_raises():
    with pytest.raises(cancel.Cancelled):
        with cancel.cooperative():
            ctrl_c()
            assert cancel.requested()
            cancel.check()
    assert not cancel.requested() and signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_second_ctrl_c_raises_at_once():
    with pytest.raises(KeyboardInterrupt) as ei:
        with cancel.cooperative():
            ctrl_c()
            ctrl_c()
            pytest.fail("not reached: the second Ctrl-C raises where it lands")
    assert type(ei.value) is KeyboardInterrupt


def test_a_block_that_ends_after_an_unchecked_ctrl_c_reports_it():
    done = []
    with pytest.raises(cancel.Cancelled):
        with cancel.cooperative():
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
            with cancel.cooperative():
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
    """Send a Ctrl-C at the simulator's k-th step from now (the step function is wrapped, not changed)."""
    def arm(k: int) -> None:
        count = [0]
        real = sim.step

        def step(*a, **kw):
            count[0] += 1
            if count[0] == k:
                ctrl_c()
            return real(*a, **kw)

        monkeypatch.setattr(sim, "step", step)

    return arm


@pytest.mark.parametrize("args", [
    ["practice", "--runs", "3"],
    ["demonstrate", "--runs", "2"],
    ["evaluate", "--runs", "3"],
    ["relearn-weights", "--runs", "2", "--repeats", "2", "--save"],
], ids=lambda a: a[0])
def test_a_ctrl_c_inside_a_run_stops_the_command_and_writes_nothing(practiced: Path, tmp_path: Path, interrupt_at_step,
                                                                       args: list[str]):
    path = tmp_path / "dwl.h5"
    path.write_bytes(practiced.read_bytes())
    before = path.read_bytes()
    interrupt_at_step(40)
    r = dwl(*args, "--store", path, "-q")
    assert (r.exit_code, r.stdout, r.stderr) == (130, "", INTERRUPTED)
    assert path.read_bytes() == before and store.temp_files(path) == []


def test_reproduce_stops_inside_its_first_phase(tmp_path: Path, interrupt_at_step):
    interrupt_at_step(100)
    r = dwl("reproduce", "--out", tmp_path / "out", "--practice-runs", "2", "--eval-runs", "2",
            "--relearn-runs", "2", "--relearn-repeats", "1", "-q")
    assert (r.exit_code, r.stderr) == (130, INTERRUPTED)
    assert not (tmp_path / "out" / "summary.json").exists() and not (tmp_path / "out" / "report.md").exists()


def test_practice_stops_between_runs_keeping_the_finished_ones(practiced: Path, tmp_path: Path):
    path = tmp_path / "dwl.h5"
    path.write_bytes(practiced.read_bytes())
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
