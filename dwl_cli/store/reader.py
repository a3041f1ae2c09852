"""Reading a store: a :func:`snapshot` reads one version; every array read is checked against the schema
(StoreError naming the file)."""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TypeVar

import numpy as np
from pydantic import BaseModel, ValidationError

from dwl_cli.core.models import PolicyConfig, RobotConfig, TrackConfig
from dwl_cli.core.types import Episode, RunSummary, RunTrace, SourceInfo, StoreSummary
from dwl_cli.errors import InputError
from dwl_cli.store import data
from dwl_cli.store.catalog import State, damaged, listing, read_state
from dwl_cli.store.schema import (KEYS, LEARNER_ARRAYS, POINT_SETS, RUN_ARRAYS, Array, Layout, PointsRow, RunRow, layout_of,
                                  number_key, numbered)


T = TypeVar("T")
CONFIGS: dict[str, type[BaseModel]] = {"track": TrackConfig, "robot": RobotConfig, "policy": PolicyConfig}
RACETRACK_CONFIGS = ("track", "robot")
"""The settings only a racetrack store has."""


def run_summary(r: RunRow) -> RunSummary:
    return RunSummary(r.run_id, r.kind, r.source, r.driver, r.seed, r.run_index, r.outcome, r.steps, r.distance,
                      r.mean_speed, r.reward, dict(r.extra), r.ret, dict(r.metrics))


def _domain_record(settings: dict) -> dict:
    """The store's domain as JSON (``settings.domain``; a store without one: the racetrack of its track and robot)."""
    if (d := settings.get("domain")) is not None:
        return d
    from dwl_cli.core.domain import RacetrackDomain  # lazy: start-up time
    from dwl_cli.core.track import Track  # lazy: start-up time
    return RacetrackDomain(Track(TrackConfig.model_validate(settings["track"])),
                           RobotConfig.model_validate(settings["robot"])).record()


_RUNS: dict[str, tuple[RunRow, tuple[RunSummary, ...]]] = {}
"""The run summaries this process made last of each store, and the row of the last (runs are only appended)."""


def summary_of(path: Path, state: State, first: tuple[RunSummary, ...] | None = None) -> StoreSummary:
    """The summary of ``state``, its settings validated (``first``: its first runs' summaries, if known)."""
    if first is None:
        last, first = _RUNS.get(key := os.path.abspath(path), (None, ()))
        if not first or len(first) > len(state.runs) or state.runs[len(first) - 1] is not last:
            first = ()
        first += tuple(map(run_summary, state.runs[len(first):]))
        if state.runs:
            _RUNS[key] = (state.runs[-1], first)
    configs: dict[str, BaseModel | None] = {}
    racetrack = layout_of(state.settings).racetrack
    for name, model in CONFIGS.items():
        if not racetrack and name in RACETRACK_CONFIGS:
            configs[name] = None
            continue
        try:
            configs[name] = model.model_validate(state.settings.get(name))
        except ValidationError as e:
            err = e.errors()[0]
            where = ".".join(map(str, err["loc"])) or "missing"
            raise damaged(path, f"{name} settings: {where}: {err['msg']}") from None
    if racetrack and (d := state.settings.get("domain")) is not None and (
            d["track"] != state.settings["track"] or d["robot"] != state.settings["robot"]):
        raise damaged(path, "domain settings: its track or robot is not the track and robot settings")
    counts = dict.fromkeys(state.sources, 0)
    for p in state.points:
        counts[p.source] += p.n
    sources = tuple(SourceInfo(n, s.kind, s.description, s.introduced_run, counts[n], s.log_weight)
                    for n, s in state.sources.items())
    return StoreSummary(path=path, schema_version=state.schema_version, dwl_version=str(state.settings.get("dwl_version", "")),
                        created=str(state.settings.get("created", "")), sources=sources,
                        runs=first + tuple(map(run_summary, state.runs[len(first):])), written_by=state.dwl_version,
                        version=state.version, domain=state.settings.get("domain"), **configs)  # type: ignore[arg-type]


def _checked(path: Path, where: str, a: np.ndarray, spec: Array, **lengths: int | None) -> np.ndarray:
    shape = spec.shape_for(**lengths)
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        raise damaged(path, f"{where}: shape {a.shape}, expected {tuple('*' if s is None else s for s in shape)}")
    if a.dtype != np.dtype(spec.dtype):
        raise damaged(path, f"{where}: dtype {a.dtype}, expected {spec.dtype}")
    if not spec.ints and not np.isfinite(a).all():
        raise damaged(path, f"{where}: holds NaN or infinity")
    return a


_POINTS: dict[tuple, tuple[tuple[PointsRow, ...], list[np.ndarray]]] = {}
"""The points a snapshot read last, by store, source and point sets: the rows read and growable buffers."""


class Snapshot:
    """One version of the store at ``path`` (``state``, its catalog); each method reads one part of it."""

    def __init__(self, path: Path, state: State):
        self.path, self.state = Path(path), state
        self._summary: StoreSummary | None = None
        self.layout: Layout = layout_of(state.settings)
        """The observation and action dimensions d, q of its points and runs, and whether its runs are racetrack runs."""

    def summary(self) -> StoreSummary:
        if self._summary is None:
            self._summary = summary_of(self.path, self.state)
        return self._summary

    def domain(self) -> dict:
        """The store's domain as JSON (:func:`_domain_record`)."""
        return _domain_record(self.state.settings)

    def segments(self, name: str, sets: Sequence[str], files: set[str] | None = None, again: bool = True) -> list[np.ndarray]:
        """The point sets ``sets`` of source ``name``, concatenated over its points rows (only in ``files``, if given)."""
        rows = [p for p in self.state.points if p.source == name and (files is None or p.file in files)]
        key = (os.path.abspath(self.path), name, tuple(sets), files is None)
        have, bufs = _POINTS.get(key, ((), []))
        if rows[:len(have)] != list(have) or not have:
            lay = self.layout
            have, bufs = (), [np.zeros(POINT_SETS[k].shape_for(n=0, d=lay.d, q=lay.q), POINT_SETS[k].dtype) for k in sets]
        n = sum(p.n for p in have)
        try:
            parts = [self._rows(p, sets) for p in rows[len(have):]]
        except FileNotFoundError as e:
            if not again or files is not None:
                raise damaged(self.path, str(e)) from None
            # a writer packed these points into another file and removed this one: a source's points only ever
            # grow, so this version's are the first ones of the newest version's
            newest = Snapshot(self.path, read_state(self.path))
            return [a[:sum(p.n for p in rows)] for a in newest.segments(name, sets, again=False)]
        for part in parts:  # appended in place where the buffer has room (a view of the stored points stays as it is)
            m = n + len(part[0])
            if m > len(bufs[0]):
                bufs = [np.concatenate([b[:n], np.empty((max(m, 2 * n), *b.shape[1:]), b.dtype)[: max(m, 2 * n) - n]])
                        for b in bufs]
            for b, a in zip(bufs, part):
                b[n:m] = a
            n = m
        _POINTS[key] = (tuple(rows), bufs)
        out = [b[:n] for b in bufs]
        for a in out:
            a.flags.writeable = False
        return out

    def _rows(self, p: PointsRow, sets: Sequence[str]) -> list[np.ndarray]:
        keys = [f"points/{p.source}/{k}" for k in sets]
        got = data.read(self.path, p.file, self.state.files[p.file], keys)
        d, q = self.layout.d, self.layout.q
        return [_checked(self.path, f"{p.file}: {key}", got[key], POINT_SETS[k], n=p.n, d=d, q=q)
                for k, key in zip(sets, keys)]

    def points(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """The points of source ``name``: obs (n, d) float64 and act (n, q) float64, read-only (copy to change them)."""
        if name not in self.state.sources:
            raise InputError(f"{self.path}: no source '{name}' (the store has: {', '.join(self.state.sources) or 'none'}).")
        obs, act = self.segments(name, ("obs", "act"))
        return obs, act

    def all_points(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """``{source: (obs (n, d), act (n, q))}`` for every source, in insertion order."""
        return {n: self.points(n) for n in self.state.sources}

    def point_origins(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """``{source: (origin_run (n,) int64, origin_step (n,) int64)}``: where each point was taken (-1 = none)."""
        return {n: tuple(self.segments(n, ("origin_run", "origin_step"))) for n in self.state.sources}  # type: ignore[misc]

    def _row(self, run_id: int) -> RunRow:
        if not isinstance(run_id, int) or not 1 <= run_id <= len(self.state.runs):
            raise InputError(f"{self.path}: no run {run_id} (the store has {len(self.state.runs)} runs). Check the run id.")
        return self.state.runs[run_id - 1]

    def _arrays(self, r: RunRow, names: Iterable[str]) -> dict[str, np.ndarray]:
        g, m = f"runs/{number_key(r.run_id)}", len(r.source_names)
        try:
            got = data.read(self.path, r.file, self.state.files[r.file], [f"{g}/{n}" for n in names])
        except FileNotFoundError as e:
            raise damaged(self.path, str(e)) from None
        specs, d, q = RUN_ARRAYS | LEARNER_ARRAYS, self.layout.d, self.layout.q
        return {n: v if n == KEYS else _checked(self.path, f"{r.file}: run {r.run_id}: {n}", v, specs[n], k=r.steps, m=m,
                                                d=d, q=q)
                for n, v in zip(names, got.values())}

    def _episode(self, r: RunRow, a: dict[str, np.ndarray]) -> Episode:
        """The episode of run ``r`` from its arrays ``a`` (a run of another domain than the racetrack: pose (k, 0),
        speed and progress zero, as :class:`~dwl_cli.core.domain.SteppedDomain` gives them)."""
        if not self.layout.racetrack:
            k = r.steps
            a = {**a, "pose": np.zeros((k, 0)), "speed": np.zeros(k), "progress": np.zeros(k)}
        return Episode(**{n: a[n] for n in RUN_ARRAYS}, outcome=r.outcome,  # type: ignore[arg-type]
                       distance=0.0 if r.distance is None else r.distance,
                       mean_speed=0.0 if r.mean_speed is None else r.mean_speed, reward=r.reward, ret=r.ret,
                       metrics=dict(r.metrics))

    def run(self, run_id: int) -> RunTrace:
        """The full trace of run ``run_id``, as it was given to :meth:`Transaction.add_run`."""
        r = self._row(run_id)
        a = self._arrays(r, [*self.layout.run_arrays, *r.learner, *([KEYS] if r.keys else [])])
        keys = None
        if r.keys:
            try:
                keys = tuple(json.loads(a[KEYS].tobytes().decode()))
            except (ValueError, UnicodeDecodeError):
                keys = None
            if keys is None or len(keys) != r.steps or not all(isinstance(k, str) for k in keys):
                raise damaged(self.path, f"{r.file}: run {run_id}: keys is not a JSON list of {r.steps} strings")
        return RunTrace(kind=r.kind, episode=self._episode(r, a), seed=r.seed, run_index=r.run_index, track=r.track,
                        source=r.source, driver=r.driver, source_names=r.source_names, extra=dict(r.extra),
                        keys=keys, **{n: a[n] for n in r.learner})

    def episodes(self, run_ids: Iterable[int]) -> dict[int, tuple[RunSummary, Episode]]:
        """The summary and episode (the arrays every run has, its outcome and metrics) of runs ``run_ids``."""
        rows = {i: self._row(i) for i in dict.fromkeys(run_ids)}
        return {i: (run_summary(r), self._episode(r, self._arrays(r, self.layout.run_arrays))) for i, r in rows.items()}

    def records(self, kind: str) -> list[dict]:
        """The payloads of the records of ``kind``, in the order they were put (``[]`` if none)."""
        return [p for k, p in self.state.records if k == kind]

    def numbered(self) -> list[tuple[int, str, dict]]:
        """The (number, kind, payload) of the records users name by number (:data:`~dwl_cli.store.schema.NUMBERED_RECORDS`)."""
        return numbered(self.state.records)


@contextmanager
def snapshot(path: Path) -> Iterator[Snapshot]:
    """The newest version of the store at ``path`` for the ``with`` block; StoreError if not a sound store."""
    yield Snapshot(Path(path), read_state(Path(path)))


@contextmanager
def snapshots(paths: Sequence[Path]) -> Iterator[list[Snapshot]]:
    yield [Snapshot(Path(p), read_state(Path(p))) for p in paths]


def store_exists(path: Path) -> bool:
    """Whether ``path`` has a log of at least one entry (not checked to be a sound store)."""
    return (Path(path) / "log").is_dir() and listing(Path(path))[0] != []


def _read(path: Path, part: Callable[[Snapshot], T]) -> T:
    with snapshot(path) as s:
        return part(s)


def read_summary(path: Path) -> StoreSummary:
    return _read(path, Snapshot.summary)


def read_all_points(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    return _read(path, Snapshot.all_points)


def read_points(path: Path, source: str) -> tuple[np.ndarray, np.ndarray]:
    return _read(path, lambda s: s.points(source))


def read_point_origins(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    return _read(path, Snapshot.point_origins)


def read_run(path: Path, run_id: int) -> RunTrace:
    return _read(path, lambda s: s.run(run_id))


def read_records(path: Path, kind: str) -> list[dict]:
    return _read(path, lambda s: s.records(kind))
