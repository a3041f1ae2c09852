"""The keyboard teacher (dwl_cli/app/drive.py): its frames, and a drive on a scripted screen replayed from its log.

The drive through a real terminal (a pseudo-terminal, keys typed, the store checked) is in test_tty.py.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import dwl, raised, refused

from dwl_cli.app.drive import KEYMAP, DriveScreen, Pacer, check_pace, default_log, drive_session
from dwl_cli.app.screens import MIN_COLS, MIN_ROWS, check_size
from dwl_cli.core.models import RobotConfig
from dwl_cli.core.teachers import replay_teleop
from dwl_cli.core.track import Track
from dwl_cli.errors import Aborted, InputError
from dwl_cli.files.loaders import load_track
from dwl_cli.ui.screen import plain, width_of

PAPER = Track(load_track("paper"))
SHORT = RobotConfig(time_limit=2.0)  # 60 steps


class ScriptedScreen:
    """A :class:`~dwl_cli.ui.terminal.Screen` that types ``script[t]`` while the drive waits before step t,
    then ``answer`` at the question; it records every frame."""

    def __init__(self, view: DriveScreen, script: dict[int, list[str]], answer: list[str], size=(80, 24)):
        self.view, self.script, self.answer, self._size = view, dict(script), list(answer), size
        self.frames: list[list[str]] = []
        self.sizes: list[tuple[int, int]] = []

    def size(self):
        return self.sizes.pop(0) if self.sizes else self._size

    def keys(self, timeout):
        if self.view.episode is not None:
            return [self.answer.pop(0)] if self.answer else []
        return self.script.pop(self.view.t, [])

    def draw(self, lines):
        self.frames.append(plain(lines))


def _drive(script, answer=("y",), robot=SHORT, pace=1000.0, seed=3, run=2):
    view = DriveScreen(PAPER, robot, 0.1, 0.08, "title")
    screen = ScriptedScreen(view, script, list(answer))
    return drive_session(screen, view, PAPER, robot, seed, run, pace), screen, view


def test_a_drive_is_its_keys_and_replays_bit_for_bit():
    script = {0: ["up", "up", "up"], 5: ["left", "space", "up"], 9: ["right", "x", "right"], 30: ["down"]}
    kept, screen, _ = _drive(script)
    demo, log = kept
    assert log.keys[0] == ("up", "up", "up") and log.keys[5] == ("left", "stop", "up")
    assert log.keys[9] == ("right", "right") and log.keys[30] == ("down",)  # x is not a drive key
    assert sum(map(len, log.keys)) == 9 and len(log.keys) == demo.episode.steps == 60
    np.testing.assert_allclose(demo.episode.act[5], [0.1, 0.0], atol=1e-15)  # stop, then up
    again = replay_teleop(log, PAPER, SHORT, 3, 2)
    for f in ("obs", "act", "pose", "speed", "progress"):
        np.testing.assert_array_equal(getattr(again.episode, f), getattr(demo.episode, f))
    assert again.keys == demo.keys


def test_the_run_waits_for_the_first_key_and_asks_at_the_end():
    kept, screen, view = _drive({0: ["up"]}, answer=["z", "n"])
    assert kept is None  # n: not kept
    first, last = screen.frames[0], screen.frames[-1]
    assert "press an arrow key to start" in first[-1]
    assert "time limit reached:" in last[-2] and "of 10.34 m in 2.0 s" in last[-2] and "Keep this demonstration?" in last[-1]


def test_q_aborts_the_drive_and_at_the_question():
    with pytest.raises(Aborted, match="aborted with q at step 7; nothing was stored"):
        _drive({0: ["up"], 7: ["left", "q"]})
    kept, _, _ = _drive({0: ["up"]}, answer=["q"])
    assert kept is None


def test_a_small_window_pauses_the_drive_until_it_is_enlarged():
    view = DriveScreen(PAPER, SHORT, 0.1, 0.08, "title")
    screen = ScriptedScreen(view, {0: ["up"], 3: ["left"]}, ["y"])
    screen.sizes = [(80, 24)] * 3 + [(60, 20)] * 4  # shrunk at the first steps
    demo, log = drive_session(screen, view, PAPER, SHORT, 0, 1, 1000.0)
    assert any("window 60x20: enlarge it to 80x24" in f[0] for f in screen.frames)
    assert log.keys[0] == ("up",) and log.keys[3] == ("left",)


@pytest.mark.parametrize("cols,rows", [(80, 24), (100, 30), (200, 60)])
def test_the_frame_fills_the_terminal_and_shows_the_drive(cols, rows):
    view = DriveScreen(PAPER, RobotConfig(), 0.1, 0.08, "dwl demonstrate test")
    view.waiting = False
    state = np.array([2.0, 0.0, 0.7, 0.42])
    view.observe(120, np.array([0.8, 2.5, 0.4, 2.0, 1.0]), state, 2.1, np.array([0.5, -0.16]))
    f = view.frame(cols, rows)
    assert len(f) == rows and all(width_of(ln) == cols for ln in f)
    text = plain(f)
    assert text[0].startswith(" dwl demonstrate test")
    assert "step   120" in text[-5] and "progress  2.10 / 10.34 m" in text[-5] and "speed 0.42 m/s" in text[-5]
    assert "v_target [" in text[-4] and "0.50 m/s" in text[-4] and "-0.16 rad/s" in text[-4]
    assert "left 0.80 m   centre 2.50 m   right 0.40 m" in text[-3]
    assert "space stop   q abort" in text[-2] and text[-1].strip() == "driving"
    assert sum(line.count("↗") for line in text[1:-5]) == 1  # the robot, heading 0.7 rad (40 degrees)
    map_text = "".join(text[1:-5])
    assert sum(0x2800 <= ord(ch) <= 0x28FF for ch in map_text) > 100  # the track in braille
    assert view.frame(MIN_COLS - 1, MIN_ROWS)[0] != f[0]  # too small: the message instead


def test_the_pacer_keeps_time_and_never_races_to_catch_up():
    now = [0.0]
    p = Pacer(1 / 30, 0.5, clock=lambda: now[0])
    assert p.next() == pytest.approx(1 / 15)
    now[0] = 0.05
    assert p.next() == pytest.approx(2 / 15)
    now[0] = 10.0  # far behind (suspended): counting again from now
    assert p.next() == pytest.approx(10 + 1 / 15)


def test_options_are_checked():
    assert check_pace(0.5) == 0.5 and check_pace(1000) == 1000.0
    for bad in (0, -1, float("nan"), float("inf"), 1001):
        refused(raised(InputError, check_pace, bad), "--pace", "(0, 1000]")
    refused(raised(InputError, check_size, 79, 24, "--teacher keyboard"), "79x24", "at least 80x24")
    assert default_log(__import__("pathlib").Path("runs/dwl.h5"), 3).as_posix() == "runs/dwl-run3.teleop.jsonl"
    assert set(KEYMAP.values()) == {"up", "down", "left", "right", "stop"}


# ---------------------------------------------------------------- the command line, without a terminal
def test_without_a_terminal_the_keyboard_teacher_names_the_way_for_scripts(tmp_path):
    r = dwl("demonstrate", "--store", tmp_path / "s.h5", "--teacher", "keyboard")
    refused(r, "--teacher keyboard", "standard input is not a terminal", "--teacher-file")
    assert not (tmp_path / "s.h5").exists()


@pytest.mark.parametrize("args,fragments", [
    (["--teacher", "keyboard", "--pace", "0"], ["--pace", "got 0.0"]),
    (["--teacher", "keyboard", "--pace", "-2"], ["--pace", "got -2.0"]),
    (["--teacher", "keyboard", "--runs", "2"], ["one run at a time"]),
    (["--teacher", "keyboard", "--retry-failed", "1"], ["one run at a time"]),
    (["--teacher", "keyboard", "--teacher-file", "x.jsonl"], ["--teacher-file replays a file"]),
    (["--teacher", "keyboard", "--speed-step", "0"], ["--speed-step", "(0, 10]"]),
    (["--pace", "2"], ["--pace", "only apply with --teacher keyboard"]),
    (["--log", "k.jsonl"], ["--log", "only apply with --teacher keyboard"]),
    (["--teacher", "keyboard", "--log", "nodir/k.jsonl"], ["--log", "nodir", "not a directory"]),
    (["--teacher", "keyboard", "--source-keys", "expert"], ["--source-keys", "only applies to a robomimic file"]),
    (["--source-keys", "expert"], ["--source-keys", "only applies to a robomimic file"]),
])
def test_bad_keyboard_options_are_one_line_and_exit_2(tmp_path, monkeypatch, args, fragments):
    monkeypatch.chdir(tmp_path)
    refused(dwl("demonstrate", "--store", "s.h5", *args), *fragments)
    assert list(tmp_path.iterdir()) == []


def test_an_existing_key_log_is_never_replaced(tmp_path):
    (tmp_path / "k.jsonl").write_text("mine\n")
    refused(dwl("demonstrate", "--store", tmp_path / "s.h5", "--teacher", "keyboard", "--log", tmp_path / "k.jsonl"),
            "--log", "already exists")
    assert (tmp_path / "k.jsonl").read_text() == "mine\n"
