"""The terminal of a full-screen session on Unix: keys in (termios), frames out (ANSI, 256 colours, none with
``$NO_COLOR``).  :func:`decode` and :func:`sgr` are pure; the screens take any :class:`Screen`."""

from __future__ import annotations

import functools
import os
import select
import signal
import sys
import termios
from collections.abc import Sequence
from types import FrameType
from typing import Protocol

from dwl_cli import cancel
from dwl_cli.errors import InputError
from dwl_cli.ui.screen import Line, Style

KEY_NAMES = {
    b"\x1b[A": "up", b"\x1b[B": "down", b"\x1b[C": "right", b"\x1b[D": "left",
    b"\x1bOA": "up", b"\x1bOB": "down", b"\x1bOC": "right", b"\x1bOD": "left",
    b"\x1b[H": "home", b"\x1b[F": "end", b"\x1bOH": "home", b"\x1bOF": "end",
    b"\x1b[1~": "home", b"\x1b[4~": "end", b"\x1b[7~": "home", b"\x1b[8~": "end",
    b"\x1b[2~": "insert", b"\x1b[3~": "delete", b"\x1b[5~": "pgup", b"\x1b[6~": "pgdn",
    b"\r": "enter", b"\n": "enter", b"\t": "tab", b" ": "space", b"\x7f": "backspace", b"\x08": "backspace",
}
"""Byte sequences (xterm, VT100 application mode, linux console) and the key each one is."""


def decode(data: bytes) -> tuple[list[str], bytes]:
    """The key names in ``data`` (``up``, ``q``, ``ctrl-x``, ``esc``; others skipped) and the cut bytes left over."""
    keys: list[str] = []
    i, n = 0, len(data)
    while i < n:
        b = data[i]
        if b == 0x1B:
            if i + 1 == n:
                return keys, data[i:]  # a lone ESC, or the start of a sequence: the caller decides
            if data[i + 1] not in b"[O":
                keys.append("esc")
                i += 1
                continue
            j = i + 2
            while j < n and not 0x40 <= data[j] <= 0x7E:  # parameters up to the final byte
                j += 1
            if j == n:
                return keys, data[i:]
            seq = data[i : j + 1]
            if seq[-1:] in b"ABCDHF" and b";" in seq:  # a modified arrow / home / end: ESC [ 1 ; m X
                seq = b"\x1b[" + seq[-1:]
            if seq in KEY_NAMES:
                keys.append(KEY_NAMES[seq])
            i = j + 1
            continue
        one = data[i : i + 1]
        if one in KEY_NAMES:
            keys.append(KEY_NAMES[one])
        elif 0x20 < b < 0x7F:
            keys.append(chr(b))
        elif 1 <= b <= 26:
            keys.append(f"ctrl-{chr(b + 96)}")
        i += 1
    return keys, b""


@functools.lru_cache(maxsize=256)
def _colour_256(hex_colour: str) -> int:
    """The xterm 256-colour index nearest ``#rrggbb`` (the 6x6x6 cube or the grey ramp)."""
    r, g, b = (int(hex_colour[k : k + 2], 16) for k in (1, 3, 5))
    levels = (0, 95, 135, 175, 215, 255)

    def near(v: int) -> int:
        return min(range(6), key=lambda k: abs(levels[k] - v))

    cube = (near(r), near(g), near(b))
    cube_rgb = tuple(levels[k] for k in cube)
    grey = min(range(24), key=lambda k: abs(8 + 10 * k - (r + g + b) / 3))
    grey_v = 8 + 10 * grey

    def dist(c: tuple[int, ...]) -> int:
        return sum((x - y) ** 2 for x, y in zip(c, (r, g, b)))

    if dist((grey_v,) * 3) < dist(cube_rgb):
        return 232 + grey
    return 16 + 36 * cube[0] + 6 * cube[1] + cube[2]


@functools.lru_cache(maxsize=1024)
def sgr(style: Style, colour: bool = True) -> str:
    """The escape sequence that sets ``style`` (after a reset); without ``colour``, the attributes only."""
    codes = ["0"]
    codes += [c for on, c in ((style.bold, "1"), (style.dim, "2"), (style.underline, "4"), (style.reverse, "7")) if on]
    if colour and style.fg:
        codes.append(f"38;5;{_colour_256(style.fg)}")
    if colour and style.bg:
        codes.append(f"48;5;{_colour_256(style.bg)}")
    return f"\x1b[{';'.join(codes)}m"


def paint(lines: Sequence[Line], colour: bool = True) -> str:
    """The escape sequences that draw ``lines`` from the top left, over the old frame, in one string."""
    out = ["\x1b[H"]
    for r, ln in enumerate(lines):
        if r:
            out.append("\r\n")
        for text, style in ln:
            out.append(sgr(style, colour) + text)
        out.append("\x1b[0m\x1b[K")
    out.append("\x1b[0m\x1b[J")
    return "".join(out)


class Screen(Protocol):
    """What a full-screen session draws on and reads from (a :class:`Terminal`, or a test's script)."""

    def size(self) -> tuple[int, int]:
        """(columns, rows) now."""
        ...

    def keys(self, timeout: float) -> list[str]:
        """The keys pressed, waiting at most ``timeout`` s for the first (none: an empty list)."""
        ...

    def draw(self, lines: Sequence[Line]) -> None:
        """Show the frame ``lines`` (one per row)."""
        ...


ENTER = "\x1b[?1049h\x1b[?25l"  # the alternate screen, the cursor hidden (the first frame clears it)
LEAVE = "\x1b[0m\x1b[?25h\x1b[?1049l"  # attributes reset, the cursor shown, the normal screen back
_ESC_WAIT = 0.03  # s to wait for the rest of an escape sequence cut by a read


def require_terminal(what: str, instead: str) -> None:
    """InputError naming ``what`` and suggesting ``instead`` when standard input is not a terminal."""
    try:
        ok = os.isatty(sys.stdin.fileno())
    except (AttributeError, OSError, ValueError):  # no stdin, or one without a file descriptor
        ok = False
    if not ok:
        raise InputError(f"{what}: standard input is not a terminal; it reads keys from one. {instead}")


class Terminal:
    """The terminal on standard input for one full-screen session: a context manager and a :class:`Screen`.

    It restores the terminal on leaving (also by an exception or Ctrl-C) and on Ctrl-Z; ``draw`` writes a
    frame only when it changed, whole after a resize or resume.
    """

    def __init__(self) -> None:
        self.fd = sys.stdin.fileno()
        self._out: int | None = None
        self._saved: list | None = None
        self._pending = b""
        self._last: str | None = None
        self._old_handlers: dict[int, object] = {}
        self.colour = not os.environ.get("NO_COLOR")

    # -------------------------------------------------------- entering and leaving
    def __enter__(self) -> Terminal:
        self._out = os.open(os.ttyname(self.fd), os.O_WRONLY | os.O_NOCTTY)  # the same terminal: stdout stays free
        self._saved = termios.tcgetattr(self.fd)
        try:
            self._take()
            for sig, handler in ((signal.SIGWINCH, self._on_resize), (signal.SIGTSTP, self._on_suspend),
                                 (signal.SIGCONT, self._on_resume)):
                self._old_handlers[sig] = signal.signal(sig, handler)
        except BaseException:
            self._give_back()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._old_handlers.items():
            signal.signal(sig, handler)  # type: ignore[arg-type]
        self._old_handlers.clear()
        self._give_back()

    def _take(self) -> None:
        assert self._saved is not None
        mode = termios.tcgetattr(self.fd)
        mode[3] &= ~(termios.ECHO | termios.ICANON)  # lflag
        mode[6] = list(mode[6])
        mode[6][termios.VMIN], mode[6][termios.VTIME] = 1, 0
        termios.tcsetattr(self.fd, termios.TCSAFLUSH, mode)  # keys typed before the screen showed are dropped
        self._write(ENTER)
        self._last = None

    def _give_back(self) -> None:
        if self._out is not None:
            try:
                self._write(LEAVE)
            except OSError:
                pass
        if self._saved is not None:
            try:
                termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
            except termios.error:
                pass
        if self._out is not None:
            os.close(self._out)
            self._out = None

    def _on_resize(self, signum: int, frame: FrameType | None) -> None:
        self._last = None  # the next draw is whole

    def _on_suspend(self, signum: int, frame: FrameType | None) -> None:
        self._write(LEAVE)
        if self._saved is not None:
            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
        signal.signal(signal.SIGTSTP, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGTSTP)

    def _on_resume(self, signum: int, frame: FrameType | None) -> None:
        signal.signal(signal.SIGTSTP, self._on_suspend)
        if self._saved is not None:
            self._take()

    # -------------------------------------------------------- the screen
    def _write(self, text: str) -> None:
        data = text.encode("utf-8")
        while data and self._out is not None:
            data = data[os.write(self._out, data):]

    def size(self) -> tuple[int, int]:
        s = os.get_terminal_size(self.fd)
        return s.columns, s.lines

    def draw(self, lines: Sequence[Line]) -> None:
        text = paint(lines, self.colour)
        if text != self._last:
            self._write(("\x1b[2J" if self._last is None else "") + text)
            self._last = text

    def keys(self, timeout: float) -> list[str]:
        """The keys pressed within ``timeout`` s; raises :class:`~dwl_cli.cancel.Cancelled` after a cooperative Ctrl-C."""
        cancel.check()
        ready, _, _ = select.select([self.fd], [], [], max(0.0, timeout))
        cancel.check()
        if not ready:
            if self._pending:  # a lone ESC that nothing followed
                self._pending = b""
                return ["esc"]
            return []
        data = self._pending + os.read(self.fd, 1024)
        keys, self._pending = decode(data)
        if self._pending and select.select([self.fd], [], [], _ESC_WAIT)[0]:
            more, self._pending = decode(self._pending + os.read(self.fd, 1024))
            keys += more
        if self._pending == b"\x1b":
            keys.append("esc")
            self._pending = b""
        return keys
