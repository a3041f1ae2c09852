"""Interactive advice (`dwl advise --interactive`): a person advises a practice run by looking at it.

The screen shows the run's path coloured by the source that chose each step, a cursor step (its observation,
action, source and p(z)) and the marked stretches, each checked as an advice file's is.  Keys: arrows, PgUp /
PgDn, Home / End move; ``s`` / ``e`` mark a stretch, a digit picks its operator (:data:`PICKS`); ``o``
re-picks, ``x`` removes; Enter applies, ``q`` quits, Esc cancels.  :class:`AdviceScreen` is pure (keys in,
frames out); :func:`advice_session` runs it on a :class:`~dwl_cli.ui.terminal.Screen`.
"""

from __future__ import annotations

import textwrap
from dataclasses import dataclass, field

import numpy as np

from dwl_cli.app.screens import ASK, BAD, GOOD, HELP, MIN_COLS, MIN_ROWS, ROBOT, TITLE, TrackDrawing, fits, too_small
from dwl_cli.core.advice import OPERATORS, Stretch
from dwl_cli.core.track import Track
from dwl_cli.core.types import RunTrace
from dwl_cli.errors import InputError
from dwl_cli.files.advice import advice_entries, advice_from_json, check_against_run
from dwl_cli.ui.colours import NEUTRAL, source_colours
from dwl_cli.ui.screen import Line, Style, arrow, frame, line
from dwl_cli.ui.terminal import Screen

PICKS: tuple[tuple[str | None, str | None], ...] = ((None, None),) + tuple(
    (op, d) for op, dirs in OPERATORS.items() for d in dirs)
"""What the digits 1, 2, ... pick for a marked stretch: Confirm, then each (operator, direction) of
:data:`dwl_cli.core.advice.OPERATORS` in order (turn less / more / none, speed ..., curve less / more)."""
WHERE = "marked stretches"
"""How the screen's messages name the stretches (an advice file's messages name the file)."""
FIX = "Mark another stretch."
STEP_MARKS = (10, 20, 30, 50, 100, 200, 300, 500, 1000, 2000, 5000)
CONFIRM_BG, ADVICE_BG, MARK_BG = "#1c4a1c", "#5a1c1c", "#5a5a00"  # dark C green, dark A red, dark yellow


def pick_name(operator: str | None, direction: str | None) -> str:
    return "confirm" if operator is None else f"{operator} {direction}"


def describe(s: Stretch) -> str:
    """``0-20 confirm`` / ``50-60 curve more`` (end exclusive, as in advice files)."""
    return f"{s.start}-{s.end} {pick_name(s.operator, s.direction)}"


@dataclass
class AdviceScreen:
    """The session's state and frames: :meth:`press` a key (``"apply"`` or ``"quit"`` ends it), :meth:`frame`
    the screen; ``stretches`` are kept sorted by start and valid for the run."""

    trace: RunTrace
    track: Track
    run_id: int
    stretches: list[Stretch] = field(default_factory=list)
    cursor: int = 0
    mark: int | None = None
    selected: int | None = None
    picking: tuple[int, int] | None = None  # (start, end) of the stretch whose operator is being picked
    replacing: int | None = None  # the stretch the pick replaces (o), None for a new one
    asking_quit: bool = False
    message: tuple[str, Style] | None = None

    def __post_init__(self) -> None:
        ep = self.trace.episode
        self.steps = ep.steps
        if self.steps < 1:
            raise InputError(f"--run: run {self.run_id} has no steps to advise.")
        self.stretches = self.checked(list(self.stretches)) if self.stretches else []
        self.drawing = TrackDrawing(self.track, ep.pose[:, :2])
        names = list(self.trace.source_names) or ([self.trace.source] if self.trace.source else [])
        self.names = names
        colours = source_colours(names)
        self.source_styles = [Style(fg=colours[n]) for n in names] + [Style(fg=NEUTRAL)]
        chosen = self.trace.chosen
        if chosen is None:
            chosen = np.zeros(self.steps, dtype=np.int64) if names else np.full(self.steps, -1)
        chosen = np.asarray(chosen, dtype=np.int64)
        self.group = np.where((chosen < 0) | (chosen >= len(names)), len(names), chosen)
        self.every = next((e for e in STEP_MARKS if self.steps / e <= 15), STEP_MARKS[-1])

    # -------------------------------------------------------- checking, as an advice file is checked
    def checked(self, stretches: list[Stretch]) -> list[Stretch]:
        """``stretches`` (entry n is the list's n-th) checked as an advice file's entries for this run, sorted."""
        runs = advice_from_json(advice_entries(self.run_id, stretches), WHERE, self.run_id, FIX)
        out = runs[self.run_id]
        check_against_run(out, self.run_id, self.steps, WHERE, FIX)
        return out

    # -------------------------------------------------------- keys
    def press(self, key: str) -> str | None:
        """Act on one key (names of :func:`dwl_cli.ui.terminal.decode`); "apply", "quit" or None."""
        if self.asking_quit:
            if key in ("y", "Y", "q"):
                return "quit"
            self.asking_quit = False
            self.message = None
            return None
        if self.picking is not None:
            self._pick(key)
            return None
        step = {"left": -1, "right": 1, "pgup": -self.every, "pgdn": self.every}
        if key in step:
            self.cursor = min(max(self.cursor + step[key], 0), self.steps - 1)
        elif key in ("home", "end"):
            self.cursor = 0 if key == "home" else self.steps - 1
        elif key == "s":
            self.mark = self.cursor
            self.message = (f"start at step {self.cursor}: move to the stretch's last step and press e", ASK)
        elif key == "e":
            if self.mark is None:
                self.message = ("press s at the stretch's first step first, then e at its last", BAD)
            else:
                lo, hi = sorted((self.mark, self.cursor))
                self.picking, self.replacing, self.message = (lo, hi + 1), None, None
        elif key in ("up", "down") and self.stretches:
            if self.selected is None:
                self.selected = 0 if key == "down" else len(self.stretches) - 1
            else:
                self.selected = min(max(self.selected + (1 if key == "down" else -1), 0), len(self.stretches) - 1)
            self.cursor = self.stretches[self.selected].start
        elif key in ("x", "delete", "backspace") and self.selected is not None:
            gone = self.stretches.pop(self.selected)
            self.message = (f"removed {describe(gone)}", GOOD)
            self.selected = min(self.selected, len(self.stretches) - 1) if self.stretches else None
        elif key == "o" and self.selected is not None:
            s = self.stretches[self.selected]
            self.picking, self.replacing, self.message = (s.start, s.end), self.selected, None
        elif key == "esc":
            self.mark, self.selected, self.message = None, None, None
        elif key == "enter":
            if self.stretches:
                return "apply"
            self.message = ("nothing marked yet: s and e mark a stretch, then pick Confirm or an operator", BAD)
        elif key in ("q", "Q"):
            if not self.stretches:
                return "quit"
            self.asking_quit = True
        return None

    def _pick(self, key: str) -> None:
        if key == "esc":
            self.picking = self.replacing = None
            return
        if not (len(key) == 1 and key.isdigit() and 1 <= int(key) <= len(PICKS)):
            return
        operator, direction = PICKS[int(key) - 1]
        start, end = self.picking  # type: ignore[misc]
        new = Stretch(start, end, "confirm") if operator is None else Stretch(start, end, "advice", operator, direction)
        keep = [s for i, s in enumerate(self.stretches) if i != self.replacing]
        try:
            self.stretches = self.checked(keep + [new])
        except InputError as e:
            self.message = (str(e), BAD)
        else:
            self.message = (f"{'changed' if self.replacing is not None else 'marked'} {describe(new)}", GOOD)
            self.mark = None
            self.selected = self.stretches.index(new)
        self.picking = self.replacing = None

    # -------------------------------------------------------- the frame
    def frame(self, cols: int, rows: int) -> list[Line]:
        """The frame for a ``cols`` x ``rows`` terminal (at least :data:`MIN_COLS` x :data:`MIN_ROWS`)."""
        if cols < MIN_COLS or rows < MIN_ROWS:
            return too_small(cols, rows)
        list_rows = 3 + max(0, (rows - MIN_ROWS) // 3)
        map_rows = rows - 7 - list_rows  # title, two lines of the step, two of messages, the list, two of help
        ep, t = self.trace.episode, self.cursor
        lines = [line((f" dwl advise \u00b7 run {self.run_id} \u00b7 {self.trace.kind} \u00b7 "
                       f"{ep.outcome.replace('_', ' ')} after {self.steps} steps \u00b7 track {self.track.name}", TITLE)),
                 *self._map(cols, map_rows)]
        name = self.names[self.group[t]] if self.group[t] < len(self.names) else "none"
        p = "" if self.trace.p is None else "  ".join(
            f"{n} {v:.2f}" for n, v in zip(self.trace.source_names, np.asarray(self.trace.p)[t]))
        z, a = ep.obs[t], ep.act[t]
        lines.append(line(f" step {t} of 0-{self.steps - 1}   source ", (name, self.source_styles[self.group[t]]),
                          (f"   p(z) {p}" if p else ""), f"   speed {ep.speed[t]:.2f} m/s"))
        lines.append(line((" z", HELP), f" lr {z[0]:.2f} cr {z[1]:.2f} rr {z[2]:.2f} ratio {z[3]:.2f} flag {z[4]:g}   ",
                          ("a", HELP), f" ({a[0]:.2f} m/s, {a[1]:+.2f} rad/s)"))
        lines += self._message(cols)
        lines += self._list(list_rows)
        lines += self._help()
        return frame(lines, cols, rows)

    def _map(self, cols: int, rows: int) -> list[Line]:
        ep = self.trace.episode
        canvas, view = self.drawing.canvas(cols, rows)
        xy = ep.pose[:, :2]
        # the path, a few dots between consecutive steps, each dot of its step's source
        n = 4
        frac = np.arange(n) / n
        nxt = np.vstack([xy[1:], xy[-1:]])
        px = (xy[:, None, 0] + frac[None, :] * (nxt[:, 0] - xy[:, 0])[:, None]).ravel()
        py = (xy[:, None, 1] + frac[None, :] * (nxt[:, 1] - xy[:, 1])[:, None]).ravel()
        canvas.dots_by(*view.dots(px, py), np.repeat(self.group, n), self.source_styles)
        cols_, rows_ = view.cells(xy[:, 0], xy[:, 1])
        for s in self.stretches:
            canvas.tint(list(zip(cols_[s.start:s.end], rows_[s.start:s.end])), CONFIRM_BG if s.kind == "confirm" else ADVICE_BG)
        if self.mark is not None:
            lo, hi = sorted((self.mark, self.cursor))
            canvas.tint(list(zip(cols_[lo:hi + 1], rows_[lo:hi + 1])), MARK_BG)
        for k in [*range(self.every, self.steps, self.every), self.steps - 1]:
            label = str(k)
            c, r = int(cols_[k]) + 1, int(rows_[k])
            if canvas.free(c - 1, r, len(label) + 2):
                canvas.text(c, r, label, Style(fg=self.source_styles[self.group[k]].fg, bold=True))
        t = self.cursor
        canvas.glyph(int(cols_[t]), int(rows_[t]), arrow(float(ep.pose[t, 2])), ROBOT)
        return canvas.lines()

    def _message(self, cols: int) -> list[Line]:
        if self.asking_quit:
            n = len(self.stretches)
            return [line((f" quit without applying the {n} marked stretch{'es' if n != 1 else ''}? y quits, "
                          "any other key goes back", ASK)), line()]
        if self.message is None:
            hint = ("press s at a stretch's first step" if self.mark is None else
                    f"start at step {self.mark}: press e at the stretch's last step")
            return [line((f" {hint}", HELP)), line()]
        text, style = self.message
        wrapped = textwrap.wrap(text, cols - 2)[:2]
        return [line((f" {w}", style)) for w in wrapped] + [line()] * (2 - len(wrapped))

    def _list(self, n: int) -> list[Line]:
        head = line((f" stretches ({len(self.stretches)}):", TITLE), ("  Enter applies them, q quits" if self.stretches
                                                                       else "  none yet", HELP))
        if not self.stretches:
            return [head] + [line()] * (n - 1)
        first = 0 if self.selected is None else min(max(0, self.selected - (n - 2)), max(0, len(self.stretches) - (n - 1)))
        out = [head]
        for i in range(first, min(first + n - 1, len(self.stretches))):
            s = self.stretches[i]
            mark = ">" if i == self.selected else " "
            style = Style(bg=CONFIRM_BG if s.kind == "confirm" else ADVICE_BG, reverse=False, bold=i == self.selected)
            out.append(line(f" {mark} {i + 1:2d}  ", (f" {describe(s)} ", style), f"  ({s.end - s.start} steps)"))
        return out + [line()] * (n - len(out))

    def _help(self) -> list[Line]:
        if self.picking is not None:
            start, end = self.picking
            items = [f"{i} {pick_name(*p)}" for i, p in enumerate(PICKS, start=1)]
            return [line((f" steps {start}-{end} ({end - start} steps):", ASK), " " + "  ".join(items[:4])),
                    line(" " + "  ".join(items[4:]), ("  Esc back", HELP))]
        return [line((f" \u2190 \u2192 step   PgUp PgDn \u00b1{self.every}   Home End   s mark start   "
                      "e mark end, then pick", HELP)),
                line((" \u2191 \u2193 select   o operator   x delete   Enter apply   q quit   Esc cancel", HELP))]


def advice_session(screen: Screen, view: AdviceScreen) -> list[Stretch] | None:
    """Run the advice screen on ``screen`` until Enter (the stretches) or q (None)."""
    while True:
        if (size := fits(screen)) is not None:
            screen.draw(view.frame(*size))
        for k in screen.keys(0.1):
            if size is None:
                if k in ("q", "Q"):
                    return None
                continue
            done = view.press(k)
            if done == "apply":
                return list(view.stretches)
            if done == "quit":
                return None
