"""The keyboard teacher's session (`dwl demonstrate --teacher keyboard`): a person drives live in the terminal.

Arrow keys move the set-points (:data:`dwl_cli.core.teachers.KEYS`), space stops, q aborts; the simulation
runs at ``pace`` x real time.  Each key is logged with the step it acted at, so the key log replays as
the same run.  :class:`DriveScreen` draws the frames (pure); :func:`drive` runs it on the terminal.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dwl_cli.app.screens import (
    ASK,
    BAD,
    GOOD,
    HELP,
    MIN_COLS,
    MIN_ROWS,
    ROBOT,
    TITLE,
    TrackDrawing,
    fits,
    terminal_for,
    too_small,
)
from dwl_cli.core.models import RobotConfig
from dwl_cli.core.teachers import Demonstration, TeleopLog, drive_teleop
from dwl_cli.core.track import Track
from dwl_cli.core.types import Episode
from dwl_cli.errors import Aborted, InputError
from dwl_cli.ui.colours import source_colours
from dwl_cli.ui.screen import Line, Style, arrow, bar, frame, line
from dwl_cli.ui.terminal import Screen

MAX_PACE = 1000.0
KEYMAP = {"up": "up", "down": "down", "left": "left", "right": "right", "space": "stop"}
"""Terminal key -> teleop key; ``q`` aborts; other keys are ignored."""
QUIT = ("q", "Q")

RAY = Style(fg="#d7af00")
OUTCOME_WORDS = {"success": "success", "out_of_bounds": "out of bounds", "time_limit": "time limit reached"}


def check_pace(pace: float) -> float:
    """``--pace``: simulated seconds per second of the wall clock, in (0, :data:`MAX_PACE`]."""
    if not (isinstance(pace, (int, float)) and math.isfinite(pace) and 0 < pace <= MAX_PACE):
        raise InputError(f"--pace: expected a number in (0, {MAX_PACE:g}] (1 is real time, 0.5 half speed), got {pace}.")
    return float(pace)


# ---------------------------------------------------------------- the drive's screen
@dataclass
class DriveScreen:
    """The drive's state and its frames (pure): ``observe`` before each step, ``finish`` at the end (the frame
    then asks whether to keep the run); ``waiting`` until the first key."""

    track: Track
    robot: RobotConfig
    speed_step: float
    turn_step: float
    title: str
    source: str = "T"
    t: int = 0
    obs: np.ndarray = field(default_factory=lambda: np.zeros(5))
    state: np.ndarray = field(default_factory=lambda: np.zeros(4))
    progress: float = 0.0
    setpoint: np.ndarray = field(default_factory=lambda: np.zeros(2))
    trail: list[tuple[float, float]] = field(default_factory=list)
    episode: Episode | None = None
    waiting: bool = True

    def __post_init__(self) -> None:
        self.drawing = TrackDrawing(self.track)
        self.trail_style = Style(fg=source_colours([self.source])[self.source])

    def observe(self, t: int, obs: np.ndarray, state: np.ndarray, progress: float, setpoint: np.ndarray) -> None:
        self.t, self.obs, self.state, self.progress, self.setpoint = t, obs, state, progress, setpoint
        self.trail.append((float(state[0]), float(state[1])))

    def finish(self, episode: Episode) -> None:
        self.episode = episode

    def frame(self, cols: int, rows: int) -> list[Line]:
        """The frame for a ``cols`` x ``rows`` terminal (at least :data:`MIN_COLS` x :data:`MIN_ROWS`)."""
        if cols < MIN_COLS or rows < MIN_ROWS:
            return too_small(cols, rows)
        r = self.robot
        canvas, view = self.drawing.canvas(cols, rows - 6)
        if self.trail:
            xy = np.array(self.trail)
            canvas.polyline(*view.dots(xy[:, 0], xy[:, 1]), self.trail_style)
        x, y, heading, v = (float(a) for a in self.state)
        if self.episode is None:
            for ang, rng in zip(r.sensor_angles_deg, self.obs[:3]):
                a = heading + math.radians(ang)
                s = np.linspace(0.0, float(rng), 64)
                canvas.dots(*view.dots(x + s * math.cos(a), y + s * math.sin(a)), RAY)
        col, row = view.cell(x, y)
        canvas.glyph(col, row, arrow(heading), ROBOT)
        seconds = self.t * r.dt
        vt, om = (float(a) for a in self.setpoint)
        gauge = max(10, (cols - 60) // 2)
        lines = [
            line((f" {self.title}", TITLE)),
            *canvas.lines(),
            line(f" time {seconds:6.2f} / {r.time_limit:g} s   step {self.t:5d}   progress {self.progress:5.2f} / "
                 f"{self.track.length:.2f} m   speed {v:4.2f} m/s"),
            line(f" v_target [{bar(vt, 0.0, r.v_max, gauge)}] {vt:4.2f} m/s    "
                 f"turn [{bar(om, -r.omega_max, r.omega_max, gauge + 1, centre=True)}] {om:+5.2f} rad/s"),
            line((" rays", HELP), f"  left {self.obs[0]:4.2f} m   centre {self.obs[1]:4.2f} m   right {self.obs[2]:4.2f} m",
                 ("   (as the robot sees them)", HELP)),
            *self._bottom(),
        ]
        return frame(lines, cols, rows)

    def _bottom(self) -> list[Line]:
        ep = self.episode
        if ep is not None:
            seconds = ep.steps * self.robot.dt
            return [line((f" {OUTCOME_WORDS[ep.outcome]}:", GOOD if ep.outcome == "success" else BAD),
                         f" {ep.distance:.2f} of {self.track.length:.2f} m in {seconds:.1f} s, mean speed "
                         f"{ep.mean_speed:.2f} m/s, reward {ep.reward:.3f}"),
                    line((" Keep this demonstration?", ASK), "  y: store it (and write its key log)   n: discard it")]
        keys = line((f" \u2191 \u2193 speed \u00b1{self.speed_step:g} m/s   \u2190 \u2192 turn \u00b1{self.turn_step:g} rad/s   "
                     "space stop   q abort", HELP))
        return [keys, line((" press an arrow key to start", ASK)) if self.waiting else line((" driving", GOOD))]


# ---------------------------------------------------------------- the session
class Pacer:
    """Each step's wall-clock deadline, one every dt / pace s; a session that falls behind restarts from now."""

    def __init__(self, dt: float, pace: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.period, self.clock = dt / pace, clock
        self.deadline: float | None = None

    def next(self) -> float:
        now = self.clock()
        if self.deadline is None or now > self.deadline + 5 * self.period:
            self.deadline = now + self.period
        else:
            self.deadline += self.period
        return self.deadline

    def rebase(self) -> None:
        self.deadline = None


def drive_session(screen: Screen, view: DriveScreen, track: Track, robot: RobotConfig, seed: int, run_index: int,
                  pace: float, clock: Callable[[], float] = time.monotonic) -> tuple[Demonstration, TeleopLog] | None:
    """Run ``run_index`` driven on ``screen`` from the first key: (demonstration, key log) if kept, else None;
    ``q`` raises :class:`~dwl_cli.errors.Aborted`."""
    pacer = Pacer(robot.dt, pace, clock)
    frame_gap = 1.0 / 30  # at most 30 frames a second of the wall clock, whatever the pace
    last_draw = -math.inf

    def read(t: int, timeout: float, pressed: list[str]) -> None:
        for k in screen.keys(timeout):
            if k in QUIT:
                raise Aborted(f"demonstration aborted with q at step {t}; nothing was stored.")
            if k in KEYMAP:
                pressed.append(KEYMAP[k])

    def fitting() -> tuple[int, int] | None:
        """The window's size, or None (too small: said, and the run waits)."""
        if (size := fits(screen)) is None:
            pacer.rebase()
        return size

    def keys_at(t: int, obs: np.ndarray, state: np.ndarray, progress: float, setpoint: np.ndarray) -> list[str]:
        nonlocal last_draw
        view.observe(t, obs, state, progress, setpoint)
        pressed: list[str] = []
        while view.waiting:  # before step 0: until the first drive key
            if (size := fitting()) is not None:
                screen.draw(view.frame(*size))
            read(t, 0.1, pressed)
            view.waiting = not pressed
        deadline, drawn = pacer.next(), False
        while True:
            if (size := fitting()) is None:
                read(t, 0.1, pressed)
                deadline = pacer.next()
                continue
            now = clock()
            if not drawn and now - last_draw >= frame_gap:
                screen.draw(view.frame(*size))
                last_draw, drawn = now, True
            read(t, max(0.0, min(deadline - clock(), 0.05)), pressed)  # at least one look a step, however fast
            if clock() >= deadline:
                return pressed

    demo, log = drive_teleop(keys_at, view.speed_step, view.turn_step, track, robot, seed, run_index)
    view.finish(demo.episode)
    while True:
        if (size := fitting()) is not None:
            screen.draw(view.frame(*size))
        for k in screen.keys(0.1):
            if k in ("y", "Y"):
                return demo, log
            if k in ("n", "N", *QUIT):
                return None


def drive(view: DriveScreen, seed: int, run_index: int, pace: float) -> tuple[Demonstration, TeleopLog] | None:
    """:func:`drive_session` of ``view`` on the terminal of standard input (refused without one, or a small one)."""
    term = terminal_for("--teacher keyboard", "Scripts replay a teleop key log instead: dwl demonstrate --teacher-file PATH.")
    with term:
        return drive_session(term, view, view.track, view.robot, seed, run_index, pace)


def default_log(store_path: Path, run_id: int) -> Path:
    """Run ``run_id``'s key log without ``--log``: ``<store>-run<ID>.teleop.jsonl`` beside the store."""
    p = Path(store_path)
    return p.with_name(f"{p.stem}-run{run_id}.teleop.jsonl")
