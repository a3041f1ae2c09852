"""The terminal of a session (dwl_cli/ui/terminal.py): key decoding, styles to escape sequences, and the
terminal taken and given back, through a real pseudo-terminal."""

from __future__ import annotations

import fcntl
import io
import os
import select
import signal
import struct
import sys
import termios

import pytest

from dwl_cli.errors import InputError
from dwl_cli.ui.screen import Style, line
from dwl_cli.ui.terminal import ENTER, LEAVE, Terminal, decode, paint, require_terminal, sgr


@pytest.mark.parametrize("data,keys,rest", [
    (b"\x1b[A\x1b[B\x1b[C\x1b[D", ["up", "down", "right", "left"], b""),
    (b"\x1bOA\x1bOD", ["up", "left"], b""),  # application cursor mode
    (b"\x1b[1;2C\x1b[1;5A", ["right", "up"], b""),  # with Shift / Ctrl: the arrow
    (b"\x1b[5~\x1b[6~\x1b[H\x1b[4~\x1b[3~", ["pgup", "pgdn", "home", "end", "delete"], b""),
    (b" q1\r\n\t\x7f", ["space", "q", "1", "enter", "enter", "tab", "backspace"], b""),
    (b"\x04", ["ctrl-d"], b""),
    (b"\x1b[15~x", ["x"], b""),  # an unknown sequence (F5) is skipped
    (b"a\x1b[", ["a"], b"\x1b["),  # a sequence cut by the read is kept for the next one
    (b"\x1b", [], b"\x1b"),
    (b"\x1bq", ["esc", "q"], b""),
    ("é".encode(), [], b""),
])
def test_decode(data, keys, rest):
    assert decode(data) == (keys, rest)


def test_sgr_and_paint():
    assert sgr(Style()) == "\x1b[0m"
    assert sgr(Style(fg="#ff0000", bold=True)) == "\x1b[0;1;38;5;196m"
    assert sgr(Style(fg="#808080", bg="#000000", reverse=True)) == "\x1b[0;7;38;5;244;48;5;16m"
    assert sgr(Style(fg="#ff0000", bold=True), colour=False) == "\x1b[0;1m"
    text = paint([line("ab", ("c", Style(dim=True))), line("d")])
    assert text == "\x1b[H\x1b[0mab\x1b[0;2mc\x1b[0m\x1b[K\r\n\x1b[0md\x1b[0m\x1b[K\x1b[0m\x1b[J"


def test_a_session_needs_a_terminal_on_stdin(monkeypatch):
    monkeypatch.setattr(sys, "stdin", io.StringIO(""))
    with pytest.raises(InputError, match="standard input is not a terminal.*use this instead"):
        require_terminal("--thing", "use this instead")


@pytest.fixture
def pty_stdin(monkeypatch):
    """Standard input on the slave of a new pseudo-terminal (80 x 24); yields (master fd, slave fd)."""
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    monkeypatch.setattr(sys, "stdin", open(slave, closefd=False))
    yield master, slave
    os.close(master)
    os.close(slave)


def _read_all(fd: int) -> bytes:
    out = b""
    while select.select([fd], [], [], 0.05)[0]:
        out += os.read(fd, 65536)
    return out


def test_the_terminal_is_taken_for_the_session_and_given_back(pty_stdin):
    master, slave = pty_stdin
    before = termios.tcgetattr(slave)
    handlers = {s: signal.getsignal(s) for s in (signal.SIGWINCH, signal.SIGTSTP, signal.SIGCONT)}
    with Terminal() as term:
        mode = termios.tcgetattr(slave)
        assert not mode[3] & (termios.ECHO | termios.ICANON) and mode[3] & termios.ISIG  # Ctrl-C still a signal
        assert term.size() == (80, 24)
        term.draw([line("hello")])
        term.draw([line("hello")])  # unchanged: not written again
        term.draw([line("world")])
        os.write(master, b"\x1b[Aq")
        assert term.keys(2.0) == ["up", "q"]
        assert term.keys(0.01) == []
        os.write(master, b"\x1b")
        assert term.keys(1.0) == ["esc"]  # a lone ESC: nothing followed it
    assert termios.tcgetattr(slave) == before  # echo and line mode as they were
    assert {s: signal.getsignal(s) for s in handlers} == handlers
    out = _read_all(master).decode()
    assert out.startswith(ENTER) and out.endswith(LEAVE)
    assert out.count("hello") == 1 and out.count("world") == 1


def test_the_terminal_is_given_back_after_an_error(pty_stdin):
    master, slave = pty_stdin
    before = termios.tcgetattr(slave)
    with pytest.raises(KeyboardInterrupt):
        with Terminal():
            raise KeyboardInterrupt
    assert termios.tcgetattr(slave) == before
    assert _read_all(master).decode().endswith(LEAVE)


def test_a_resize_draws_the_whole_frame_again(pty_stdin):
    master, _ = pty_stdin
    with Terminal() as term:
        term.draw([line("same")])
        _read_all(master)
        term.draw([line("same")])
        assert _read_all(master) == b""
        os.kill(os.getpid(), signal.SIGWINCH)
        term.draw([line("same")])
        assert b"\x1b[2J" in _read_all(master)  # cleared and drawn whole
