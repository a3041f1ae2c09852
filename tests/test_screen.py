"""Text frames (dwl_cli/ui/screen.py): lines cut and padded to the terminal, the braille canvas, the view."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dwl_cli.ui.screen import (
    BRAILLE,
    PLAIN,
    Canvas,
    Style,
    View,
    arrow,
    bar,
    fit,
    frame,
    line,
    plain,
    width_of,
)

RED, BLUE = Style(fg="#ff0000"), Style(fg="#0000ff")


@settings(max_examples=50, deadline=None)
@given(parts=st.lists(st.text(alphabet="ab c", max_size=12), max_size=5), width=st.integers(0, 30))
def test_fit_is_exactly_the_width_and_keeps_what_fits(parts, width):
    ln = line(*parts)
    out = fit(ln, width)
    assert width_of(out) == width
    text = "".join(parts)
    assert plain([out])[0] == (text[:width] + " " * max(0, width - len(text)))


def test_frame_is_rows_lines_of_cols():
    f = frame([line("abc"), line(("x" * 100, RED))], 10, 4)
    assert plain(f) == ["abc       ", "x" * 10, " " * 10, " " * 10]
    assert f[1][0][1] == RED


def test_braille_dots_and_cell_styles():
    c = Canvas(2, 1)
    c.dots(np.array([0, 1, 0, 1]), np.array([0, 0, 3, 3]), RED)  # the four corners of cell 0
    c.dots(np.array([2]), np.array([1]), BLUE)  # dot (0, 1) of cell 1
    c.dots(np.array([-1, 4, 0]), np.array([0, 0, 4]))  # off the canvas: nothing
    (ln,) = c.lines()
    assert ln == ((chr(BRAILLE + 0x01 + 0x08 + 0x40 + 0x80), RED), (chr(BRAILLE + 0x02), BLUE))


def test_a_polyline_has_no_gaps():
    c = Canvas(20, 5)
    c.polyline(np.array([0.0, 39.0]), np.array([0.0, 19.0]))
    on = {(x, y) for y in range(20) for x in range(40)
          if c.bits[y // 4, x // 2] & [[0x01, 0x08], [0x02, 0x10], [0x04, 0x20], [0x40, 0x80]][y % 4][x % 2]}
    xs = sorted({x for x, _ in on})
    assert xs == list(range(40))  # every column of dots between the ends is hit


def test_each_cell_takes_the_style_of_most_of_its_dots():
    c = Canvas(2, 1)
    c.dots_by(np.array([0, 1, 0, 2, 3]), np.array([0, 0, 1, 0, 0]), np.array([1, 1, 0, 0, 1]), [RED, BLUE])
    (ln,) = c.lines()
    assert [s for _, s in ln] == [BLUE, RED]  # cell 0: two blue, one red; cell 1: a tie -> the first


def test_glyphs_text_and_tint():
    c = Canvas(6, 2)
    c.dots(np.array([0]), np.array([0]), RED)
    c.glyph(0, 0, "@", BLUE)
    c.text(4, 1, "long", RED)  # moved left to fit
    c.tint([(0, 0), (5, 1)], "#123456")
    assert plain(c.lines()) == ["@     ", "  long"]
    assert c.lines()[0][0] == ("@", Style(fg="#0000ff", bg="#123456"))
    assert c.lines()[1][-1] == ("g", Style(fg="#ff0000", bg="#123456"))
    assert not c.free(2, 1, 2) and c.free(0, 1, 2) and not c.free(5, 0, 2)
    copy = c.copy()
    copy.glyph(1, 0, "!")
    assert plain(c.lines())[0] == "@     "


def test_the_view_keeps_the_aspect_and_centres_the_area():
    v = View.fit((0.0, 0.0), (4.0, 1.0), 40, 10)  # 80 x 40 dots for a 4 x 1 m box: the width decides
    assert v.scale == pytest.approx(79 / 4)
    dx, dy = v.dots(np.array([0.0, 4.0, 2.0]), np.array([0.0, 1.0, 0.5]))
    np.testing.assert_allclose(dx, [0, 79, 39.5])
    assert dy[2] == pytest.approx(19.5) and dy[0] > dy[1]  # y up, centred vertically
    assert v.cell(2.0, 0.5) == (20, 5)


@pytest.mark.parametrize("heading,want", [(0, "→"), (math.pi / 2, "↑"), (math.pi, "←"), (-math.pi / 2, "↓"),
                                          (math.pi / 4 + 0.1, "↗"), (7 * math.pi / 4, "↘"), (2 * math.pi - 0.1, "→")])
def test_arrow(heading, want):
    assert arrow(heading) == want


def test_bars():
    assert bar(0.5, 0, 1, 10) == "#####-----"
    assert bar(2, 0, 1, 4) == "####" and bar(-1, 0, 1, 4) == "----"
    assert bar(0, -1, 1, 11, centre=True) == "-----|-----"
    assert bar(1, -1, 1, 11, centre=True) == "-----|#####"
    assert bar(-0.5, -1, 1, 11, centre=True) == "--###|-----"
    assert bar(0.3, 0, 1, 0) == ""


def test_plain_style_is_the_default():
    assert line("a", ("b", RED)) == (("a", PLAIN), ("b", RED))
