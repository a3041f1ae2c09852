"""`dwl check`: verify that a store is sound and list every problem found (reads via :mod:`dwl_cli.store`).

:func:`check_store` reads the whole store as plain data (:func:`dwl_cli.store.read_raw`) and checks

* the root: format, schema version, the dwl versions that created and last wrote it, the
  creation time, the track, robot and policy settings (the track's geometry too);
* every source: its name, kind, description, order, entry run and finite log-weight; the shapes
  and dtypes of its points (obs (n, 5) f8, act (n, 2) f8, origin_run / origin_step (n,) i8); finite
  points within the policy's observation bounds and the robot's action bounds; that a point taken
  from a run is that run's observation at that step (and, for teacher and confirmation data, its
  action);
* every run: numbering 1, 2, ... without gaps, each run's seed stream (run_index) its number; its
  attributes and their types; the shapes, dtypes and finiteness of its arrays; chosen sources and
  selection probabilities (rows in [0, 1] summing to 1, the chosen source with p > 0); its
  distance, mean speed and reward as they follow from the trace; for a practice run, that the
  stored log-weights after the run follow from those before it by the weight update
  (:func:`recomputed_log_weights`), and that the store's weights are the last practice run's
  (unless relearned weights were saved since);
* every record: numbering, JSON payload without NaN or infinity; feedback names a practice run.

A store that cannot be opened at all (missing, not HDF5, not a dwl store, another schema version)
is refused with a :class:`~dwl_cli.errors.StoreError` as by every other command.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, Sequence, get_args

import numpy as np
from pydantic import BaseModel, ValidationError

from dwl_cli import store
from dwl_cli.app.common import check_source_name
from dwl_cli.core.models import PolicyConfig, RobotConfig, TrackConfig
from dwl_cli.core.sim import reward as reward_of
from dwl_cli.core.spaces import action_bounds
from dwl_cli.core.types import SOURCE_KINDS, Outcome, RunKind, RunTrace
from dwl_cli.core.weights import RULES, update_log_weights
from dwl_cli.errors import DwlError
from dwl_cli.io.loaders import validation_message

_EXACT_ACT_KINDS = ("teacher", "confirmation")  # their points are executed actions, as they were
_RUN_ARRAYS = {"obs": (5,), "act": (2,), "pose": (3,), "speed": (), "progress": ()}
_METRIC_TOL = 1e-9
_UPDATE_TOL = 1e-9


@dataclass(frozen=True)
class CheckReport:
    """The result of :func:`check_store`: what the store holds, and every problem found (empty = sound)."""

    path: Path
    schema_version: int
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


def recomputed_log_weights(trace: RunTrace, previous_rewards: Sequence[float]) -> np.ndarray:
    """The log-weights (m,) after a practice run, recomputed from its stored trace.

    Applies the rule and eta the run recorded (``extra``) to its log-weights before (m,), chosen
    sources (k,) and selection probabilities (k, m), with ``previous_rewards`` the rewards of the
    store's earlier practice runs, in order.
    """
    if trace.chosen is None or trace.p is None or trace.log_weights_before is None:
        raise ValueError("a practice trace needs chosen, p and log_weights_before")
    return update_log_weights(trace.log_weights_before, trace.chosen, trace.p, trace.episode.reward,
                              previous_rewards=list(previous_rewards), rule=trace.extra["rule"],
                              eta=float(trace.extra["eta"]))


@dataclass
class _Problems:
    items: list[str] = field(default_factory=list)

    def add(self, where: str, text: str) -> None:
        self.items.append(f"{where}: {text}")


def _show(v: Any) -> str:
    """``repr`` of a stored value, numpy scalars shown as Python numbers."""
    return repr(v.item() if isinstance(v, np.generic) else v)


def _int(v: Any) -> int | None:
    """``v`` as an int if it is an integer (numpy or Python, not bool), else None."""
    if isinstance(v, (bool, np.bool_)):
        return None
    if isinstance(v, (int, np.integer)):
        return int(v)
    return None


def _float(v: Any) -> float | None:
    """``v`` as a finite float if it is a real number, else None."""
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
        return None
    return float(v) if math.isfinite(float(v)) else None


def _text(v: Any) -> str | None:
    return v if isinstance(v, str) else None


def _json(v: Any) -> Any:
    def refuse(c: str) -> None:
        raise ValueError(f"{c} is not allowed")

    if not isinstance(v, str):
        raise ValueError(f"expected JSON text, got {type(v).__name__}")
    return json.loads(v, parse_constant=refuse)


def _array(p: _Problems, where: str, arrays: dict, name: str, shape: tuple, kind: str) -> np.ndarray | None:
    """Dataset ``name`` if it has ``shape`` (None = any), dtype kind ``kind`` ('f' f8, 'i' an int) and finite values."""
    if name not in arrays:
        p.add(where, f"dataset {name} is missing")
        return None
    a = np.asarray(arrays[name])
    want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        p.add(where, f"{name} has shape {a.shape}, expected {want}")
        return None
    if kind == "f" and a.dtype != np.float64:
        p.add(where, f"{name} has dtype {a.dtype}, expected float64")
        return None
    if kind == "i" and a.dtype.kind not in "iu":
        p.add(where, f"{name} has dtype {a.dtype}, expected integers")
        return None
    if kind == "f" and not np.isfinite(a).all():
        at = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])
        p.add(where, f"{name} contains NaN or infinity (first at index {at})")
        return None
    return a


def _config(p: _Problems, attrs: dict, name: str, model: type[BaseModel]) -> Any:
    try:
        return model.model_validate(_json(attrs.get(name)))
    except ValidationError as e:
        p.add("store", validation_message(f"{name} settings", e).removesuffix(" Fix the file and run again."))
    except ValueError as e:
        p.add("store", f"attribute {name}: not valid JSON settings ({e})")
    return None


def _check_root(p: _Problems, raw: store.RawGroup) -> tuple[TrackConfig | None, RobotConfig | None, PolicyConfig | None]:
    a = raw.attrs
    for name in ("dwl_version", "created"):
        if not _text(a.get(name)):
            p.add("store", f"attribute {name}: expected a non-empty string, got {_show(a.get(name))}")
    if "written_by" in a and not _text(a["written_by"]):
        p.add("store", f"attribute written_by: expected a dwl version, got {_show(a['written_by'])}")
    try:
        datetime.fromisoformat(str(a.get("created")))
    except ValueError:
        p.add("store", f"attribute created: expected an ISO date and time, got {_show(a.get('created'))}")
    track = _config(p, a, "track", TrackConfig)
    robot = _config(p, a, "robot", RobotConfig)
    policy = _config(p, a, "policy", PolicyConfig)
    if track is not None:
        from dwl_cli.core.track import Track

        try:
            Track(track, source="stored track")
        except DwlError as e:
            p.add("store", f"track geometry: {e}")
    for name in ("sources", "runs", "records"):
        if name not in raw.groups:
            p.add("store", f"group /{name} is missing")
    return track, robot, policy


@dataclass(frozen=True)
class _Run:
    """What the source and run checks need of a run that has sound arrays."""

    run_id: int
    kind: str
    obs: np.ndarray
    act: np.ndarray


def _check_runs(p: _Problems, raw: store.RawGroup, sources: dict, track: TrackConfig | None,
                robot: RobotConfig | None) -> tuple[dict[int, _Run], int, list[tuple[int, np.ndarray, tuple]]]:
    """Returns the sound runs by id, the number of weight updates recomputed, and (id, log_weights_after,
    source_names) of each practice run."""
    runs_g = raw.groups.get("runs", store.RawGroup({}, {}, {}))
    ids = []
    for key in runs_g.groups:
        if not (len(key) == 6 and key.isdigit()):
            p.add(f"run group {key!r}", "expected a six-digit run number")
        else:
            ids.append(int(key))
    ids.sort()
    if ids != list(range(1, len(ids) + 1)):
        missing = sorted(set(range(1, max(ids, default=0) + 1)) - set(ids))
        p.add("runs", f"numbered {ids[:3]}...{ids[-3:]}, expected 1..{len(ids)} without gaps (missing {missing[:5]})")
    sound: dict[int, _Run] = {}
    practice: list[tuple[int, np.ndarray, tuple]] = []
    previous: list[float] = []
    updates = 0
    for run_id in ids:
        g = runs_g.groups[f"{run_id:06d}"]
        where, a = f"run {run_id}", g.attrs
        if _int(a.get("run_id")) != run_id:
            p.add(where, f"attribute run_id is {_show(a.get('run_id'))}, expected {run_id}")
        kind = _text(a.get("kind"))
        if kind not in get_args(RunKind):
            p.add(where, f"attribute kind is {_show(a.get('kind'))}, expected one of {', '.join(get_args(RunKind))}")
        if a.get("outcome") not in get_args(Outcome):
            p.add(where, f"attribute outcome is {_show(a.get('outcome'))}, expected one of {', '.join(get_args(Outcome))}")
        for name in ("driver", "track", "source"):
            if _text(a.get(name)) is None:
                p.add(where, f"attribute {name}: expected a string, got {_show(a.get(name))}")
        seed = _text(a.get("seed"))
        if seed is None or not seed.isdigit():
            p.add(where, f"attribute seed: expected a decimal string of a seed >= 0, got {_show(a.get('seed'))}")
        run_index = _int(a.get("run_index"))
        if run_index is None:
            p.add(where, f"attribute run_index: expected an integer, got {_show(a.get('run_index'))}")
        elif kind in ("demonstration", "practice") and run_index != run_id:
            p.add(where, f"run_index is {run_index}, expected the run number {run_id} (run i draws its numbers from (seed, i))")
        src = a.get("source")
        if kind == "demonstration" and src and (src not in sources or sources[src] != "teacher"):
            p.add(where, f"attribute source: {src!r} is not a teacher source of the store")
        scalars = {name: _float(a.get(name)) for name in ("distance", "mean_speed", "reward")}
        for name, v in scalars.items():
            if v is None:
                p.add(where, f"attribute {name}: expected a finite number, got {_show(a.get(name))}")
        try:
            names = tuple(_json(a.get("source_names")))
            if not all(isinstance(n, str) for n in names) or len(set(names)) != len(names):
                raise ValueError("expected distinct source names")
        except (ValueError, TypeError) as e:
            p.add(where, f"attribute source_names: expected a JSON list of source names ({e})")
            names = None
        try:
            extra = _json(a.get("extra"))
            if not isinstance(extra, dict):
                raise ValueError("expected a JSON object")
        except (ValueError, TypeError) as e:
            p.add(where, f"attribute extra: {e}")
            extra = None
        if names is not None and (unknown := [n for n in names if n not in sources]):
            p.add(where, f"source_names lists {unknown}, which the store has no sources of")
        arrays = {name: _array(p, where, g.arrays, name, (None, *row) if name == "obs" else (None, *row), "f")
                  for name, row in _RUN_ARRAYS.items()}
        if arrays["obs"] is None or any(v is None for v in arrays.values()):
            continue
        k = arrays["obs"].shape[0]
        if any(v.shape[0] != k for v in arrays.values()):
            p.add(where, f"arrays have {[v.shape[0] for v in arrays.values()]} rows, expected {k} each")
            continue
        if _int(a.get("steps")) != k:
            p.add(where, f"attribute steps is {_show(a.get('steps'))}, expected {k} (the rows of obs)")
        if "keys" in g.arrays and (np.asarray(g.arrays["keys"]).shape != (k,)
                                   or not all(isinstance(x, str) for x in g.arrays["keys"])):
            p.add(where, f"keys: expected {k} strings")
        _check_metrics(p, where, a, scalars, arrays, k, track, robot)
        m = None if names is None else len(names)
        opt = {}
        for name, shape, kd in (("chosen", (k,), "i"), ("p", (k, m), "f"),
                                ("log_weights_before", (m,), "f"), ("log_weights_after", (m,), "f")):
            if name in g.arrays:
                if m is None:
                    continue
                opt[name] = _array(p, where, g.arrays, name, shape, kd)
        if opt.get("chosen") is not None and opt.get("p") is not None:
            c, pr = opt["chosen"], opt["p"]
            if c.size and (c.min() < -1 or c.max() >= m):
                p.add(where, f"chosen: expected source indices in -1..{m - 1}, got {c.min()}..{c.max()}")
                opt["chosen"] = None
            elif pr.size and ((pr < 0).any() or (pr > 1).any() or not np.allclose(pr.sum(axis=1), 1.0, rtol=0, atol=1e-9)):
                p.add(where, "p: expected probabilities in [0, 1] with every row summing to 1")
            elif c.size and (pr[np.arange(k)[c >= 0], c[c >= 0]] <= 0).any():
                p.add(where, "chosen: a step chose a source whose probability p was 0")
        if kind == "practice":
            need = [n for n in ("chosen", "p", "log_weights_before", "log_weights_after") if n not in opt]
            rule, eta = (extra or {}).get("rule"), _float_text((extra or {}).get("eta"))
            if need:
                p.add(where, f"a practice run needs datasets {', '.join(need)}, which are missing")
            elif rule not in RULES or eta is None or eta <= 0:
                p.add(where, f"extra: expected the update rule (one of {', '.join(RULES)}) and a positive eta, "
                             f"got rule {rule!r}, eta {_show((extra or {}).get('eta'))}")
            elif all(v is not None for v in opt.values()) and scalars["reward"] is not None:
                trace = RunTrace(kind="practice", episode=_episode(arrays, scalars), seed=0, run_index=run_id,
                                 track="", chosen=opt["chosen"], p=opt["p"], source_names=names,
                                 log_weights_before=opt["log_weights_before"],
                                 log_weights_after=opt["log_weights_after"], extra=extra)
                again = recomputed_log_weights(trace, previous)
                updates += 1
                if not np.allclose(again, trace.log_weights_after, rtol=1e-12, atol=_UPDATE_TOL):
                    i = int(np.argmax(np.abs(again - trace.log_weights_after)))
                    p.add(where, f"log_weights_after[{names[i]}] is {_show(trace.log_weights_after[i])}, but the "
                                 f"{rule} update of the stored trace gives {_show(again[i])}")
                practice.append((run_id, trace.log_weights_after, names))
            if scalars["reward"] is not None:
                previous.append(scalars["reward"])
        sound[run_id] = _Run(run_id, kind or "", arrays["obs"], arrays["act"])
    return sound, updates, practice


def _float_text(v: Any) -> float | None:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _episode(arrays: dict, scalars: dict):
    from dwl_cli.core.types import Episode

    return Episode(outcome="success", **arrays, **scalars)  # type: ignore[arg-type]


def _check_metrics(p: _Problems, where: str, a: dict, scalars: dict, arrays: dict, k: int,
                   track: TrackConfig | None, robot: RobotConfig | None) -> None:
    r = scalars["reward"]
    if r is not None and not 0 <= r <= 1:
        p.add(where, f"reward is {r}, expected a number in [0, 1]")
    if track is None or robot is None or a.get("track") != track.name or any(v is None for v in scalars.values()):
        return
    distance = float(min(arrays["progress"][-1], track.length)) if k else 0.0
    mean_speed = float(arrays["speed"].mean()) if k else 0.0
    want = {"distance": distance, "mean_speed": mean_speed,
            "reward": reward_of(distance, mean_speed, track.length, robot.v_max)}
    for name, v in want.items():
        if abs(scalars[name] - v) > _METRIC_TOL:
            p.add(where, f"{name} is {scalars[name]!r}, but the trace gives {v!r}")


def _check_sources(p: _Problems, raw: store.RawGroup, runs: dict[int, _Run], n_runs: int,
                   policy: PolicyConfig | None, robot: RobotConfig | None) -> tuple[dict[str, str], dict[str, float], int]:
    """Returns {name: kind}, {name: log_weight} and the number of points."""
    g_sources = raw.groups.get("sources", store.RawGroup({}, {}, {}))
    kinds: dict[str, str] = {}
    weights: dict[str, float] = {}
    orders = []
    total = 0
    for name, g in g_sources.groups.items():
        where, a = f"source '{name}'", g.attrs
        try:
            check_source_name(name)
        except DwlError:
            p.add(where, "expected a name of 1-64 letters, digits, '-', '_' or '.'")
        kind = a.get("kind")
        if kind not in SOURCE_KINDS:
            p.add(where, f"attribute kind is {kind!r}, expected one of {', '.join(SOURCE_KINDS)}")
        else:
            kinds[name] = kind
        if _text(a.get("description")) is None:
            p.add(where, f"attribute description: expected a string, got {_show(a.get('description'))}")
        if (order := _int(a.get("order"))) is None:
            p.add(where, f"attribute order: expected an integer, got {_show(a.get('order'))}")
        else:
            orders.append(order)
        intro = _int(a.get("introduced_run"))
        if intro is None or not (intro == -1 or 1 <= intro <= n_runs):
            p.add(where, f"attribute introduced_run is {_show(a.get('introduced_run'))}, expected -1 or a stored run (1..{n_runs})")
        if (w := _float(a.get("log_weight"))) is None:
            p.add(where, f"attribute log_weight: expected a finite number, got {_show(a.get('log_weight'))}")
        else:
            weights[name] = w
        obs = _array(p, where, g.arrays, "obs", (None, 5), "f")
        if obs is None:
            continue
        n = obs.shape[0]
        total += n
        act = _array(p, where, g.arrays, "act", (n, 2), "f")
        o_run = _array(p, where, g.arrays, "origin_run", (n,), "i")
        o_step = _array(p, where, g.arrays, "origin_step", (n,), "i")
        if policy is not None:
            low, high = np.array(policy.obs_low), np.array(policy.obs_high)
            if ((obs < low) | (obs > high)).any():
                p.add(where, f"obs: values outside the policy's observation bounds {list(low)}..{list(high)}")
        if act is not None and robot is not None:
            low, high = action_bounds(robot)
            if ((act < low) | (act > high)).any():
                p.add(where, f"act: values outside the robot's action bounds {list(low)}..{list(high)}")
        if o_run is None or o_step is None:
            continue
        bad = sorted({int(r) for r in o_run if r != -1 and not 1 <= r <= n_runs})
        if bad:
            p.add(where, f"origin_run names runs {bad[:5]} that are not stored")
            continue
        if ((o_run == -1) & (o_step != -1)).any() or (o_step < -1).any():
            p.add(where, "origin_step: expected -1 for a point not taken from a run, or a step >= 0")
            continue
        for run_id in np.unique(o_run[o_step >= 0]):
            run = runs.get(int(run_id))
            if run is None:
                continue  # the run's own problems are listed
            rows = (o_run == run_id) & (o_step >= 0)
            steps = o_step[rows]
            if steps.max() >= run.obs.shape[0]:
                p.add(where, f"origin_step: step {int(steps.max())} is past the end of run {run_id} ({run.obs.shape[0]} steps)")
            elif not np.array_equal(obs[rows], run.obs[steps]):
                p.add(where, f"obs: points taken from run {run_id} differ from that run's observations at their steps")
            elif act is not None and kind in _EXACT_ACT_KINDS and not np.array_equal(act[rows], run.act[steps]):
                p.add(where, f"act: points taken from run {run_id} differ from that run's actions at their steps")
    if sorted(orders) != list(range(len(orders))):
        p.add("sources", f"attribute order is {sorted(orders)}, expected 0..{len(orders) - 1}, each once")
    return kinds, weights, total


def _check_records(p: _Problems, raw: store.RawGroup, practice_ids: set[int]) -> tuple[int, bool]:
    """Returns the number of records, and whether relearned weights were saved into the store."""
    g_records = raw.groups.get("records", store.RawGroup({}, {}, {}))
    total, saved = 0, False
    for kind, g in g_records.groups.items():
        keys = sorted(g.groups)
        if not all(len(n) == 6 and n.isdigit() for n in keys) or [int(n) for n in keys] != list(range(1, len(keys) + 1)):
            p.add(f"records '{kind}'", f"numbered {keys[:5]}, expected 000001, 000002, ... without gaps")
        for n in keys:
            total += 1
            try:
                payload = _json(g.groups[n].attrs.get("payload"))
                if not isinstance(payload, dict):
                    raise ValueError("expected a JSON object")
            except (ValueError, TypeError) as e:
                p.add(f"record {kind} {n}", f"payload: {e}")
                continue
            if kind == "feedback" and payload.get("run") not in practice_ids:
                p.add(f"record {kind} {n}", f"run {_show(payload.get('run'))} is not a stored practice run")
            saved = saved or (kind in ("relearn",) and bool(payload.get("saved")))
    return total, saved


def check_store(path: Path) -> CheckReport:
    """Check the store at ``path`` (see the module docstring); every problem found is listed."""
    path = Path(path)
    raw = store.read_raw(path)
    p = _Problems()
    track, robot, policy = _check_root(p, raw)
    n_runs = len(raw.groups.get("runs", store.RawGroup({}, {}, {})).groups)
    kinds_pre = {name: g.attrs.get("kind") for name, g in raw.groups.get("sources", store.RawGroup({}, {}, {})).groups.items()}
    runs, updates, practice = _check_runs(p, raw, kinds_pre, track, robot)
    kinds, weights, n_points = _check_sources(p, raw, runs, n_runs, policy, robot)
    n_records, saved = _check_records(p, raw, {run_id for run_id, _, _ in practice})
    if practice and not saved:
        run_id, after, names = practice[-1]
        for name, lw in zip(names, after):
            if name in weights and abs(weights[name] - float(lw)) > _UPDATE_TOL:
                p.add(f"source '{name}'", f"log_weight is {_show(weights[name])}, expected {_show(float(lw))}, the weight after "
                                          f"the last practice run ({run_id})")
    a = raw.attrs
    return CheckReport(
        path=path, schema_version=int(a["schema_version"]), dwl_version=str(a.get("dwl_version", "")),
        written_by=str(a.get("written_by", "")), sources=len(kinds_pre), points=n_points, runs=n_runs,
        records=n_records, updates_checked=updates, temp_files=len(store.temp_files(path)), problems=tuple(p.items),
    )
