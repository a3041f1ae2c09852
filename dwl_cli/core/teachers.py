"""Teachers: the scripted teleoperating teacher and file-supplied demonstrations.

The paper's teacher drives by keyboard: it can only press speed up/down and
turn left/right, each press moving a set-point by a fixed step, and the
recorded action is the current set-points.  :class:`ScriptedTeacher` does the
same from the true state (lateral offset, heading error, curvature ahead,
braking before tight turns), through the reaction delay, perception noise,
press rate and press steps of a :class:`~dwl_cli.core.models.TeacherProfile`;
it plans its turn rate within reach of the turns ahead (issue 13, see
:meth:`ScriptedTeacher.desired`).

File-supplied demonstrations:

* a *teleop log* (JSON Lines): an optional header line
  ``{"format": "dwl-teleop", "speed_step": 0.05, "turn_step": 0.05}`` and then
  one line per step, ``{"keys": ["up", "left"]}``, replayed in the simulator
  (:class:`ReplayTeleop`; :class:`LiveTeleop` writes one as a person drives);
* *recorded pairs* (JSON Lines ``{"z": [5 numbers], "a": [2 numbers]}`` or CSV
  with the header ``lr,cr,rr,ratio,flag,v_target,omega``), imported as they are.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, Sequence

import numpy as np

from dwl_cli.core.models import (
    RobotConfig,
    TeacherProfile,
)
from dwl_cli.core.sim import run_generators, simulate
from dwl_cli.core.spaces import action_bounds, clip_action
from dwl_cli.core.track import Location, Track, wrap_angle
from dwl_cli.core.types import Episode

KEYS = ("up", "down", "left", "right", "stop")
"""The keys of a teleop log.  Each press of up / down moves the speed set-point by ``speed_step``, of
left / right the turn set-point by ``turn_step``; ``stop`` sets both to 0 (the keyboard teacher's space
bar).  A step's keys act in order, and the set-points are then clipped to the action bounds once."""
_PRESS = {"up": (0, 1.0), "down": (0, -1.0), "left": (1, 1.0), "right": (1, -1.0)}
_AHEAD = np.linspace(0.0, 1.0, 11)  # fractions of the braking horizon sampled for curvature
_PREVIEW = np.linspace(0.0, 1.0, 21)[1:]  # fractions (1/20 .. 1) of one full turn-rate slew's time, sampled ahead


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
        """Desired (v_target, omega) of a perceived state; each input (b,) -> (b, 2).

        The perceived state is ``reaction_delay`` old, so the teacher looks ahead from where the
        robot is now, ``now`` = perceived progress + delay x speed, for its braking and its turn
        feed-forward alike.  Its speed: the slowest of the curve speeds ahead, each raised by what
        braking can shed before it.  Its turn rate: the feed-forward of :meth:`feed_forward` plus
        the heading and lateral corrections.
        """
        p, r, tr = self.p, self.robot, self.track
        v_top = p.speed_factor * r.v_max
        brake = 0.8 * r.accel
        now = progress + self.delay * r.dt * np.maximum(v, 0.0)
        horizon = v_top**2 / (2 * brake) + p.brake_distance
        ahead = now[:, None] + horizon * _AHEAD[None, :]
        kappa = np.abs(tr.curvature_at(ahead.ravel())).reshape(ahead.shape)
        v_curve = np.minimum(v_top, p.corner_factor * r.omega_max / np.maximum(kappa, 1e-9))
        dist_to = np.maximum(horizon * _AHEAD[None, :] - p.brake_distance, 0.0)
        v_des = np.min(np.sqrt(v_curve**2 + 2 * brake * dist_to), axis=1)
        omega = self.feed_forward(now, np.maximum(v, 0.05)) - p.heading_gain * heading_err - p.lateral_gain * lateral
        return np.column_stack([v_des, np.clip(omega, -r.omega_max, r.omega_max)])

    def feed_forward(self, now: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The feed-forward turn rate (b,) at true progress ``now`` (b,) and speed ``v`` (b,), > 0.

        The turn rate the track asks for at progress s is w_req(s) = curvature(s) x v.  The
        teacher's set-point moves at most ``slew`` = turn_step / press interval (rad/s per
        second), so a change of curvature cannot be met when the robot gets there; the teacher
        plans its turn rate as it plans its speed.  Its wish, the turn rate ``lookahead`` seconds
        ahead, is kept within reach of every upcoming requirement: for the point t seconds ahead,
        |omega - w_req| <= 2 slew t, i.e. the set-point is at least half-way there when the robot
        arrives.  The points are sampled every 1/20 of T = omega_max / slew up to T.  When the
        bounds contradict each other (a reversal of the curvature closer than the slew allows)
        it takes the middle of the tightest lower and upper bound: about zero one sample (T/20)
        before a symmetric reversal.  Without a change of curvature within v T the wish is unchanged.

        Issue 13, the defect this fixes: the novice (slew 0.08 x 6 = 0.48 rad/s^2, 0.3 s late)
        steered into the curvature at perceived progress + 0.3 s x v, i.e. about where the robot
        already was, so it began to reverse its turn only at the chicane's S-bend reversal, needed
        2 s to swing from -0.48 to +0.48 rad/s and left the track just after it (it completed
        0/10 chicane demonstrations of seeds 100-109); its braking had the same stale position.
        The fix was chosen on seeds 0-9 of the paper track (novice: 9/10 -> 10/10 completed, mean
        |lateral| 0.052 -> 0.014 m; expert's speed unchanged) and the diagnosis of one chicane
        demonstration (seed 1), with the profiles unchanged.  The study's version also bounded
        the turn rate at t = 0 (|omega - w_req(now)| <= 0), which pins the wish to w_req(now) and
        leaves ``lookahead`` without effect; sampling from T/20 keeps it (on those seeds every
        profile's mean |lateral| is smaller than with the study's version, and sloppy completes
        8/10, not 7/10).
        """
        p, r, tr = self.p, self.robot, self.track
        slew = p.turn_step / (self.interval * r.dt)
        t = (r.omega_max / slew) * _PREVIEW  # (k,) seconds ahead
        s = now[:, None] + v[:, None] * t[None, :]
        w_req = tr.curvature_at(s.ravel()).reshape(s.shape) * v[:, None]
        band = 2.0 * slew * t[None, :]
        lo, hi = np.max(w_req - band, axis=1), np.min(w_req + band, axis=1)
        wish = tr.curvature_at(now + p.lookahead * np.maximum(v, 0.2)) * v
        return np.where(lo <= hi, np.clip(wish, lo, hi), 0.5 * (lo + hi))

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
    """Replays a teleop key log: each step's keys move the set-points (:data:`KEYS`); after the log ends
    they are held."""

    def __init__(self, keys: Sequence[Sequence[str]], speed_step: float, turn_step: float, robot: RobotConfig):
        self.keys, self.robot = keys, robot
        self.step = np.array([speed_step, turn_step])
        self.setpoint = np.zeros(2)

    def act(self, rows: np.ndarray, t: int, obs: np.ndarray, state: np.ndarray, loc: Location) -> np.ndarray:
        if t < len(self.keys):
            for k in self.keys[t]:
                if k == "stop":
                    self.setpoint[:] = 0.0
                    continue
                axis, sign = _PRESS[k]
                self.setpoint[axis] += sign * self.step[axis]
            self.setpoint = clip_action(self.setpoint, self.robot)
        return np.tile(self.setpoint, (len(rows), 1))


class KeysAt(Protocol):
    """Where a live drive's keys come from: called once before each step of one robot."""

    def __call__(self, t: int, obs: np.ndarray, state: np.ndarray, progress: float, setpoint: np.ndarray) -> Sequence[str]:
        """The keys (of :data:`KEYS`) that take effect at step ``t``, seen z_t (5,), true state (4,), progress
        (m) and the set-points (2,) before the step; may block (a person's time) or raise (an abort)."""
        ...


class LiveTeleop(ReplayTeleop):
    """A teleop log written as it is driven (one robot): before step t, ``keys_at`` gives step t's keys,
    appended to :attr:`keys`, and the step is driven exactly as :class:`ReplayTeleop` drives that log.

    So the log replayed (:func:`replay_teleop`, the same run's noise) gives the same run, bit for bit,
    whenever and however fast the keys came: each key is stamped with the step it took effect at.
    """

    def __init__(self, keys_at: KeysAt, speed_step: float, turn_step: float, robot: RobotConfig):
        super().__init__([], speed_step, turn_step, robot)
        self.keys_at = keys_at

    def act(self, rows: np.ndarray, t: int, obs: np.ndarray, state: np.ndarray, loc: Location) -> np.ndarray:
        pressed = tuple(self.keys_at(t, obs[0], state[0], float(loc.progress[0]), self.setpoint.copy()))
        if any(k not in KEYS for k in pressed):
            raise ValueError(f"keys_at gave {pressed!r}; expected keys of {KEYS}")
        self.keys.append(pressed)
        return super().act(rows, t, obs, state, loc)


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
    return Demonstration(ep, run_index, _flat_keys(log.keys, ep.steps))


def drive_teleop(keys_at: KeysAt, speed_step: float, turn_step: float, track: Track, robot: RobotConfig, seed: int,
                 run_index: int) -> tuple[Demonstration, TeleopLog]:
    """A live drive with run ``run_index``'s noise (:class:`LiveTeleop`): the demonstration and its key log,
    one line per step, which :func:`replay_teleop` (same seed and run index) turns into the same run."""
    noise, _ = run_generators(seed, run_index)
    driver = LiveTeleop(keys_at, speed_step, turn_step, robot)
    ep = simulate(track, robot, driver, [noise])[0]
    log = TeleopLog(tuple(driver.keys), speed_step, turn_step)
    return Demonstration(ep, run_index, _flat_keys(log.keys, ep.steps)), log


def _flat_keys(keys: Sequence[Sequence[str]], steps: int) -> tuple[str, ...]:
    """A run's stored key log, (steps,) strings: each step's keys joined by '+' ('' for none, and after the log)."""
    flat = tuple("+".join(k) for k in keys[:steps])
    return flat + ("",) * (steps - len(flat))


