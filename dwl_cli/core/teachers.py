"""Teachers: the scripted teleoperating teacher and file-supplied demonstrations.

The paper's teacher drives by keyboard: it can only press speed up/down and
turn left/right, each press moving a set-point by a fixed step, and the
recorded action is the current set-points.  :class:`ScriptedTeacher` does the
same from the true state (lateral offset, heading error, curvature ahead,
braking before tight turns), through the reaction delay, perception noise,
press rate and press steps of a :class:`~dwl_cli.core.models.TeacherProfile`.

File-supplied demonstrations:

* a *teleop log* (JSON Lines): an optional header line
  ``{"format": "dwl-teleop", "speed_step": 0.05, "turn_step": 0.05}`` and then
  one line per step, ``{"keys": ["up", "left"]}``, replayed in the simulator;
* *recorded pairs* (JSON Lines ``{"z": [5 numbers], "a": [2 numbers]}`` or CSV
  with the header ``lr,cr,rr,ratio,flag,v_target,omega``), imported as they are.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from dwl_cli.core.models import (
    RobotConfig,
    TeacherProfile,
)
from dwl_cli.core.sim import run_generators, simulate
from dwl_cli.core.spaces import action_bounds, clip_action
from dwl_cli.core.track import Location, Track, wrap_angle
from dwl_cli.core.types import Episode

KEYS = ("up", "down", "left", "right")
_AHEAD = np.linspace(0.0, 1.0, 11)  # fractions of the braking horizon sampled for curvature


def press_interval(profile: TeacherProfile, robot: RobotConfig) -> int:
    """Steps between two key presses on one axis (at least 1)."""
    return max(1, math.ceil(1.0 / (profile.press_rate * robot.dt) - 1e-9))


def press_keys(setpoint: np.ndarray, want: np.ndarray, profile: TeacherProfile, robot: RobotConfig) -> tuple[np.ndarray, np.ndarray]:
    """One round of key presses: each axis moves one press step toward ``want`` if the gap exceeds half a step.

    setpoint, want: (b, 2) float64 (v_target, omega).  Returns the new set-points
    (b, 2), clipped to the action bounds, and the presses (b, 2) in {-1, 0, 1}.
    """
    step = np.array([profile.speed_step, profile.turn_step])
    gap = want - setpoint
    press = np.where(np.abs(gap) > 0.5 * step, np.sign(gap), 0.0)
    low, high = action_bounds(robot)
    return np.clip(setpoint + press * step, low, high), press


class ScriptedTeacher:
    """A keyboard teleoperator for a batch of robots, each with its own generator.

    ``rngs[b]`` drives robot ``b``'s perception noise.  ``keys[b]`` collects the
    keys pressed at each of its steps ("" when none), the teleop log of the run.
    """

    def __init__(self, profile: TeacherProfile, track: Track, robot: RobotConfig, rngs: Sequence[np.random.Generator]):
        self.p, self.track, self.robot, self.rngs = profile, track, robot, list(rngs)
        B = len(self.rngs)
        self.delay = int(round(profile.reaction_delay / robot.dt))
        self.interval = press_interval(profile, robot)
        self.setpoint = np.zeros((B, 2))
        self.seen = np.zeros((B, self.delay + 1, 4))  # ring buffer of (progress, lateral, heading error, v)
        self.keys: list[list[str]] = [[] for _ in range(B)]

    def desired(self, progress: np.ndarray, lateral: np.ndarray, heading_err: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Desired (v_target, omega) of a perceived state; each input (b,) -> (b, 2)."""
        p, r, tr = self.p, self.robot, self.track
        v_top = p.speed_factor * r.v_max
        brake = 0.8 * r.accel
        horizon = v_top**2 / (2 * brake) + p.brake_distance
        ahead = progress[:, None] + horizon * _AHEAD[None, :]
        kappa = np.abs(tr.curvature_at(ahead.ravel())).reshape(ahead.shape)
        v_curve = np.minimum(v_top, p.corner_factor * r.omega_max / np.maximum(kappa, 1e-9))
        dist_to = np.maximum(horizon * _AHEAD[None, :] - p.brake_distance, 0.0)
        v_des = np.min(np.sqrt(v_curve**2 + 2 * brake * dist_to), axis=1)
        k_ff = tr.curvature_at(progress + p.lookahead * np.maximum(v, 0.2))
        omega = k_ff * np.maximum(v, 0.05) - p.heading_gain * heading_err - p.lateral_gain * lateral
        return np.column_stack([v_des, np.clip(omega, -r.omega_max, r.omega_max)])

    def act(self, rows: np.ndarray, t: int, obs: np.ndarray, state: np.ndarray, loc: Location) -> np.ndarray:
        now = np.column_stack([loc.progress, loc.lateral, wrap_angle(state[:, 2] - loc.tangent), state[:, 3]])
        if t == 0:
            self.seen[rows] = now[:, None, :]
        self.seen[rows, t % (self.delay + 1)] = now
        seen = self.seen[rows, (t + 1) % (self.delay + 1)] if self.delay else now
        if self.p.noise > 0:
            eps = np.array([self.rngs[b].standard_normal(2) for b in rows])
            seen = seen.copy()
            seen[:, 1] += self.p.noise * eps[:, 0]
            seen[:, 2] += self.p.noise * eps[:, 1]
        want = self.desired(seen[:, 0], seen[:, 1], seen[:, 2], seen[:, 3])
        sp = self.setpoint[rows]
        pressed = [""] * len(rows)
        if t % self.interval == 0:
            sp, press = press_keys(sp, want, self.p, self.robot)
            self.setpoint[rows] = sp
            names = (("down", "", "up"), ("right", "", "left"))
            pressed = [
                "+".join(k for k in (names[0][int(pv) + 1], names[1][int(pw) + 1]) if k) for pv, pw in press
            ]
        for b, k in zip(rows, pressed):
            self.keys[b].append(k)
        return sp.copy()


class ReplayTeleop:
    """Replays a teleop key log: each step's keys move the set-points; after the log ends they are held."""

    def __init__(self, keys: Sequence[Sequence[str]], speed_step: float, turn_step: float, robot: RobotConfig):
        self.keys, self.robot = keys, robot
        self.step = np.array([speed_step, turn_step])
        self.setpoint = np.zeros(2)

    def act(self, rows: np.ndarray, t: int, obs: np.ndarray, state: np.ndarray, loc: Location) -> np.ndarray:
        if t < len(self.keys):
            for k in self.keys[t]:
                axis, sign = {"up": (0, 1), "down": (0, -1), "left": (1, 1), "right": (1, -1)}[k]
                self.setpoint[axis] += sign * self.step[axis]
            self.setpoint = clip_action(self.setpoint, self.robot)
        return np.tile(self.setpoint, (len(rows), 1))


@dataclass(frozen=True)
class Demonstration:
    """One demonstration run: the episode, its generator index and its key log."""

    episode: Episode
    run_index: int
    keys: tuple[str, ...]


def demonstrate_scripted(
    profile: TeacherProfile, track: Track, robot: RobotConfig, seed: int, run_indices: Sequence[int]
) -> list[Demonstration]:
    """Run the scripted teacher once per run index, all stepped together as one batch."""
    gens = [run_generators(seed, i) for i in run_indices]
    teacher = ScriptedTeacher(profile, track, robot, [g[1] for g in gens])
    episodes = simulate(track, robot, teacher, [g[0] for g in gens])
    return [Demonstration(e, i, tuple(k[: e.steps])) for e, i, k in zip(episodes, run_indices, teacher.keys)]


# ---------------------------------------------------------------- files
@dataclass(frozen=True)
class TeleopLog:
    """A parsed teleop log: per-step key lists and the press steps."""

    keys: tuple[tuple[str, ...], ...]
    speed_step: float
    turn_step: float


def replay_teleop(log: TeleopLog, track: Track, robot: RobotConfig, seed: int, run_index: int) -> Demonstration:
    """Replay a teleop log in the simulator with run ``run_index``'s noise."""
    noise, _ = run_generators(seed, run_index)
    ep = simulate(track, robot, ReplayTeleop(log.keys, log.speed_step, log.turn_step, robot), [noise])[0]
    flat = tuple("+".join(k) for k in log.keys[: ep.steps])
    return Demonstration(ep, run_index, flat + ("",) * (ep.steps - len(flat)))


