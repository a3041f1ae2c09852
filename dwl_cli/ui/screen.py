"""Full-screen text frames, pure (no terminal): a frame is a list of :data:`Line`, one per row, each a tuple of
:data:`Span` (text, :class:`Style`); :class:`Canvas` draws braille dots, :class:`View` maps metres onto them."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np


@dataclass(frozen=True)
class Style:
    """How a span is drawn: foreground and background colours (``#rrggbb`` or None) and attributes."""

    fg: str | None = None
    bg: str | None = None
    bold: bool = False
    dim: bool = False
    reverse: bool = False
    underline: bool = False


PLAIN = Style()
Span = tuple[str, Style]
Line = tuple[Span, ...]


def line(*parts: str | Span) -> Line:
    """A line of spans; a bare string is a plain span."""
    return tuple((p, PLAIN) if isinstance(p, str) else p for p in parts)


def plain(lines: Sequence[Line]) -> list[str]:
    return ["".join(t for t, _ in ln) for ln in lines]


def width_of(ln: Line) -> int:
    return sum(len(t) for t, _ in ln)


def fit(ln: Line, width: int) -> Line:
    """``ln`` cut to ``width`` columns, or padded with plain spaces to it."""
    out, used = [], 0
    for text, style in ln:
        if used >= width:
            break
        text = text[: width - used]
        out.append((text, style))
        used += len(text)
    if used < width:
        out.append((" " * (width - used), PLAIN))
    return tuple(out)


def frame(lines: Sequence[Line], cols: int, rows: int) -> list[Line]:
    """Exactly ``rows`` lines of exactly ``cols`` columns: ``lines`` cut or padded (blank lines below)."""
    body = [fit(ln, cols) for ln in list(lines)[:rows]]
    return body + [fit((), cols)] * (rows - len(body))


# braille dot bits by (dot row 0..3, dot column 0..1) inside a cell (Unicode U+2800 + bits)
_BITS = np.array([[0x01, 0x08], [0x02, 0x10], [0x04, 0x20], [0x40, 0x80]], dtype=np.uint8)
BRAILLE = 0x2800
_CELL_CHARS = np.array([" "] + [chr(BRAILLE + b) for b in range(1, 256)], dtype=object)  # a blank cell is a space


class Canvas:
    """A ``cols`` x ``rows`` cell canvas of braille dots (``2 cols`` x ``4 rows``, (0, 0) top left) and glyphs;
    each cell has one style, the last drawn over it."""

    def __init__(self, cols: int, rows: int) -> None:
        if cols < 1 or rows < 1:
            raise ValueError(f"a canvas needs at least one cell, got {cols} x {rows}")
        self.cols, self.rows = cols, rows
        self.bits = np.zeros((rows, cols), dtype=np.uint8)
        self.chars: dict[tuple[int, int], str] = {}
        self.styles: list[Style] = [PLAIN]
        self.style_of = np.zeros((rows, cols), dtype=np.int32)

    def copy(self) -> Canvas:
        c = Canvas(self.cols, self.rows)
        c.bits, c.style_of = self.bits.copy(), self.style_of.copy()
        c.chars, c.styles = dict(self.chars), list(self.styles)
        return c

    def _style_index(self, style: Style) -> int:
        try:
            return self.styles.index(style)
        except ValueError:
            self.styles.append(style)
            return len(self.styles) - 1

    def _set(self, dx: np.ndarray, dy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Set the dots (dx, dy), rounded, those off the canvas left out; their cells' rows, cols and the kept mask."""
        x = np.rint(np.asarray(dx, dtype=float)).ravel()
        y = np.rint(np.asarray(dy, dtype=float)).ravel()
        ok = np.isfinite(x) & np.isfinite(y) & (x >= 0) & (x < 2 * self.cols) & (y >= 0) & (y < 4 * self.rows)
        x, y = x[ok].astype(np.int64), y[ok].astype(np.int64)
        r, c = y // 4, x // 2
        np.bitwise_or.at(self.bits, (r, c), _BITS[y % 4, x % 2])
        return r, c, ok

    def dots(self, dx: np.ndarray, dy: np.ndarray, style: Style = PLAIN) -> None:
        """Set the dots (dx, dy) (arrays of one shape, rounded; off the canvas: left out) in ``style``."""
        r, c, _ = self._set(dx, dy)
        self.style_of[r, c] = self._style_index(style)

    def dots_by(self, dx: np.ndarray, dy: np.ndarray, group: np.ndarray, styles: Sequence[Style]) -> None:
        """Set the dots (dx, dy) (n,) of groups ``group`` (n,) int; a cell takes its majority group's style."""
        r, c, ok = self._set(dx, dy)
        g = np.asarray(group, dtype=np.int64).ravel()[ok]
        if not len(r):
            return
        counts = np.zeros((self.rows, self.cols, len(styles)), dtype=np.int64)
        np.add.at(counts, (r, c, g), 1)
        hit = counts.sum(axis=2) > 0
        index = np.array([self._style_index(s) for s in styles], dtype=np.int32)
        self.style_of[hit] = index[np.argmax(counts[hit], axis=1)]

    def tint(self, cells: Sequence[tuple[int, int]], bg: str) -> None:
        """Give the cells (col, row) the background ``bg``, keeping the rest of their styles."""
        for col, row in set(cells):
            if 0 <= col < self.cols and 0 <= row < self.rows:
                self.style_of[row, col] = self._style_index(replace(self.styles[self.style_of[row, col]], bg=bg))

    def free(self, col: int, row: int, width: int) -> bool:
        """Whether the ``width`` cells from (col, row) rightwards are on the canvas and hold no glyph."""
        return 0 <= col and col + width <= self.cols and 0 <= row < self.rows and \
            not any((row, c) in self.chars for c in range(col, col + width))

    def polyline(self, dx: np.ndarray, dy: np.ndarray, style: Style = PLAIN) -> None:
        """Dots along the segments joining the points (dx, dy) (n,) in order, about two per dot of length."""
        dx, dy = np.asarray(dx, dtype=float), np.asarray(dy, dtype=float)
        if dx.size < 2:
            self.dots(dx, dy, style)
            return
        seg = np.hypot(np.diff(dx), np.diff(dy))
        n = np.maximum(1, np.ceil(2 * seg)).astype(np.int64)
        start = np.repeat(np.arange(len(seg)), n)
        frac = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
        px = dx[start] + frac * np.diff(dx)[start]
        py = dy[start] + frac * np.diff(dy)[start]
        self.dots(np.r_[px, dx[-1]], np.r_[py, dy[-1]], style)

    def glyph(self, col: int, row: int, char: str, style: Style = PLAIN) -> None:
        """The character ``char`` in cell (col, row) over its dots (nothing if off the canvas)."""
        if 0 <= col < self.cols and 0 <= row < self.rows:
            self.chars[(row, col)] = char
            self.style_of[row, col] = self._style_index(style)

    def text(self, col: int, row: int, text: str, style: Style = PLAIN) -> None:
        """``text`` from cell (col, row) rightwards, cut at the canvas's edge; moved left to fit if it can."""
        col = max(0, min(col, self.cols - len(text)))
        for i, ch in enumerate(text):
            self.glyph(col + i, row, ch, style)

    def lines(self) -> list[Line]:
        chars = _CELL_CHARS[self.bits]
        for (r, c), ch in self.chars.items():
            chars[r, c] = ch
        out: list[Line] = []
        for r in range(self.rows):
            styles = self.style_of[r]
            cuts = [0, *(np.flatnonzero(np.diff(styles)) + 1).tolist(), self.cols]
            row = chars[r]
            out.append(tuple(("".join(row[a:b]), self.styles[styles[a]]) for a, b in zip(cuts, cuts[1:])))
        return out


@dataclass(frozen=True)
class View:
    """Metres (x right, y up) onto a canvas's dots: (x0, y0) m at dot (0, bottom), ``scale`` dots per metre."""

    x0: float
    y0: float
    scale: float
    dots_h: int

    @classmethod
    def fit(cls, lo: Sequence[float], hi: Sequence[float], cols: int, rows: int) -> View:
        """The view that shows the box ``lo`` .. ``hi`` (x, y) as large as the canvas allows, centred."""
        w, h = max(hi[0] - lo[0], 1e-9), max(hi[1] - lo[1], 1e-9)
        dots_w, dots_h = 2 * cols, 4 * rows
        scale = min((dots_w - 1) / w, (dots_h - 1) / h)
        x0 = lo[0] - ((dots_w - 1) / scale - w) / 2
        y0 = lo[1] - ((dots_h - 1) / scale - h) / 2
        return cls(x0, y0, scale, dots_h)

    def dots(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        dx = (np.asarray(x, dtype=float) - self.x0) * self.scale
        dy = (self.dots_h - 1) - (np.asarray(y, dtype=float) - self.y0) * self.scale
        return dx, dy

    def cell(self, x: float, y: float) -> tuple[int, int]:
        cols, rows = self.cells(np.array([x]), np.array([y]))
        return int(cols[0]), int(rows[0])

    def cells(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The cells (cols, rows) int64 of the points (x, y) m (arrays of one shape)."""
        dx, dy = self.dots(x, y)
        return np.rint(dx).astype(np.int64) // 2, np.rint(dy).astype(np.int64) // 4


ARROWS = "→↗↑↖←↙↓↘"


def arrow(heading: float) -> str:
    """The arrow of the eight nearest ``heading`` (rad, 0 = +x, counter-clockwise)."""
    return ARROWS[int(math.floor((heading % (2 * math.pi)) / (math.pi / 4) + 0.5)) % 8]


def bar(value: float, low: float, high: float, width: int, centre: bool = False) -> str:
    """A ``width``-cell gauge of ``value`` in [low, high], filled from the left, or with ``centre`` from the middle."""
    if width < 1:
        return ""
    f = 0.0 if high <= low else min(max((value - low) / (high - low), 0.0), 1.0)
    if not centre:
        n = int(round(f * width))
        return "#" * n + "-" * (width - n)
    mid = width // 2
    at = int(round(f * (width - 1)))
    cells = ["-"] * width
    for i in range(min(at, mid), max(at, mid) + 1):
        cells[i] = "#"
    cells[mid] = "|"
    return "".join(cells)
