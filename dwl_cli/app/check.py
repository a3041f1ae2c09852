"""`dwl check`: verify that a store is sound and list every problem found (reads via :mod:`dwl_cli.store`).

:func:`check_store` reads the whole store as plain data (:func:`dwl_cli.store.read_raw`). The
structure is checked against the store's schema by :mod:`dwl_cli.store.verify`; this module checks
what it means.  Together they check

* the root: format, schema version, the dwl versions that created and last wrote it, the
  creation time, the track, robot and policy settings (the track's geometry too);
* every source: its name, kind, description, order, entry run and finite log-weight; the shapes
  and dtypes of its points (obs (n, 5) f8, act (n, 2) f8, origin_run / origin_step (n,) i8); finite
  points within the policy's observation bounds and the robot's action bounds; that a point taken
  from a run is that run's observation at that step (and, for teacher and confirmation data, its
  action);
* every run: numbering 1, 2, ... without gaps, each run's seed stream (run_index) its number; its
  attributes (its row of the run index; in schema version 1, its group's) and their types; the shapes, dtypes and finiteness of its arrays; chosen sources and
  selection probabilities (rows in [0, 1] summing to 1, the chosen source with p > 0); its
  distance, mean speed and reward as they follow from the trace; for a practice run, that the
  stored log-weights after the run follow from those before it by the weight update
  (:func:`recomputed_log_weights`), and that the store's weights are the last practice run's
  (unless relearned weights were saved since);
* the run index (schema version 2): resizable, one row per run, each a JSON object;
* every record: numbering, JSON payload without NaN or infinity; feedback names a practice run.

A store that cannot be opened at all (missing, not HDF5, not a dwl store, another schema version)
is refused with a :class:`~dwl_cli.errors.StoreError` as by every other command.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dwl_cli import store
from dwl_cli.core.models import PolicyConfig, RobotConfig, TrackConfig
from dwl_cli.core.rules import RunOutcome
from dwl_cli.core.selection import SourceSelection, parse_hold
from dwl_cli.core.sim import reward as reward_of
from dwl_cli.core.spaces import action_bounds
from dwl_cli.core.track import Track
from dwl_cli.core.types import Episode, RunTrace
from dwl_cli.core.weights import RULES, update_log_weights
from dwl_cli.errors import DwlError
from dwl_cli.store import verify
from dwl_cli.store.schema import EXACT_ACTION_KINDS, LEARNER_ARRAYS, NO_RUN, number_key
from dwl_cli.store.values import as_int
from dwl_cli.store.verify import Problems, as_text, float_text, group, show

_METRIC_TOL = 1e-9
_UPDATE_TOL = 1e-9


@dataclass(frozen=True)
class CheckReport:
    """The result of :func:`check_store`: what the store holds, and every problem found (empty = sound)."""

    path: Path
    schema_version: int
    """0 if the root's attributes cannot be read (a problem then says so)."""
    dwl_version: str
    written_by: str
    sources: int
    points: int
    runs: int
    records: int
    updates_checked: int
    temp_files: int
    problems: tuple[str, ...]

    @property
    def ok(self) -> bool:
        return not self.problems


def recomputed_log_weights(trace: RunTrace, history: Sequence[RunOutcome],
                           previous_rewards: Sequence[float] | None = None) -> np.ndarray:
    """The log-weights (m,) after a practice run, recomputed from its stored trace.

    Applies the rule, eta and source selection the run recorded (``extra``) to its log-weights
    before (m,), chosen sources (k,) and selection probabilities (k, m), with ``history`` the
    store's earlier practice runs (reward, success, driver), in order (``previous_rewards``: their
    rewards, when the caller keeps them).
    """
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
    return update_log_weights(trace.log_weights_before, trace.chosen, trace.p, trace.episode.reward,
                              previous_rewards=rewards, rule=x["rule"], eta=float(x["eta"]),
                              progress=trace.episode.progress, success=trace.episode.outcome == "success",
                              names=trace.source_names, history=list(history), selection=selection, q=q)


def _check_root(p: Problems, raw: store.RawGroup) -> tuple[TrackConfig | None, RobotConfig | None, PolicyConfig | None]:
    verify.unreadable(p, raw)
    track, robot, policy = verify.root(p, raw)
    if track is not None:
        try:
            Track(track, source="stored track")
        except DwlError as e:
            p.add("store", f"track geometry: {e}")
    verify.groups(p, raw)
    return track, robot, policy


@dataclass(frozen=True)
class _Run:
    """What the source and run checks need of a run that has sound arrays."""

    run_id: int
    kind: str
    obs: np.ndarray
    act: np.ndarray


def _check_runs(p: Problems, raw: store.RawGroup, sources: dict, track: TrackConfig | None,
                robot: RobotConfig | None, rows: list[dict | None] | None,
                ) -> tuple[dict[int, _Run], int, list[tuple[int, np.ndarray, tuple]]]:
    """Returns the sound runs by id, the number of weight updates recomputed, and (id, log_weights_after,
    source_names) of each practice run.  ``rows``: the run index, where the runs' attributes are (None in
    version 1: on the run groups)."""
    runs_g = group(raw, "runs")
    sound: dict[int, _Run] = {}
    practice: list[tuple[int, np.ndarray, tuple]] = []
    previous: list[RunOutcome] = []
    rewards: list[float] = []
    poses: list[tuple[str, np.ndarray, np.ndarray]] = []
    updates = 0
    for run_id in verify.run_ids(p, runs_g):
        g = runs_g.groups[number_key(run_id)]
        where, a = f"run {run_id}", g.attrs
        if rows is not None:
            if g.attrs:
                p.add(where, f"its group has attributes {sorted(g.attrs)[:4]}, which version 2 keeps in the run index")
            if not (a := rows[run_id - 1] if run_id <= len(rows) else None):
                p.add(where, "has no row in the run index (or its row is not a JSON object)")
                continue
        attrs = verify.run_attrs(p, where, a, run_id, sources)
        kind, scalars, names, extra = attrs.kind, attrs.scalars, attrs.names, attrs.extra
        arrays = verify.run_arrays(p, where, g)
        if arrays is None:
            continue
        k = arrays["obs"].shape[0]
        _check_metrics(p, where, a, scalars, arrays, k, track, robot)
        poses.append((where, arrays["pose"], arrays["progress"]))
        opt = verify.learner_arrays(p, where, g, k, None if names is None else len(names))
        if kind == "practice":
            need = [n for n in LEARNER_ARRAYS if n not in opt]
            rule, eta = (extra or {}).get("rule"), float_text((extra or {}).get("eta"))
            if need:
                p.add(where, f"a practice run needs datasets {', '.join(need)}, which are missing")
            elif rule not in RULES or eta is None or eta <= 0:
                p.add(where, f"extra: expected the update rule (one of {', '.join(RULES)}) and a positive eta, "
                             f"got rule {rule!r}, eta {show((extra or {}).get('eta'))}")
            elif all(v is not None for v in opt.values()) and scalars["reward"] is not None:
                outcome = str(a.get("outcome", ""))
                trace = RunTrace(kind="practice", episode=Episode(outcome=outcome, **arrays, **scalars),  # type: ignore[arg-type]
                                 seed=0, run_index=run_id, track="", chosen=opt["chosen"], p=opt["p"],
                                 source_names=names, log_weights_before=opt["log_weights_before"],
                                 log_weights_after=opt["log_weights_after"], extra=extra)
                try:
                    again = recomputed_log_weights(trace, previous, rewards)
                except (DwlError, ValueError) as e:
                    p.add(where, f"extra: the recorded update cannot be recomputed ({e})")
                    again = trace.log_weights_after
                updates += 1
                if not np.allclose(again, trace.log_weights_after, rtol=1e-12, atol=_UPDATE_TOL):
                    i = int(np.argmax(np.abs(again - trace.log_weights_after)))
                    p.add(where, f"log_weights_after[{names[i]}] is {show(trace.log_weights_after[i])}, but the "
                                 f"{rule} update of the stored trace gives {show(again[i])}")
                practice.append((run_id, trace.log_weights_after, names))
            if scalars["reward"] is not None:
                previous.append(RunOutcome(scalars["reward"], str(a.get("outcome", "")) == "success",
                                           (extra or {}).get("driver") or None))
                rewards.append(scalars["reward"])
        sound[run_id] = _Run(run_id, kind or "", arrays["obs"], arrays["act"])
    _check_poses(p, poses, _geometry(track))
    return sound, updates, practice


def _geometry(track: TrackConfig | None) -> Track | None:
    try:
        return None if track is None else Track(track, source="stored track")
    except DwlError:
        return None  # the root check reports it


POSE_TOLERANCE = 1e-6  # m past the corridor's border a recorded pose may lie (rounding)


def _check_poses(p: Problems, poses: list[tuple[str, np.ndarray, np.ndarray]], geometry: Track | None) -> None:
    """Every pose at which a run saw its observations lies inside the store's corridor (a run driven on
    another track does not); ``poses`` are (where, pose (k, 3), progress (k,)) of the runs, checked all at once.

    A pose is cleared without locating it when it lies within the corridor's half-width of the centerline
    point at the progress the run had reached before it (its distance to any centerline point bounds its
    distance to the centerline): in a sound store every pose is, and no pose needs the compiled locator
    (nor its 0.6 s of loading).  The others are located: the problems are those locating every pose gives.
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


def _check_metrics(p: Problems, where: str, a: dict, scalars: dict, arrays: dict, k: int,
                   track: TrackConfig | None, robot: RobotConfig | None) -> None:
    if track is not None and as_text(a.get("track")) not in (None, track.name):
        p.add(where, f"recorded on track '{a.get('track')}', but the store's track is '{track.name}'")
    r = scalars["reward"]
    if r is not None and not 0 <= r <= 1:
        p.add(where, f"reward is {r}, expected a number in [0, 1]")
    if track is None or robot is None or as_text(a.get("track")) != track.name or any(v is None for v in scalars.values()):
        return
    distance = float(min(arrays["progress"][-1], track.length)) if k else 0.0
    mean_speed = float(arrays["speed"].mean()) if k else 0.0
    want = {"distance": distance, "mean_speed": mean_speed,
            "reward": reward_of(distance, mean_speed, track.length, robot.v_max)}
    for name, v in want.items():
        if abs(scalars[name] - v) > _METRIC_TOL:
            p.add(where, f"{name} is {scalars[name]!r}, but the trace gives {v!r}")


def _check_sources(p: Problems, raw: store.RawGroup, runs: dict[int, _Run], n_runs: int,
                   policy: PolicyConfig | None, robot: RobotConfig | None) -> tuple[dict[str, str], dict[str, float], int]:
    """Returns {name: kind}, {name: log_weight} and the number of points."""
    kinds: dict[str, str] = {}
    weights: dict[str, float] = {}
    orders = []
    total = 0
    for name, g in group(raw, "sources").groups.items():
        where = f"source '{name}'"
        kind, order, w = verify.source_attrs(p, where, name, g.attrs, n_runs)
        if kind is not None:
            kinds[name] = kind
        if order is not None:
            orders.append(order)
        if w is not None:
            weights[name] = w
        if (points := verify.point_arrays(p, where, g)) is None:
            continue
        obs, act, o_run, o_step = (points[n] for n in ("obs", "act", "origin_run", "origin_step"))
        total += obs.shape[0]
        if policy is not None:
            low, high = np.array(policy.obs_low), np.array(policy.obs_high)
            if ((obs < low) | (obs > high)).any():
                p.add(where, f"obs: values outside the policy's observation bounds {list(low)}..{list(high)}")
        if act is not None and robot is not None:
            low, high = action_bounds(robot)
            if ((act < low) | (act > high)).any():
                p.add(where, f"act: values outside the robot's action bounds {list(low)}..{list(high)}")
        if o_run is not None and o_step is not None:
            _check_origins(p, where, kind, obs, act, o_run, o_step, runs, n_runs)
    if sorted(orders) != list(range(len(orders))):
        p.add("sources", f"attribute order is {sorted(orders)}, expected 0..{len(orders) - 1}, each once")
    return kinds, weights, total


def _check_origins(p: Problems, where: str, kind: str | None, obs: np.ndarray, act: np.ndarray | None,
                   o_run: np.ndarray, o_step: np.ndarray, runs: dict[int, _Run], n_runs: int) -> None:
    """Points taken from a run (origin_run (n,), origin_step (n,)) are that run's observations (and actions)."""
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


def check_store(path: Path) -> CheckReport:
    """Check the store at ``path`` (see the module docstring); every problem found is listed."""
    path = Path(path)
    raw = store.read_raw(path)
    p = Problems()
    track, robot, policy = _check_root(p, raw)
    n_runs = len(group(raw, "runs").groups)
    kinds_pre = {name: as_text(g.attrs.get("kind")) for name, g in group(raw, "sources").groups.items()}
    rows = verify.run_index(p, raw, n_runs) if as_int(raw.attrs.get("schema_version")) not in (None, 1) else None
    runs, updates, practice = _check_runs(p, raw, kinds_pre, track, robot, rows)
    _, weights, n_points = _check_sources(p, raw, runs, n_runs, policy, robot)
    n_records, saved = verify.records(p, raw, {run_id for run_id, _, _ in practice})
    if practice and not saved:
        run_id, after, names = practice[-1]
        for name, lw in zip(names, after):
            if name in weights and abs(weights[name] - float(lw)) > _UPDATE_TOL:
                p.add(f"source '{name}'", f"log_weight is {show(weights[name])}, expected {show(float(lw))}, the weight after "
                                          f"the last practice run ({run_id})")
    a = raw.attrs
    return CheckReport(
        path=path, schema_version=int(a["schema_version"]) if "schema_version" in a else 0,
        dwl_version=str(a.get("dwl_version", "")),
        written_by=str(a.get("written_by", "")), sources=len(kinds_pre), points=n_points, runs=n_runs,
        records=n_records, updates_checked=updates, temp_files=len(store.temp_files(path)), problems=tuple(p.items),
    )
