"""The racetrack simulator, batched over B robots (numbers: :class:`~dwl_cli.core.models.RobotConfig`).

* State ``(x, y, heading, v)``; action ``(v_target, omega)`` clipped to ``[0, v_max] x [-omega_max, omega_max]``.
* Step of ``dt``: v moves toward v_target by at most ``accel dt``; executed speed
  ``max(v (1 + speed_noise n1), 0)``; heading += ``omega dt (1 + turn_noise n2)``, moving along the
  mean of the old and new heading.
* Observation ``(lr, cr, rr, clip(lr / rr, 0, ratio_max), flag)``: three rays at ``sensor_angles_deg``
  times ``1 + sensor_noise n``, clipped to ``[0, max_range]``; flag 1 if the centre ray hits the
  left border first, 0 the right, 0.5 nothing in range.
* End: success at the track's length; out of bounds beyond half the width; else the time limit.
* Reward: 0.5 distance/length + 0.5 mean_speed/v_max."""

from __future__ import annotations

import functools
import itertools
import time
from dataclasses import dataclass
from typing import Protocol, Sequence

import numpy as np

from dwl_cli import cancel
from dwl_cli.core.models import RobotConfig
from dwl_cli.core.progress import Progress
from dwl_cli.core.track import Location, Track
from dwl_cli.core.types import Episode, Outcome

NOISE_PER_STEP = 5  # speed, turn, three sensors
_LOCATION_FIELDS = ("progress", "lateral", "offset", "tangent", "piece")
CHUNK = 256
SIM_STREAM, DRIVER_STREAM = 0, 1
STORE_RUNS, EVALUATION_RUNS, RELEARN_RUNS, BENCHMARK_RUNS, WEIGHING_RUNS = 0, 1, 2, 3, 4
PROGRESS_STEPS = 30
"""How often (in steps: one simulated second) :func:`simulate` reports its progress, if asked."""
MAX_RUNS = 10_000
"""The most runs (or repeats, or seeds) one command executes: a batch's arrays grow with it (bigger: shards)."""


def run_generators(seed: int, run_index: int, namespace: int = 0) -> tuple[np.random.Generator, np.random.Generator]:
    """A run's (simulator noise, driver) generators, ``SeedSequence(seed, spawn_key=(namespace, run_index,
    stream))``; namespaces: store 0, evaluation 1, relearning 2, benchmark 3, weighting methods 4."""
    cancel.check()  # made per run, tens of thousands at a time: a Ctrl-C stops here too
    return tuple(  # type: ignore[return-value]
        np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(namespace, run_index, k))))
        for k in (SIM_STREAM, DRIVER_STREAM)
    )


@dataclass(frozen=True)
class StepResult:
    """One step of b robots: next state (b, 4), executed action (b, 2), v_exec (b,), loc, won and lost (b,) bool."""

    state: np.ndarray
    action: np.ndarray
    v_exec: np.ndarray
    loc: Location
    won: np.ndarray
    lost: np.ndarray


def step(track: Track, robot: RobotConfig, state: np.ndarray, action: np.ndarray, noise: np.ndarray) -> StepResult:
    """The simulator's one step: state (b, 4), action (b, 2) (clipped here), noise (b, 2) -> :class:`StepResult`."""
    from dwl_cli.core import jit  # lazy: start-up time (numba)

    state = np.ascontiguousarray(state, dtype=float)
    B = state.shape[0]
    s2, a = np.empty((B, 4)), np.empty((B, 2))
    f = np.empty((5, B))
    piece = np.empty(B, dtype=np.int64)
    won, lost = np.empty(B, dtype=bool), np.empty(B, dtype=bool)
    jit.step(state, np.ascontiguousarray(action, dtype=float), np.ascontiguousarray(noise, dtype=float),
             float(robot.v_max), float(robot.omega_max), float(robot.dt), float(robot.accel), float(robot.speed_noise), float(robot.turn_noise),
             track._piece_table, track.length, track.half_width, s2, a, f[0], f[1], f[2], f[3], f[4], piece, won, lost)
    return StepResult(s2, a, f[0], Location(f[1], f[2], f[3], f[4], piece), won, lost)


def observe(track: Track, robot: RobotConfig, state: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """The 5-D observation of a batch: state (B, 4), noise (B, 3) standard normals -> z (B, 5)."""
    from dwl_cli.core import jit  # lazy: start-up time (numba)

    z = np.empty((state.shape[0], 5))
    jit.observe(np.ascontiguousarray(state, dtype=float), np.ascontiguousarray(noise, dtype=float),
                _sensor_radians(robot.sensor_angles_deg), track._seg_table, track._arc_table, float(robot.max_range),
                float(robot.sensor_noise), float(robot.ratio_max), z)
    return z


@functools.lru_cache(maxsize=16)
def _sensor_radians(degrees: tuple[float, ...]) -> np.ndarray:
    out = np.radians(np.asarray(degrees))
    out.setflags(write=False)
    return out


def reward(distance: float, mean_speed: float, length: float, v_max: float) -> float:
    """r = 0.5 distance/length + 0.5 mean_speed/v_max, in [0, 1]."""
    return float(rewards(np.float64(distance), np.float64(mean_speed), length, v_max))


def rewards(distance: np.ndarray, mean_speed: np.ndarray, length: float, v_max: float) -> np.ndarray:
    return 0.5 * np.minimum(distance / length, 1.0) + 0.5 * np.minimum(mean_speed / v_max, 1.0)


def rewards_so_far(progress: np.ndarray, speed: np.ndarray, length: float, v_max: float) -> np.ndarray:
    """R_t (k,): the reward had the run ended after step t, from progress (k,) and speed (k,)."""
    steps = np.arange(1, len(speed) + 1)
    return rewards(np.minimum(progress, length), np.cumsum(speed) / steps, length, v_max)


class Driver(Protocol):
    """Chooses the actions of the active robots of a batch at each step."""

    def act(self, rows: np.ndarray, t: int, obs: np.ndarray, state: np.ndarray, loc: Location) -> np.ndarray:
        """rows: (b,) int batch indices of the active robots; obs (b, 5); state (b, 4) -> actions (b, 2)."""
        ...


def start_state(track: Track, n: int) -> np.ndarray:
    """n robots at the track's start pose, at rest: (n, 4) float64."""
    s = track.config.start
    return np.tile([s.x, s.y, np.radians(s.heading_deg), 0.0], (n, 1)).astype(float)


def start_states(track: Track, robot: RobotConfig, noise_rngs: Sequence[np.random.Generator]) -> np.ndarray:
    """The start states (B, 4) of B robots, each perturbed by its own generator's first draws (if set)."""
    state = start_state(track, len(noise_rngs))
    if robot.start_lateral_std > 0 or robot.start_heading_std_deg > 0:
        for b, rng in enumerate(noise_rngs):
            side, turn = rng.standard_normal(2)
            h = state[b, 2]
            state[b, 0] -= np.sin(h) * robot.start_lateral_std * side
            state[b, 1] += np.cos(h) * robot.start_lateral_std * side
            state[b, 2] += np.radians(robot.start_heading_std_deg) * turn
    return state


def draw_noise(rng: np.random.Generator) -> np.ndarray:
    """The next chunk of one robot's noise: (CHUNK, NOISE_PER_STEP) standard normals, one row a step."""
    return rng.standard_normal((CHUNK, NOISE_PER_STEP))


_RECORD = ((0, 5), (5, 7), (7, 10), (10, 11), (11, 12))
"""Where each of an episode's arrays (obs, act, pose, speed, progress) lies in a row of the recording."""


def simulate(
    track: Track,
    robot: RobotConfig,
    driver: Driver,
    noise_rngs: Sequence[np.random.Generator],
    max_steps: int | None = None,
    progress: Progress | None = None,
) -> list[Episode]:
    """Run B = ``len(noise_rngs)`` robots from the start until each ends; robot b draws its noise from
    ``noise_rngs[b]`` only.  ``progress(done, B)`` is called every :data:`PROGRESS_STEPS` steps.  A driver
    with ``compiled_parts()`` (:class:`~dwl_cli.core.policy.DwlDriver`, the scripted teacher) runs whole
    stretches of steps in one compiled loop; any other is asked for each step's actions."""
    T = robot.max_steps if max_steps is None else int(max_steps)
    if hasattr(driver, "compiled_parts"):
        return _simulate_compiled(track, robot, driver.compiled_parts(), noise_rngs, T, progress)
    B = len(noise_rngs)
    state = start_states(track, robot, noise_rngs)
    loc = track.locate(state[:, 0], state[:, 1])
    blocks: list[tuple[np.ndarray, np.ndarray]] = []  # (robots, record (steps, robots, 12)) per CHUNK steps
    steps = np.zeros(B, dtype=int)
    outcome: list[Outcome] = ["time_limit"] * B
    active = np.arange(B)
    noise = np.zeros((B, CHUNK, NOISE_PER_STEP))
    done = 0.0  # of the robots, for progress
    for t in range(T):
        if active.size == 0:
            break
        cancel.check()  # a Ctrl-C stops the run here, between two steps (dwl_cli.cancel)
        if t % CHUNK == 0:
            for b in active:
                cancel.check()
                noise[b] = draw_noise(noise_rngs[b])
            rec = np.empty((min(CHUNK, T - t), active.size, 12))
            blocks.append((active, rec))
            at: slice | np.ndarray = slice(None)  # the active robots' rows of rec: all of them, until one ends
        ix = slice(None) if active.size == B else active  # a slice while every robot runs: the same rows, cheaper
        n = noise[ix, t % CHUNK]
        s = state[ix]
        z = observe(track, robot, s, n[:, 2:])
        sub = loc if active.size == B else Location(*(getattr(loc, f)[ix] for f in _LOCATION_FIELDS))
        res = step(track, robot, s, driver.act(active, t, z, s, sub), n[:, :2])
        s2, new = res.state, res.loc
        if active.size == B:  # s is a view of state: replace state, do not write into it
            state, loc = s2, new
        else:
            state[ix] = s2
            for f in _LOCATION_FIELDS:
                getattr(loc, f)[ix] = getattr(new, f)
        row = rec[t % CHUNK]
        row[at, 0:5], row[at, 5:7], row[at, 7:10] = z, res.action, s[:, :3]
        row[at, 10], row[at, 11] = res.v_exec, new.progress
        steps[ix] = t + 1
        won, lost = res.won, res.lost
        ended = won | lost
        if ended.any():
            for b in active[won]:
                outcome[b] = "success"
            for b in active[lost]:
                outcome[b] = "out_of_bounds"
            active = active[~ended]
            at = np.arange(len(ended))[~ended] if isinstance(at, slice) else at[~ended]
        if progress is not None and t % PROGRESS_STEPS == PROGRESS_STEPS - 1:
            done = max(done, B - active.size + float(np.minimum(
                np.maximum(loc.progress[active] / track.length, (t + 1) / T), 1.0).sum()))
            progress(done, B)
    if progress is not None:
        progress(B, B)
    rec = row = None  # the blocks are _episodes' to drop, one at a time
    return _finish(track, robot, blocks, steps, outcome)


def _finish(track: Track, robot: RobotConfig, blocks: list[tuple[np.ndarray, np.ndarray]], steps: np.ndarray,
            outcome: list[Outcome]) -> list[Episode]:
    episodes = []
    for b, (obs, act, pose, speed, prog) in enumerate(_episodes(blocks, steps)):
        cancel.check()
        k = steps[b]
        distance = float(min(prog[k - 1], track.length)) if k else 0.0
        mean_speed = float(speed.mean()) if k else 0.0
        episodes.append(
            Episode(
                obs=obs, act=act, pose=pose, speed=speed, progress=prog, outcome=outcome[b],
                distance=distance, mean_speed=mean_speed,
                reward=reward(distance, mean_speed, track.length, robot.v_max),
            )
        )
    return episodes


@dataclass
class EpisodeArrays:
    """The compiled episode's simulator state (``jit.episode``, ``jit.teach``): state (B, 4), noise (B, CHUNK, 5),
    steps (B,), code (B,) int8, the location now prog, lat, tan (B,), the record rec (L, c, 12) of steps
    rec_t0.. with col (B,) each row's column; the robot's numbers (11,) and the track's tables."""

    state: np.ndarray
    noise: np.ndarray
    steps: np.ndarray
    code: np.ndarray
    prog: np.ndarray
    lat: np.ndarray
    tan: np.ndarray
    robot: np.ndarray
    rad: np.ndarray
    seg: np.ndarray
    arc: np.ndarray
    table: np.ndarray
    rec: np.ndarray
    col: np.ndarray
    rec_t0: int = 0


CALL_SECONDS = 0.05
"""About how long one compiled call runs, so that a Ctrl-C is honoured and progress reported between calls."""
_OUTCOMES: tuple[Outcome, ...] = ("time_limit", "success", "out_of_bounds")  # by jit's RUNNING, SUCCESS, OUT_OF_BOUNDS


def _simulate_compiled(track: Track, robot: RobotConfig, parts: list, noise_rngs: Sequence[np.random.Generator],
                       T: int, progress: Progress | None) -> list[Episode]:
    """:func:`simulate` with drivers ``parts`` [(first row, driver)], each stepping its rows in its compiled loop."""
    B = len(noise_rngs)
    state = start_states(track, robot, noise_rngs)
    loc = track.locate(state[:, 0], state[:, 1])
    sim = EpisodeArrays(
        state=np.ascontiguousarray(state), noise=np.zeros((B, CHUNK, NOISE_PER_STEP)), steps=np.zeros(B, dtype=np.int64),
        code=np.zeros(B, dtype=np.int8), prog=np.array(loc.progress, dtype=float),
        lat=np.array(loc.lateral, dtype=float), tan=np.array(loc.tangent, dtype=float),
        robot=np.array([robot.v_max, robot.omega_max, robot.dt, robot.accel, robot.speed_noise, robot.turn_noise,
                        robot.sensor_noise, robot.max_range, robot.ratio_max, track.length, track.half_width], dtype=float),
        rad=_sensor_radians(robot.sensor_angles_deg), seg=track._seg_table, arc=track._arc_table,
        table=track._piece_table, rec=np.empty((0, 0, 12)), col=np.full(B, -1, dtype=np.int64))
    blocks: list[tuple[np.ndarray, np.ndarray]] = []
    per_step = 1e-3  # seconds per robot-step: a cautious guess, then measured as the calls run
    done, t = 0.0, 0
    while t < T:
        active = np.flatnonzero(sim.code == 0)
        if active.size == 0:
            break
        cancel.check()
        if t % CHUNK == 0:
            for b in active:
                cancel.check()
                sim.noise[b] = draw_noise(noise_rngs[b])
            sim.rec, sim.rec_t0 = np.empty((min(CHUNK, T - t), active.size, 12)), t
            sim.col[active] = np.arange(active.size)
            blocks.append((active, sim.rec))
        t1 = min(T, (t // CHUNK + 1) * CHUNK, t + max(1, int(CALL_SECONDS / per_step)))
        mine = [_rows_of(active, first, part.size) for first, part in parts]  # each driver's running rows
        for (first, part), rows in zip(parts, mine):  # each driver's own numbers, drawn a chunk of its own at a time
            if t % part.chunk == 0:
                part.begin_chunk(rows - first, t)
            t1 = min(t1, (t // part.chunk + 1) * part.chunk)
        if progress is not None:
            t1 = min(t1, (t // PROGRESS_STEPS + 1) * PROGRESS_STEPS)
        for (first, part), rows in zip(parts, mine):
            if part.trusted:  # its state-dependent weights at a draw: from the observations there
                t1 = min(t1, part.next_decision(t))
                if part.decides(t) and rows.size:
                    part.set_trust(rows - first, observe(track, robot, sim.state[rows], sim.noise[rows, t % CHUNK, 2:]))
        for (first, part), rows in zip(parts, mine):
            group = max(1, int(CALL_SECONDS / (per_step * (t1 - t))))
            for g in range(0, rows.size, group):
                cancel.check()
                b0, b1 = int(rows[g]), int(rows[min(g + group, rows.size) - 1]) + 1
                before, started = int(sim.steps[b0:b1].sum()), time.perf_counter()
                part.advance(sim, first, (b0, b1), t, t1)
                took = time.perf_counter() - started
                per_step = max(took / max(int(sim.steps[b0:b1].sum()) - before, 1), 1e-7)  # the steps taken
        t = t1
        if progress is not None and t % PROGRESS_STEPS == 0 and (sim.steps == t).any():  # a robot ran step t - 1
            running = sim.code == 0
            done = max(done, B - int(running.sum()) + float(np.minimum(
                np.maximum(sim.prog[running] / track.length, t / T), 1.0).sum()))
            progress(done, B)
    if progress is not None:
        progress(B, B)
    sim.rec = np.empty((0, 0, 12))  # the blocks are _finish's to drop, one at a time
    return _finish(track, robot, blocks, sim.steps, [_OUTCOMES[c] for c in sim.code])


def _rows_of(active: np.ndarray, first: int, size: int) -> np.ndarray:
    """The rows of ``active`` (sorted) in first..first+size-1."""
    return active[np.searchsorted(active, first) : np.searchsorted(active, first + size)]


def _episodes(blocks: list[tuple[np.ndarray, np.ndarray]], steps: np.ndarray) -> list[tuple[np.ndarray, ...]]:
    offsets = np.concatenate([[0], np.cumsum(steps)])
    total = int(offsets[-1])
    fields = [np.empty((total, hi - lo) if hi - lo > 1 else total) for lo, hi in _RECORD]
    t0 = 0
    while blocks:
        robots, rec = blocks.pop(0)
        length = rec.shape[0]
        tt = np.arange(length)[None, :]
        taken = tt < (steps[robots] - t0)[:, None]  # (robots, steps): the steps each robot took in this block
        dest = (offsets[robots][:, None] + t0 + tt)[taken]  # ascending: written in order
        values = rec.transpose(1, 0, 2)[taken]
        del rec
        for f, (lo, hi) in zip(fields, _RECORD):
            f[dest] = values[:, lo:hi] if f.ndim == 2 else values[:, lo]
        t0 += length
    obs, act, pose, speed, prog = fields
    return [(obs[a:b], act[a:b], pose[a:b], speed[a:b], prog[a:b]) for a, b in itertools.pairwise(offsets)]
