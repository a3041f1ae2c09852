"""Interactive advice (dwl_cli/app/advice_screen.py): keys to stretches, checked as advice files are, and the frames.

The screen through a real terminal (tmux: keys typed, the screen read, the store checked) is in test_tty.py.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from helpers import dwl, refused, store_bytes

from dwl_cli import store
from dwl_cli.app.advice_screen import PICKS, AdviceScreen, advice_session
from dwl_cli.core.advice import OPERATORS, Stretch
from dwl_cli.core.track import Track
from dwl_cli.errors import InputError
from dwl_cli.files.advice import advice_text, load_advice
from dwl_cli.ui.screen import plain, width_of


@pytest.fixture(scope="module")
def run2(unadvised: Path):
    """Practice run 2 of the ``unadvised`` store and its track."""
    return store.read_run(unadvised, 2), Track(store.read_summary(unadvised).track)


def screen(run2, stretches=()) -> AdviceScreen:
    trace, track = run2
    return AdviceScreen(trace, track, 2, list(stretches))


def press(view: AdviceScreen, *keys: str) -> list[str | None]:
    return [view.press(k) for k in keys]


def test_picks_are_confirm_then_every_operator_and_direction():
    assert PICKS[0] == (None, None) and len(PICKS) == 1 + sum(len(d) for d in OPERATORS.values()) == 9
    assert PICKS[1:] == tuple((op, d) for op, dirs in OPERATORS.items() for d in dirs)


def test_two_stretches_marked_with_keys(run2, tmp_path):
    v = screen(run2)
    press(v, "s", *["right"] * 20, "e", "1")  # steps 0..20 confirmed
    press(v, *["right"] * 30, "s", *["left"] * 10, "e", "9")  # s at 50, e at 40: steps 40..50, curve more
    assert v.stretches == [Stretch(0, 21, "confirm"), Stretch(40, 51, "advice", "curve", "more")]
    assert v.press("enter") == "apply"
    (tmp_path / "a.json").write_text(advice_text(2, v.stretches))
    assert load_advice(tmp_path / "a.json", 2)[2] == v.stretches  # the file --save writes, read back


def test_a_stretch_is_checked_as_an_advice_file_entry_is(run2, tmp_path):
    v = screen(run2, [Stretch(10, 30, "confirm")])
    press(v, "home", *["right"] * 25, "s", *["right"] * 10, "e", "2")  # 25..35 overlaps 10..30
    assert v.stretches == [Stretch(10, 30, "confirm")]
    text, _ = v.message
    file = tmp_path / "advice.json"
    file.write_text(json.dumps([{"run": 2, "start": 10, "end": 30, "confirm": True},
                                {"run": 2, "start": 25, "end": 36, "operator": "turn", "direction": "less"}]))
    with pytest.raises(InputError) as ei:
        load_advice(file, 2)
    expected = str(ei.value).replace(str(file), "marked stretches").replace("Fix the file and run again.", "Mark another stretch.")
    assert text == expected
    assert v.mark == 25  # kept: the person moves it


def test_stretches_from_a_file_outside_the_run_are_refused(run2):
    steps = run2[0].episode.steps
    with pytest.raises(InputError, match=f"end {steps + 5} is past the end of run 2 \\({steps} steps\\)"):
        screen(run2, [Stretch(0, steps + 5, "confirm")])


def test_the_cursor_stays_on_the_run(run2):
    v = screen(run2)
    steps = run2[0].episode.steps
    press(v, "left", "pgup")
    assert v.cursor == 0
    press(v, "end", "right", "pgdn")
    assert v.cursor == steps - 1
    press(v, "pgup")
    assert v.cursor == steps - 1 - v.every


def test_list_editing_select_change_delete(run2):
    v = screen(run2, [Stretch(0, 10, "confirm"), Stretch(20, 30, "advice", "speed", "more")])
    press(v, "down", "down")
    assert v.selected == 1 and v.cursor == 20
    press(v, "o", "5")  # speed less
    assert v.stretches[1] == Stretch(20, 30, "advice", "speed", "less")
    press(v, "up", "x")
    assert v.stretches == [Stretch(20, 30, "advice", "speed", "less")] and v.selected == 0
    press(v, "delete")
    assert v.stretches == [] and v.selected is None


def test_esc_cancels_and_nothing_to_apply_is_said(run2):
    v = screen(run2)
    press(v, "s", "right", "e", "esc")
    assert v.picking is None and v.stretches == []
    press(v, "esc")
    assert v.mark is None
    assert v.press("e") is None and "press s" in v.message[0]
    assert v.press("enter") is None and "nothing marked" in v.message[0]
    assert v.press("q") == "quit"  # nothing to lose


def test_quitting_with_marked_stretches_asks_first(run2):
    v = screen(run2, [Stretch(0, 10, "confirm")])
    assert press(v, "q", "n") == [None, None] and not v.asking_quit
    assert press(v, "q", "y") == [None, "quit"]


@pytest.mark.parametrize("cols,rows", [(80, 24), (120, 40)])
def test_the_frame_shows_the_run_the_step_and_the_list(run2, cols, rows):
    trace = run2[0]
    v = screen(run2, [Stretch(0, 21, "confirm")])
    press(v, *["right"] * 42)
    f = v.frame(cols, rows)
    assert len(f) == rows and all(width_of(ln) == cols for ln in f)
    text = plain(f)
    assert text[0].startswith(f" dwl advise · run 2 · practice · {trace.episode.outcome.replace('_', ' ')} after "
                              f"{trace.episode.steps} steps")
    z, a = trace.episode.obs[42], trace.episode.act[42]
    info = next(i for i, t in enumerate(text) if t.startswith(" step 42 of 0-"))
    assert f"lr {z[0]:.2f} cr {z[1]:.2f} rr {z[2]:.2f}" in text[info + 1] and f"({a[0]:.2f} m/s, {a[1]:+.2f} rad/s)" in text[info + 1]
    assert "source T" in text[info]
    assert any("0-21 confirm" in t for t in text)
    map_text = "\n".join(text[1:info])
    labelled = [k for k in range(v.every, trace.episode.steps, v.every) if str(k) in map_text]
    assert len(labelled) >= 3  # step numbers on the path
    assert text[-1].startswith(" \u2191 \u2193 select") and text[-2].startswith(" \u2190 \u2192 step")  # help at the bottom
    assert "9 curve more" not in "".join(text)
    press(v, "s", "right", "e")
    assert "9 curve more" in "".join(plain(v.frame(cols, rows)))  # the pick


def test_the_step_numbers_take_their_sources_colour(run2):
    trace = run2[0]
    v = screen(run2)
    f = v.frame(80, 24)
    colour = v.source_styles[0].fg  # T: every step of this run
    spans = [(t, s) for ln in f[1:14] for t, s in ln if t.strip().isdigit()]
    assert spans and all(s.fg == colour and s.bold for _, s in spans)
    assert all(int(t) % v.every == 0 or int(t) == trace.episode.steps - 1 for t, _ in spans)


class Keys:
    def __init__(self, keys, sizes=()):
        self.keys_left, self.sizes, self.frames = list(keys), list(sizes), []

    def size(self):
        return self.sizes.pop(0) if self.sizes else (80, 24)

    def keys(self, timeout):
        return [self.keys_left.pop(0)] if self.keys_left else ["q", "y"]

    def draw(self, lines):
        self.frames.append(plain(lines))


def test_the_session_applies_on_enter_and_quits_on_q(run2):
    s = Keys(["right", "right", "s", "right", "e", "3", "enter"], sizes=[(70, 20), (70, 20)])  # too small: ignored
    assert advice_session(s, screen(run2)) == [Stretch(0, 2, "advice", "turn", "more")]
    assert "window 70x20" in s.frames[0][0]
    assert advice_session(Keys(["s", "e", "1", "q", "y"]), screen(run2)) is None


# ---------------------------------------------------------------- the command line, without a terminal
def test_interactive_advice_without_a_terminal_names_the_way_for_scripts(unadvised, copy_store):
    path = copy_store(unadvised)
    before = store_bytes(path)
    refused(dwl("advise", "--store", path, "--run", "2", "--interactive"), "--interactive", "not a terminal", "--file PATH")
    assert store_bytes(path) == before


@pytest.mark.parametrize("args,fragments", [
    (["--run", "2", "--save", "x.json"], ["--save", "only applies with --interactive"]),
    (["--run", "2", "--interactive", "--advisor", "scripted"], ["leave out --advisor"]),
    (["--run", "1", "--interactive"], ["run 1 is a demonstration run"]),
    (["--run", "2", "--interactive", "--save", "nodir/x.json"], ["--save", "not a directory"]),
])
def test_bad_interactive_options_are_one_line_and_exit_2(unadvised, copy_store, tmp_path, monkeypatch, args, fragments):
    path = copy_store(unadvised)
    monkeypatch.chdir(tmp_path)
    before = store_bytes(path)
    refused(dwl("advise", "--store", path, *args), *fragments)
    assert store_bytes(path) == before and sorted(p.name for p in tmp_path.iterdir()) == ["store"]


def test_interactive_advice_is_refused_on_an_advised_run_before_the_screen(practiced, copy_store):
    path = copy_store(practiced)
    refused(dwl("advise", "--store", path, "--run", "2", "--interactive"), "already has feedback")


def test_the_numbers_are_unchanged_by_the_moved_validation(unadvised, copy_store, tmp_path):
    """`dwl advise --file` after the validation moved to advice_from_json: the C and A data of a file."""
    path = copy_store(unadvised)
    (tmp_path / "a.json").write_text(advice_text(2, [Stretch(0, 21, "confirm"), Stretch(40, 51, "advice", "curve", "more")]))
    r = dwl("advise", "--store", path, "--run", "2", "--file", tmp_path / "a.json", "--json")
    assert r.exit_code == 0, r.stderr
    assert json.loads(r.stdout)["new_points"] == {"C": 21, "A": 11}
    trace = store.read_run(path, 2)
    pts = store.read_all_points(path)
    np.testing.assert_array_equal(pts["C"][0], trace.episode.obs[:21])
    np.testing.assert_array_equal(pts["C"][1], trace.episode.act[:21])
    assert store.read_records(path, "feedback")[-1]["advisor"] == "file"
