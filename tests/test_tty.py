"""The two screens as a person uses them: `dwl` in a real terminal, keys typed, the screen read, the store checked.

* The keyboard teacher in a pseudo-terminal of its own (the pty module): a drive typed with the arrow keys
  and kept is, bit for bit, the run its key log gives through `dwl demonstrate --teacher-file`.
* Interactive advice in tmux (skipped where tmux is not installed): two stretches marked on the screen
  (read back with capture-pane, also after the window is resized) give the C and A data of the
  equivalent advice file, and --save writes that file.
* Ctrl-C in either screen: exit 130, the terminal's modes as they were (echo, line mode), the store unchanged.
* Refusals: standard input not a terminal, a terminal too small.

Every drive is short: a robot with a 3 s time limit, at --pace 2 (the documented option), takes 1.5 s of wall time.
"""

from __future__ import annotations

import fcntl
import json
import os
import select
import shlex
import shutil
import signal
import struct
import subprocess
import sys
import termios
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
from helpers import dwl, store_bytes

from dwl_cli import store
from dwl_cli.ui.terminal import LEAVE

ROOT = Path(__file__).resolve().parents[1]
DWL = [sys.executable, "-m", "dwl_cli"]
ROBOT = "time_limit = 3.0\n"  # 90 steps


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("DWL_") and k != "NO_COLOR"}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    return {**env, "TERM": "xterm-256color", "DWL_LOCK": "flock"}


def _controlling_terminal() -> None:
    """In the child: a session of its own with the pty as its controlling terminal, so that Ctrl-C typed
    there is a SIGINT; and Python's default SIGINT even under a runner that ignores it."""
    os.setsid()
    fcntl.ioctl(0, termios.TIOCSCTTY, 0)
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class Pty:
    """``dwl ARGS`` in a new pseudo-terminal of ``cols`` x ``rows``; ``out`` is everything it wrote."""

    def __init__(self, args: list, cwd: Path, cols: int = 80, rows: int = 24) -> None:
        self.master, self.slave = os.openpty()
        fcntl.ioctl(self.slave, termios.TIOCSWINSZ, struct.pack("HHHH", rows, cols, 0, 0))
        self.before = termios.tcgetattr(self.slave)
        self.out = b""
        self.proc = subprocess.Popen([*DWL, *map(str, args)], stdin=self.slave, stdout=self.slave, stderr=self.slave,
                                     cwd=cwd, env=_env(), preexec_fn=_controlling_terminal)

    def pump(self, timeout: float = 0.05) -> None:
        while select.select([self.master], [], [], timeout)[0]:
            try:
                data = os.read(self.master, 65536)
            except OSError:
                return
            if not data:
                return
            self.out += data
            timeout = 0.0

    def wait_for(self, text: str, timeout: float = 90.0) -> None:
        deadline = time.monotonic() + timeout
        while text.encode() not in self.out:
            assert time.monotonic() < deadline and self.proc.poll() is None, (text, self.out[-2000:])
            self.pump(0.1)

    def send(self, data: bytes, pause: float = 0.15) -> None:
        os.write(self.master, data)
        time.sleep(pause)
        self.pump()

    def finish(self, timeout: float = 90.0) -> int:
        deadline = time.monotonic() + timeout
        while self.proc.poll() is None:
            assert time.monotonic() < deadline, self.out[-2000:]
            self.pump(0.1)
        self.pump()
        return self.proc.returncode

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        os.close(self.master)
        os.close(self.slave)

    @property
    def text(self) -> str:
        return self.out.decode("utf-8", "replace")


@pytest.fixture
def pty_run(tmp_path):
    made: list[Pty] = []

    def start(*args, cols: int = 80, rows: int = 24) -> Pty:
        made.append(Pty(list(args), tmp_path, cols, rows))
        return made[-1]

    yield start
    for p in made:
        p.close()


UP, DOWN, RIGHT, LEFT = b"\x1b[A", b"\x1b[B", b"\x1b[C", b"\x1b[D"


def _same_runs(a: Path, b: Path) -> None:
    ra, rb = store.read_run(a, 1), store.read_run(b, 1)
    for f in ("obs", "act", "pose", "speed", "progress"):
        np.testing.assert_array_equal(getattr(ra.episode, f), getattr(rb.episode, f))
    assert (ra.keys, ra.seed, ra.run_index, ra.episode.outcome, ra.episode.reward) == \
        (rb.keys, rb.seed, rb.run_index, rb.episode.outcome, rb.episode.reward)
    pa, pb = store.read_all_points(a), store.read_all_points(b)
    assert pa.keys() == pb.keys() == {"T"}
    for k in pa:
        np.testing.assert_array_equal(pa[k][0], pb[k][0])
        np.testing.assert_array_equal(pa[k][1], pb[k][1])
    assert store.read_summary(a).policy == store.read_summary(b).policy  # the same h, chosen by CV on the same data


@pytest.mark.slow
def test_a_drive_typed_at_the_keyboard_is_the_run_its_key_log_replays(pty_run, tmp_path):
    (tmp_path / "robot.toml").write_text(ROBOT)
    p = pty_run("demonstrate", "--teacher", "keyboard", "--store", "drive.h5", "--robot", "robot.toml", "--seed", "5",
                "--pace", "2", "--log", "keys.jsonl")
    p.wait_for("press an arrow key to start")
    p.send(UP * 4)  # starts the run: four presses at step 0
    p.send(LEFT)
    p.send(LEFT + b" ")  # space: stop
    p.send(UP * 3 + b"x")  # x is no drive key
    p.send(RIGHT, pause=0.05)
    p.wait_for("Keep this demonstration?")
    p.send(b"y", pause=0)
    assert p.finish() == 0, p.text[-2000:]
    assert termios.tcgetattr(p.slave) == p.before  # echo and line mode back
    assert "replays the run." in " ".join(p.text.split()) and LEAVE in p.text  # the line wraps between words
    log = [json.loads(x) for x in (tmp_path / "keys.jsonl").read_text().splitlines()]
    assert log[0] == {"format": "dwl-teleop", "speed_step": 0.1, "turn_step": 0.08}  # the novice's press steps
    pressed = [x for x in log[1:] if x["keys"]]
    assert pressed[0] == {"keys": ["up"] * 4, "step": 0} and len(log) - 1 == store.read_run(tmp_path / "drive.h5", 1).episode.steps
    assert ["stop"] in [x["keys"][-1:] for x in pressed] and sum(len(x["keys"]) for x in pressed) == 11
    assert store.read_run(tmp_path / "drive.h5", 1).driver == "keyboard:keys.jsonl"
    r = dwl("demonstrate", "--teacher-file", tmp_path / "keys.jsonl", "--store", tmp_path / "replay.h5",
            "--robot", tmp_path / "robot.toml", "--seed", "5", "-q")
    assert r.exit_code == 0, r.stderr
    _same_runs(tmp_path / "drive.h5", tmp_path / "replay.h5")


@pytest.mark.slow
def test_a_drive_not_kept_stores_nothing(pty_run, tmp_path, demonstrated, copy_store):
    path = copy_store(demonstrated)
    before = store_bytes(path)
    (tmp_path / "robot.toml").write_text(ROBOT)
    p = pty_run("demonstrate", "--teacher", "keyboard", "--store", path, "--pace", "50", "--speed-step", "0.5")
    p.wait_for("press an arrow key to start")
    p.send(UP * 2)
    p.wait_for("Keep this demonstration?")  # out of bounds at full speed: a few seconds of the run
    p.send(b"n", pause=0)
    assert p.finish() == 1
    assert "demonstration not kept (run 2 driven); nothing was stored." in p.text
    assert store_bytes(path) == before and not (tmp_path / "dwl-run2.teleop.jsonl").exists()
    assert termios.tcgetattr(p.slave) == p.before


@pytest.mark.slow
@pytest.mark.parametrize("command", ["demonstrate", "advise"])
def test_ctrl_c_gives_the_terminal_back_and_leaves_the_store(pty_run, tmp_path, unadvised, copy_store, command):
    path = copy_store(unadvised)
    before = store_bytes(path)
    if command == "demonstrate":
        p = pty_run("demonstrate", "--teacher", "keyboard", "--store", path)
        p.wait_for("press an arrow key to start")
        p.send(UP * 3, pause=0.5)  # driving
    else:
        p = pty_run("advise", "--store", path, "--run", "2", "--interactive", "--save", tmp_path / "saved.json")
        p.wait_for("press s at a stretch's first step")
        p.send(b"s" + RIGHT * 5 + b"e1", pause=0.3)  # a stretch marked
    p.send(b"\x03", pause=0)
    assert p.finish() == 130
    assert termios.tcgetattr(p.slave) == p.before
    said = "nothing was stored" if command == "demonstrate" else "nothing was written"
    assert p.text.rstrip().endswith(f"dwl: interrupted; {said}.")  # what is on disk: nothing
    assert p.text.rindex(LEAVE) > p.text.rindex("\x1b[?1049h")  # the normal screen back, the cursor shown
    assert store_bytes(path) == before and sorted(x.name for x in tmp_path.iterdir()) == ["store"]


@pytest.mark.parametrize("command", [["demonstrate", "--teacher", "keyboard"], ["advise", "--run", "2", "--interactive"]])
@pytest.mark.slow
def test_a_terminal_too_small_is_one_line_and_exit_2(pty_run, unadvised, copy_store, command):
    path = copy_store(unadvised)
    p = pty_run(*command, "--store", path, cols=60, rows=20)
    assert p.finish() == 2
    lines = p.text.strip().splitlines()
    assert len(lines) == 1 and "the terminal is 60x20; the screen needs at least 80x24" in lines[0], p.text


@pytest.mark.slow
def test_without_a_terminal_stdin_the_keyboard_teacher_is_one_line_naming_teacher_file(tmp_path):
    r = subprocess.run([*DWL, "demonstrate", "--teacher", "keyboard", "--store", tmp_path / "s.h5"],
                       stdin=subprocess.DEVNULL, capture_output=True, text=True, env=_env(), timeout=60)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.count("\n") == 1 and "--teacher-file" in r.stderr and "not a terminal" in r.stderr
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------- tmux: the screen read back
class Tmux:
    """A tmux server of this test's own (a private socket, no configuration) with one window."""

    def __init__(self) -> None:
        self.sock = f"dwl-test-{os.getpid()}-{uuid.uuid4().hex[:8]}"

    def tmux(self, *args: str) -> str:
        r = subprocess.run(["tmux", "-L", self.sock, "-f", "/dev/null", *args], capture_output=True, text=True,
                           env=_env(), timeout=30)
        assert r.returncode == 0, r.stderr
        return r.stdout

    def start(self, command: str, cols: int = 80, rows: int = 24) -> None:
        self.tmux("new-session", "-d", "-x", str(cols), "-y", str(rows), command)

    def keys(self, *keys: str) -> None:
        self.tmux("send-keys", *keys)
        time.sleep(0.2)

    def screen(self) -> list[str]:
        return self.tmux("capture-pane", "-p").splitlines()

    def wait_screen(self, text: str, timeout: float = 90.0) -> list[str]:
        deadline = time.monotonic() + timeout
        while True:
            shot = self.screen()
            if any(text in ln for ln in shot):
                return shot
            assert time.monotonic() < deadline, (text, shot)
            time.sleep(0.1)

    def close(self) -> None:
        subprocess.run(["tmux", "-L", self.sock, "kill-server"], capture_output=True, timeout=30)


@pytest.fixture
def tmux():
    if shutil.which("tmux") is None:
        pytest.skip("tmux is not installed")
    t = Tmux()
    yield t
    t.close()


def _wait_file(p: Path, timeout: float = 90.0) -> str:
    deadline = time.monotonic() + timeout
    while not (p.exists() and p.read_text().strip()):
        assert time.monotonic() < deadline, p
        time.sleep(0.1)
    return p.read_text().strip()


@pytest.mark.slow
def test_two_stretches_marked_on_the_screen_give_the_data_of_the_advice_file(tmux, tmp_path, unadvised, copy_store):
    marked = copy_store(unadvised, "marked.h5")
    filed = copy_store(unadvised, "filed.h5")
    cmd = shlex.join([*DWL, "advise", "--store", str(marked), "--run", "2", "--interactive", "--save",
                      str(tmp_path / "saved.json")])
    tmux.start(f"cd {shlex.quote(str(tmp_path))} && {cmd} > out.txt 2> err.txt; echo $? > rc.txt")
    tmux.wait_screen("press s at a stretch's first step")
    tmux.keys("s", *["Right"] * 20, "e")
    assert any("1 confirm" in ln for ln in tmux.screen())  # the pick
    tmux.keys("1")
    tmux.keys(*["Right"] * 30, "s", *["Right"] * 10, "e", "9")
    shot = tmux.wait_screen("marked 50-61 curve more")
    assert any("1   0-21 confirm   (21 steps)" in ln for ln in shot)
    assert any(">  2   50-61 curve more   (11 steps)" in ln for ln in shot)
    assert any(ln.startswith(" step 60 of 0-") and "source T" in ln for ln in shot)
    assert len(shot) == 24 and all(len(ln) <= 80 for ln in shot)
    tmux.keys("s", "Right", "Right", "e", "2")  # 60..62 overlaps 50..61: refused on the screen
    shot = tmux.wait_screen("overlap")
    said = " ".join(ln.strip() for ln in shot)  # the message, wrapped on two lines
    assert "marked stretches: entry 3: field 'start': steps 60-63 of run 2 overlap entry 2 (50-61)" in said
    tmux.tmux("resize-window", "-x", "110", "-y", "34")
    time.sleep(0.5)
    shot = tmux.screen()
    assert len(shot) == 34 and shot[0].startswith(" dwl advise · run 2") and "Esc cancel" in shot[-1]
    assert any(len(ln.rstrip()) > 80 for ln in shot[1:20])  # the map drawn again, wider
    tmux.keys("Escape", "Enter")
    assert _wait_file(tmp_path / "rc.txt") == "0", (tmp_path / "err.txt").read_text()
    entries = [{"run": 2, "start": 0, "end": 21, "confirm": True},
               {"run": 2, "start": 50, "end": 61, "operator": "curve", "direction": "more"}]
    assert json.loads((tmp_path / "saved.json").read_text()) == entries
    (tmp_path / "advice.json").write_text(json.dumps(entries))
    r = dwl("advise", "--store", filed, "--run", "2", "--file", tmp_path / "advice.json", "--json")
    assert r.exit_code == 0, r.stderr
    assert json.loads(r.stdout)["new_points"] == {"C": 21, "A": 11}
    assert "C +21, A +11" in (tmp_path / "out.txt").read_text()  # the interactive run's row
    pm, pf = store.read_all_points(marked), store.read_all_points(filed)
    assert pm.keys() == pf.keys() == {"T", "C", "A"}
    for k in pm:
        np.testing.assert_array_equal(pm[k][0], pf[k][0])
        np.testing.assert_array_equal(pm[k][1], pf[k][1])
    assert store.read_summary(marked).log_weights == store.read_summary(filed).log_weights
    fm, ff = store.read_records(marked, "feedback")[-1], store.read_records(filed, "feedback")[-1]
    assert (fm["advisor"], ff["advisor"]) == ("interactive", "file") and fm["stretches"] == ff["stretches"]
