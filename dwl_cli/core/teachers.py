"""Keyboard teachers, as the paper's: a press moves a set-point (the recorded action) by a fixed step.
:class:`ScriptedTeacher` presses as a :class:`~dwl_cli.core.models.TeacherProfile` does,
:class:`ReplayTeleop` replays a teleop key log, :class:`LiveTeleop` records one as a person drives."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any, Protocol, Sequence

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
"""A teleop log's keys: up / down move the speed set-point by ``speed_step``, left / right the turn set-point
by ``turn_step``, stop sets both to 0; a step's keys act in order, then the set-points are clipped once."""
_PRESS = {"up": (0, 1.0), "down": (0, -1.0), "left": (1, 1.0), "right": (1, -1.0)}
_AHEAD = np.linspace(0.0, 1.0, 11)  # fractions of the braking horizon sampled for curvature
_PREVIEW = np.linspace(0.0, 1.0, 21)[1:]  # fractions (1/20 .. 1) of one full turn-rate slew's time, sampled ahead


def press_interval(profile: TeacherProfile, robot: RobotConfig) -> int:
    """Steps between two key presses on one axis (at least 1)."""
    return max(1, math.ceil(1.0 / (profile.press_rate * robot.dt) - 1e-9))


def press_keys(setpoint: np.ndarray, want: np.ndarray, profile: TeacherProfile, robot: RobotConfig) -> tuple[np.ndarray, np.ndarray]:
    """One press per axis toward ``want`` (b, 2) past half a step: the set-points (b, 2), presses in {-1, 0, 1}."""
    step = np.array([profile.speed_step, profile.turn_step])
    gap = want - setpoint
    press = np.where(np.abs(gap) > 0.5 * step, np.sign(gap), 0.0)
    low, high = action_bounds(robot)
    return np.clip(setpoint + press * step, low, high), press


class ScriptedTeacher:
    """A batch of teleoperators: ``rngs[b]`` is robot b's perception noise, ``keys[b]`` its keys per step."""

    def __init__(self, profile: TeacherProfile, track: Track, robot: RobotConfig, rngs: Sequence[np.random.Generator]):
        self.p, self.track, self.robot, self.rngs = profile, track, robot, list(rngs)
        B = len(self.rngs)
        self.delay = int(round(profile.reaction_delay / robot.dt))
        self.interval = press_interval(profile, robot)
        self.setpoint = np.zeros((B, 2))
        self.seen = np.zeros((B, self.delay + 1, 4))  # ring buffer of (progress, lateral, heading error, v)
        self._keys: list[list[str]] = [[] for _ in range(B)]
        self._press: np.ndarray | None = None  # (steps, B, 2) int8: the compiled loop's presses, until keys is read
        self._eps = np.zeros((B, self.chunk if profile.noise > 0 else 1, 2))  # perception noise, if any
        self._steps = np.zeros(B, dtype=np.int64)

    @property
    def keys(self) -> list[list[str]]:
        """Per robot, the keys pressed at each of its steps."""
        if self._press is not None:
            names = (("down", "", "up"), ("right", "", "left"))
            for b, k in enumerate(self._steps):
                self._keys[b] += ["+".join(n for n in (names[0][pv + 1], names[1][pw + 1]) if n)
                                  for pv, pw in self._press[len(self._keys[b]) : k, b].tolist()]
        return self._keys

    def compiled_parts(self) -> list[tuple[int, ScriptedTeacher]]:
        """The drivers of the compiled episode (:func:`dwl_cli.core.sim.simulate`): this one, from row 0."""
        return [(0, self)]

    @property
    def size(self) -> int:
        return len(self.rngs)

    trusted = False
    chunk = 256
    """The compiled loop draws each robot's perception noise this many steps at a time (the same numbers)."""

    def begin_chunk(self, rows: np.ndarray, t: int) -> None:
        """At step t (a multiple of the chunk): robots ``rows`` (b,)' next perception noise, room for the steps."""
        if self.p.noise > 0:
            for b in rows:
                self._eps[b] = self.rngs[b].standard_normal((self.chunk, 2))
        if self._press is None:
            self._press = np.zeros((self.chunk, len(self.rngs), 2), dtype=np.int8)
        while t + self.chunk > len(self._press):
            self._press = np.concatenate([self._press, np.zeros_like(self._press)])

    def advance(self, sim: Any, first: int, rows: tuple[int, int], t0: int, t1: int) -> None:
        """Steps t0..t1-1 of the running robots of simulator rows ``rows`` (b0, b1), in one compiled loop."""
        from dwl_cli.core import jit  # lazy: start-up time (numba)

        jit.teach(sim.state, sim.noise, sim.steps, sim.code, sim.prog, sim.lat, sim.tan, sim.rec, sim.col,
                  sim.rec_t0, sim.robot, sim.rad, sim.seg, sim.arc, sim.table, *self._compiled_numbers, self.seen,
                  self._eps, self.setpoint, self._press, first, rows[0], rows[1], t0, t1)
        self._steps[rows[0] - first : rows[1] - first] = sim.steps[rows[0] : rows[1]]

    @functools.cached_property
    def _compiled_numbers(self) -> tuple[np.ndarray, ...]:
        """``jit.teach``'s k (14,), ahead (11,), preview (20,), band (20,) and curv (4, P), as :meth:`desired`
        and :meth:`feed_forward` compute them."""
        p, r, tr = self.p, self.robot, self.track
        brake = 0.8 * r.accel
        v_top = p.speed_factor * r.v_max
        horizon = v_top**2 / (2 * brake) + p.brake_distance
        slew = p.turn_step / (self.interval * r.dt)
        preview = (r.omega_max / slew) * _PREVIEW
        k = np.array([v_top, 2 * brake, self.delay * r.dt, p.brake_distance, p.corner_factor * r.omega_max,
                      r.omega_max, p.heading_gain, p.lateral_gain, p.lookahead, p.noise, p.speed_step, p.turn_step,
                      self.delay, self.interval])
        curv = np.array([tr.s0, tr.is_arc, tr.sign, np.where(tr.is_arc, tr.radius, 1.0)], dtype=float)
        return k, horizon * _AHEAD, preview, 2.0 * slew * preview, curv

    def desired(self, progress: np.ndarray, lateral: np.ndarray, heading_err: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Desired (v_target, omega) (b, 2) of a perceived state (b,) each, looking ahead from progress + delay x v."""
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
        """The turn rate (b,) ``lookahead`` ahead of ``now``, within 2 slew t of each curvature x ``v`` t s ahead
        (t = T/20 .. T, T = omega_max / slew); the bounds' middle where they contradict."""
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
            self._keys[b].append(k)
        return sp.copy()


class ReplayTeleop:
    """Replays a teleop key log (:data:`KEYS`); after its end the set-points are held."""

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
    """Step t's keys (of :data:`KEYS`) from z_t (5,), state (4,), progress (m), set-points (2,); may block."""

    def __call__(self, t: int, obs: np.ndarray, state: np.ndarray, progress: float, setpoint: np.ndarray) -> Sequence[str]:
        ...


class LiveTeleop(ReplayTeleop):
    """A teleop log written as one robot is driven by ``keys_at``; it replays as the same run, bit for bit."""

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
    """One demonstration run: its episode, run index and key log."""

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
    """A live drive with run ``run_index``'s noise (:class:`LiveTeleop`): the demonstration and its key log."""
    noise, _ = run_generators(seed, run_index)
    driver = LiveTeleop(keys_at, speed_step, turn_step, robot)
    ep = simulate(track, robot, driver, [noise])[0]
    log = TeleopLog(tuple(driver.keys), speed_step, turn_step)
    return Demonstration(ep, run_index, _flat_keys(log.keys, ep.steps)), log


def _flat_keys(keys: Sequence[Sequence[str]], steps: int) -> tuple[str, ...]:
    flat = tuple("+".join(k) for k in keys[:steps])
    return flat + ("",) * (steps - len(flat))


