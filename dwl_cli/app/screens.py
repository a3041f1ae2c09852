"""What the full-screen sessions (:mod:`dwl_cli.app.drive`, :mod:`dwl_cli.app.advice_screen`) share: the
smallest terminal, the track drawn on a canvas, the styles."""

from __future__ import annotations

import numpy as np

from dwl_cli.core.track import Track
from dwl_cli.errors import InputError
from dwl_cli.ui.screen import Canvas, Line, Style, View, frame, line
from dwl_cli.ui.terminal import Screen, Terminal, require_terminal

MIN_COLS, MIN_ROWS = 80, 24  # the smallest terminal the screens are laid out for

BORDER = Style(fg="#d0d0d0")
FINISH = Style(fg="#ffffff", bold=True)
ROBOT = Style(fg="#ffffff", bold=True, reverse=True)
TITLE = Style(bold=True)
HELP = Style(dim=True)
GOOD, BAD, ASK = Style(fg="#5faf5f", bold=True), Style(fg="#d75f5f", bold=True), Style(fg="#ffd75f", bold=True)


def check_size(cols: int, rows: int, what: str) -> None:
    if cols < MIN_COLS or rows < MIN_ROWS:
        raise InputError(f"{what}: the terminal is {cols}x{rows}; the screen needs at least {MIN_COLS}x{MIN_ROWS}. "
                         "Enlarge the window and run again.")


def terminal_for(what: str, instead: str) -> Terminal:
    """The terminal of standard input for a session of ``what`` (its option); refused without one (saying what
    scripts do ``instead``) or when too small."""
    require_terminal(what, instead)
    term = Terminal()
    check_size(*term.size(), what)
    return term


def too_small(cols: int, rows: int) -> list[Line]:
    msg = [line((f"window {cols}x{rows}: enlarge it to {MIN_COLS}x{MIN_ROWS}", ASK)), line(("q quits", HELP))]
    return frame(msg, cols, rows)


def fits(screen: Screen) -> tuple[int, int] | None:
    """The screen's (columns, rows), or None after drawing :func:`too_small` on it."""
    cols, rows = screen.size()
    if cols >= MIN_COLS and rows >= MIN_ROWS:
        return cols, rows
    screen.draw(too_small(cols, rows))
    return None


class TrackDrawing:
    """A track's borders, start and finish on a canvas; ``extra`` (n, 2) m: points to keep in view too."""

    def __init__(self, track: Track, extra: np.ndarray | None = None) -> None:
        self.track = track
        _, left, right = track.borders()
        self.left, self.right = left, right
        pts = np.vstack([left, right] + ([extra] if extra is not None and len(extra) else []))
        self.lo, self.hi = pts.min(axis=0) - 0.05, pts.max(axis=0) + 0.05
        self._cache: dict[tuple[int, int], tuple[Canvas, View]] = {}

    def canvas(self, cols: int, rows: int) -> tuple[Canvas, View]:
        """A new canvas of ``cols`` x ``rows`` cells with the track on it, and its view."""
        if (cols, rows) not in self._cache:
            v = View.fit(self.lo, self.hi, cols, rows)
            c = Canvas(cols, rows)
            for border in (self.left, self.right):
                c.polyline(*v.dots(border[:, 0], border[:, 1]), BORDER)
            for i in (0, -1):
                c.polyline(*v.dots(np.array([self.left[i, 0], self.right[i, 0]]),
                                   np.array([self.left[i, 1], self.right[i, 1]])), FINISH)
            self._cache = {(cols, rows): (c, v)}
        c, v = self._cache[(cols, rows)]
        return c.copy(), v
