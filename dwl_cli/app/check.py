"""`dwl check`: verify that a store is sound and list every problem found.

The integrity (checksums, the log's chain, the datasets) is :func:`dwl_cli.store.verify`'s; this module
checks what the values mean: the settings and the track's geometry; every source's points (bounds, and
those taken from a run equal that run's); every run's arrays, metrics and poses, and for a practice run its
weight update (:func:`recomputed_log_weights`); the store's weights; every record.  A store of another domain
than the racetrack gets the integrity checks only.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dwl_cli import store
from dwl_cli.app.common import settings_of
from dwl_cli.app.settings import CheckSettings
from dwl_cli.core.progress import Progress, stages
from dwl_cli.core.models import PolicyConfig, RobotConfig, TrackConfig
from dwl_cli.core.rules import RunOutcome, get_rule
from dwl_cli.core.rules.local import credit_sums, step_credits
from dwl_cli.core.selection import SourceSelection, parse_hold
from dwl_cli.core.sim import reward as reward_of
from dwl_cli.core.spaces import action_bounds
from dwl_cli.core.track import Track
from dwl_cli.core.types import RunTrace
from dwl_cli.core.weights import RULES, RuleInput, update_log_weights
from dwl_cli.errors import DwlError, StoreError
from dwl_cli.store.schema import EXACT_ACTION_KINDS, LEARNER_ARRAYS, NO_RUN

_METRIC_TOL = 1e-9
_UPDATE_TOL = 1e-9


@dataclass(frozen=True)
class CheckReport:
    """The result of :func:`check_store`: what the store holds, and every problem found (empty = sound)."""

    path: Path
    schema_version: int
    version: int
    """The catalog's version (commits), 0 if the log cannot be read to its end."""
    dwl_version: str
    written_by: str
    sources: int
    points: int
    runs: int
    records: int
    updates_checked: int
    garbage: int
    """Files no version uses (a killed writer's leftovers) still in the store."""
    removed: int
    """Files of ``garbage`` that ``repair`` removed."""
    problems: tuple[str, ...]

    @property
    def ok(self) -> bool:
        return not self.problems


def recomputed_log_weights(trace: RunTrace, history: Sequence[RunOutcome],
                           previous_rewards: Sequence[float] | None = None, robot: RobotConfig | None = None) -> np.ndarray:
    """The log-weights (m,) after a practice run, recomputed from its stored trace by the update it recorded,
    with ``history`` the store's earlier practice runs in order (``previous_rewards``: their rewards, if kept)."""
    if trace.chosen is None or trace.p is None or trace.log_weights_before is None:
        raise ValueError("a practice trace needs chosen, p and log_weights_before")
    x = trace.extra
    selection = SourceSelection(parse_hold(x.get("select", "step")), float(x.get("gamma", "0.0")))
    q = None
    if "q" in x:  # the recorded draw of a run held by one source
        q0 = np.asarray(json.loads(x["q"]), dtype=float)
        if q0.shape != (len(trace.source_names),) or not np.all(np.isfinite(q0)):
            raise ValueError(f"recorded q {x['q']!r} is not one probability per source")
        q = np.broadcast_to(q0, trace.p.shape)
    rewards = [o.reward for o in history] if previous_rewards is None else previous_rewards
    credit = trace_credit(trace, robot or RobotConfig()) if getattr(get_rule(x["rule"]), "by_state", False) else ()
    return update_log_weights(trace.log_weights_before, RuleInput(
        trace.chosen, trace.p, trace.episode.reward, rewards, float(x["eta"]), trace.episode.progress,
        trace.episode.outcome == "success", tuple(trace.source_names), tuple(history), selection, q, tuple(credit)), x["rule"])


def trace_credit(trace: RunTrace, robot: RobotConfig) -> tuple[tuple[str, float, int], ...]:
    """A practice trace's credits per source, (name, sum, steps), recomputed from the trace."""
    ep = trace.episode
    credits = step_credits(ep.speed, ep.outcome == "out_of_bounds", robot.dt, robot.v_max)
    return credit_sums(np.asarray(trace.chosen), credits, trace.source_names)


@dataclass(frozen=True)
class _Run:
    """What the source and run checks need of a run that has sound arrays."""

    run_id: int
    kind: str
    obs: np.ndarray
    act: np.ndarray


def _check_runs(p: Problems, snap: store.Snapshot, track: TrackConfig, robot: RobotConfig,
                progress: Progress | None = None) -> tuple[dict[int, _Run], int, list[tuple[int, np.ndarray, tuple]]]:
    """Returns the sound runs by id, the number of weight updates recomputed, and (id, log_weights_after,
    source_names) of each practice run; ``progress(runs checked, runs)``."""
    sound: dict[int, _Run] = {}
    practice: list[tuple[int, np.ndarray, tuple]] = []
    previous: list[RunOutcome] = []
    rewards: list[float] = []
    poses: list[tuple[str, np.ndarray, np.ndarray]] = []
    updates = 0
    all_runs = snap.summary().runs
    for k, r in enumerate(all_runs):
        if progress:
            progress(k, len(all_runs))
        where = f"run {r.run_id}"
        try:
            trace = snap.run(r.run_id)
        except StoreError as e:
            p.add(where, str(e).split("damaged dwl store: ")[-1].split(". `dwl")[0])
            continue
        ep = trace.episode
        if r.run_index != r.run_id and r.kind in ("demonstration", "practice"):
            p.add(where, f"run_index is {r.run_index}, expected its run id {r.run_id} (its seed stream)")
        if trace.source is not None and trace.source not in snap.state.sources:
            p.add(where, f"source '{trace.source}' is not a source of the store")
        _check_metrics(p, where, trace, track, robot)
        poses.append((where, ep.pose, ep.progress))
        if trace.p is not None and len(trace.p):
            if (trace.p < 0).any() or (trace.p > 1).any() or not np.allclose(trace.p.sum(axis=1), 1.0, atol=1e-9):
                p.add(where, "p: expected rows of probabilities in [0, 1] summing to 1")
            elif trace.chosen is not None and (drawn := _drawn_from_p(trace)) is not None:
                k, at = drawn
                if (trace.p[at, trace.chosen[k]] <= 0).any():
                    p.add(where, "chosen: a draw chose a source its p gave no probability")
        if r.kind == "practice":
            need = [n for n in LEARNER_ARRAYS if getattr(trace, n) is None]
            rule, eta = trace.extra.get("rule"), _float(trace.extra.get("eta"))
            if need:
                p.add(where, f"a practice run needs datasets {', '.join(need)}, which are missing")
            elif not isinstance(rule, str) or rule not in RULES or eta is None or eta <= 0:
                p.add(where, f"extra: expected the update rule (one of {', '.join(RULES)}) and a positive eta, "
                             f"got rule {rule!r}, eta {trace.extra.get('eta')!r}")
            else:
                try:
                    again = recomputed_log_weights(trace, previous, rewards, robot)
                    if "credit" in trace.extra and not _same_credit(json.loads(trace.extra["credit"]), trace_credit(trace, robot)):
                        p.add(where, "extra: the recorded credit differs from the credit of the stored steps "
                                     f"({trace.extra['credit']} vs {json.dumps([list(c) for c in trace_credit(trace, robot)])})")
                except (DwlError, ValueError, TypeError) as e:  # TypeError: a recorded value of another JSON type
                    p.add(where, f"extra: the recorded update cannot be recomputed ({e})")
                    again = trace.log_weights_after
                updates += 1
                after = trace.log_weights_after
                if not np.allclose(again, after, rtol=1e-12, atol=_UPDATE_TOL):
                    i = int(np.argmax(np.abs(again - after)))
                    p.add(where, f"log_weights_after[{trace.source_names[i]}] is {after[i]!r}, but the "
                                 f"{rule} update of the stored trace gives {again[i]!r}")
                practice.append((r.run_id, after, trace.source_names))
            try:
                previous.append(r.history_entry())
            except DwlError as e:  # a recorded credit that is not one: said, and the run's outcome kept without it
                p.add(where, f"extra: {e}".split("; run `dwl check`")[0])
                previous.append(RunOutcome(r.reward, r.outcome == "success", r.extra.get("driver") or None))
            rewards.append(r.reward)
        sound[r.run_id] = _Run(r.run_id, r.kind, ep.obs, ep.act)
    _check_poses(p, poses, _geometry(track))
    return sound, updates, practice


def _drawn_from_p(trace: RunTrace) -> tuple[np.ndarray, np.ndarray] | None:
    """(the steps that chose a source, the step of the draw that chose it) when each draw was from p itself
    (no exploration); None otherwise."""
    try:
        sel = SourceSelection(parse_hold(trace.extra.get("select", "step")), float(trace.extra.get("gamma", "0.0")))
    except (DwlError, ValueError, TypeError):
        return None  # an unreadable selection: the update's recomputation says so
    if sel.gamma > 0:
        return None
    k = np.flatnonzero(trace.chosen >= 0)
    return k, (np.zeros_like(k) if sel.hold == 0 else k - k % sel.hold)


def _same_credit(recorded: list, again: Sequence[tuple[str, float, int]]) -> bool:
    """Whether a recorded credit ``[[name, sum, steps], ...]`` is the recomputed one (sums to 1e-9)."""
    try:
        return len(recorded) == len(again) and all(
            str(n) == m and int(k) == j and abs(float(c) - d) <= 1e-9 * max(1.0, abs(d))
            for (n, c, k), (m, d, j) in zip(recorded, again))
    except (TypeError, ValueError):
        return False


def _float(v: object) -> float | None:
    try:
        return float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None


def _geometry(track: TrackConfig | None) -> Track | None:
    try:
        return None if track is None else Track(track, source="stored track")
    except DwlError:
        return None  # the root check reports it


POSE_TOLERANCE = 1e-6  # m past the corridor's border a recorded pose may lie (rounding)


def _check_poses(p: Problems, poses: list[tuple[str, np.ndarray, np.ndarray]], geometry: Track | None) -> None:
    """Every pose of the runs lies inside the store's corridor; ``poses``: (where, pose (k, 3), progress (k,)).

    A pose within the half-width of the centerline point at the progress before it is cleared without the
    compiled locator; the others are located.
    """
    poses = [(where, pose, progress) for where, pose, progress in poses
             if len(pose) and pose.ndim == 2 and pose.shape[1] == 3 and progress.shape == (len(pose),)]
    if geometry is None or not poses:
        return
    every = np.concatenate([pose for _, pose, _ in poses])
    starts = np.cumsum([0] + [len(pose) for _, pose, _ in poses])
    before = np.empty(len(every))  # the progress before each step: 0 at a run's start, else after the step before
    before[1:] = np.concatenate([progress for *_, progress in poses])[:-1]
    before[starts[:-1]] = 0.0
    cx, cy, _ = geometry.point_at(before)
    off = np.hypot(every[:, 0] - cx, every[:, 1] - cy) - geometry.half_width  # >= each pose's distance past the border
    if not (rest := np.flatnonzero(off > POSE_TOLERANCE)).size:
        return
    off[rest] = geometry.locate(every[rest, 0], every[rest, 1]).offset - geometry.half_width
    for i in np.unique(np.searchsorted(starts, rest[off[rest] > POSE_TOLERANCE], side="right") - 1):
        (where, *_), a, b = poses[i], starts[i], starts[i + 1]
        bad = np.flatnonzero(off[a:b] > POSE_TOLERANCE)
        t = int(bad[0])
        p.add(where, f"{bad.size} pose(s) lie outside the store's track '{geometry.name}', the first at step {t} "
                     f"({off[a + t]:.3g} m past its border): the run was not driven on this track")


def _check_metrics(p: Problems, where: str, trace: RunTrace, track: TrackConfig, robot: RobotConfig) -> None:
    e = trace.episode
    if trace.track != track.name:
        p.add(where, f"recorded on track '{trace.track}', but the store's track is '{track.name}'")
        return
    if not 0 <= e.reward <= 1:
        p.add(where, f"reward is {e.reward}, expected a number in [0, 1]")
    k = len(e.obs)
    distance = float(min(e.progress[-1], track.length)) if k else 0.0
    mean_speed = float(e.speed.mean()) if k else 0.0
    want = {"distance": distance, "mean_speed": mean_speed,
            "reward": reward_of(distance, mean_speed, track.length, robot.v_max)}
    for name, v in want.items():
        if abs(getattr(e, name) - v) > _METRIC_TOL:
            p.add(where, f"{name} is {getattr(e, name)!r}, but the trace gives {v!r}")


def _check_sources(p: Problems, snap: store.Snapshot, runs: dict[int, _Run], policy: PolicyConfig,
                   robot: RobotConfig) -> int:
    """Returns the number of points."""
    total, n_runs = 0, len(snap.state.runs)
    origins = snap.point_origins()
    for src in snap.summary().sources:
        where = f"source '{src.name}'"
        if src.introduced_run is not None and src.introduced_run > n_runs:
            p.add(where, f"introduced_run {src.introduced_run} is not a stored run")
        obs, act = snap.points(src.name)
        total += obs.shape[0]
        low, high = np.array(policy.obs_low), np.array(policy.obs_high)
        if ((obs < low) | (obs > high)).any():
            p.add(where, f"obs: values outside the policy's observation bounds {list(low)}..{list(high)}")
        low, high = action_bounds(robot)
        if ((act < low) | (act > high)).any():
            p.add(where, f"act: values outside the robot's action bounds {list(low)}..{list(high)}")
        _check_origins(p, where, src.kind, obs, act, origins[src.name], runs, n_runs)
    return total


def _check_origins(p: Problems, where: str, kind: str | None, obs: np.ndarray, act: np.ndarray | None,
                   origins: tuple[np.ndarray, np.ndarray], runs: dict[int, _Run], n_runs: int) -> None:
    """Points taken from a run (``origins``: origin_run (n,), origin_step (n,)) are that run's observations (and
    actions)."""
    o_run, o_step = origins
    bad = np.unique(o_run[(o_run != NO_RUN) & ((o_run < 1) | (o_run > n_runs))]).tolist()
    if bad:
        p.add(where, f"origin_run names runs {bad[:5]} that are not stored")
        return
    if ((o_run == NO_RUN) & (o_step != NO_RUN)).any() or (o_step < NO_RUN).any():
        p.add(where, "origin_step: expected -1 for a point not taken from a run, or a step >= 0")
        return
    taken = np.flatnonzero(o_step >= 0)
    taken = taken[np.argsort(o_run[taken], kind="stable")]  # the points taken from runs, grouped by run
    ids, starts = np.unique(o_run[taken], return_index=True)
    for run_id, rows in zip(ids, np.split(taken, starts[1:])):
        run = runs.get(int(run_id))
        if run is None:
            continue  # the run's own problems are listed
        steps = o_step[rows]
        if steps.max() >= run.obs.shape[0]:
            p.add(where, f"origin_step: step {int(steps.max())} is past the end of run {run_id} ({run.obs.shape[0]} steps)")
        elif not np.array_equal(obs[rows], run.obs[steps]):
            p.add(where, f"obs: points taken from run {run_id} differ from that run's observations at their steps")
        elif act is not None and kind in EXACT_ACTION_KINDS and not np.array_equal(act[rows], run.act[steps]):
            p.add(where, f"act: points taken from run {run_id} differ from that run's actions at their steps")


@dataclass
class Problems:
    """Every problem found, as ``"<where>: <text>"`` lines in the order found."""

    items: list[str] = field(default_factory=list)

    def add(self, where: str, text: str) -> None:
        self.items.append(f"{where}: {text}")


def _meaning(p: Problems, snap: store.Snapshot, progress: Progress | None = None) -> tuple[int, int]:
    """The checks of what the values mean (module docstring); returns the points and the updates checked."""
    try:
        s = snap.summary()
        Track(s.track, source="stored track")
    except DwlError as e:
        p.add("settings", str(e).split("damaged dwl store: ")[-1].split(". `dwl")[0])
        return 0, 0
    runs, updates, practice = _check_runs(p, snap, s.track, s.robot, progress)
    try:
        n_points = _check_sources(p, snap, runs, s.policy, s.robot)
    except StoreError as e:
        p.add("points", str(e).split("damaged dwl store: ")[-1].split(". `dwl")[0])
        n_points = 0
    practice_ids = {run_id for run_id, _, _ in practice}
    for i, fb in enumerate(snap.records("feedback"), 1):
        run = fb.get("run")
        if type(run) is not int or run not in practice_ids:
            p.add(f"record feedback {i}", f"run {fb.get('run')!r} is not a stored practice run")
    saved = any(r.get("saved") for r in snap.records("relearn"))
    if practice and not saved:
        run_id, after, names = practice[-1]
        for name, lw in zip(names, after):
            w = s.log_weights.get(name)
            if w is not None and abs(w - float(lw)) > _UPDATE_TOL:
                p.add(f"source '{name}'", f"log_weight is {w!r}, expected {float(lw)!r}, the weight after "
                                          f"the last practice run ({run_id})")
    return n_points, updates


def check_store(path: Path, settings: CheckSettings | None = None, /, *, progress: Progress | None = None,
                **options: Any) -> CheckReport:
    """Check the store at ``path`` (see the module docstring); every problem found is listed.  ``settings``: a
    :class:`CheckSettings`, or its fields as keyword ``options`` (``repair``); ``progress(done, total)``: the
    checksums, then the runs."""
    settings = settings_of(CheckSettings, settings, options)
    path = Path(path)
    sums, meaning = stages(progress, [1, 3])
    integrity = store.verify(path)
    if sums:
        sums(1, 1)
    p = Problems(list(integrity.problems))
    state, updates = integrity.state, 0
    n_points = sum(x.n for x in state.points) if state is not None else 0
    if state is not None and not integrity.problems and (snap := store.Snapshot(path, state)).layout.racetrack:
        n_points, updates = _meaning(p, snap, meaning)
    if meaning:
        meaning(1, 1)
    removed = store.repair(path, integrity.garbage) if settings.repair else []
    return CheckReport(
        path=path, schema_version=store.SCHEMA_VERSION if state is None else state.schema_version, version=0 if state is None else state.version,
        dwl_version=str(state.settings.get("dwl_version", "")) if state else "",
        written_by=state.dwl_version if state else "", sources=len(state.sources) if state else 0, points=n_points,
        runs=len(state.runs) if state else 0, records=len(state.records) if state else 0, updates_checked=updates,
        garbage=len(integrity.garbage) - len(removed), removed=len(removed), problems=tuple(p.items))
