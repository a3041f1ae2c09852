"""The parts of an open store: its summary, points, where the points came from, runs and records, each
read from an open file (looked into through :mod:`dwl_cli.store.access`) and checked.  The store is
opened by :func:`~dwl_cli.store.snapshot.snapshot` (the public readers, ``read_summary`` and the
others, are one part of a snapshot each) and, for writing, by :mod:`~dwl_cli.store.commit`.

Readers hold a shared ``flock`` on the store file while it is open (:func:`~dwl_cli.store.journal.read_lock`,
taken by :func:`~dwl_cli.store.access.opened`): a commit in place never patches a file a reader has open
(it copies instead), so they see the old or the new version, never a half-written one; every part read
from one snapshot is of one version.  Reading refuses what no dwl writer produces with a
:class:`StoreError` naming the store and the field, so a hand-edited or damaged store fails as bad
input, never deep inside a computation: a group or dataset missing, of the other kind, or not kept
in the store file (a soft or external link, external storage, a virtual dataset); a shape, dtype or
attribute type other than the schema's; NaN or infinity.  A store open for writing (a transaction's
overlay) must also be extendable: the datasets of the sources chunked with unlimited rows.  The checks
are :mod:`dwl_cli.store.values`' (which ``dwl check`` applies too).

**What is checked when.**  A store sealed by its last commit (:mod:`dwl_cli.store.seal`: nothing has
written to the file since) is read as sound where it is not read: its summary is the root, the sources
and the run index (:mod:`dwl_cli.store.index`), each checked; points, a run's arrays and records are
checked when they are read.  Any other store (edited, copied, of version 1) is checked in full: its
summary reads every run group's attributes (and, in version 2, checks the index against them) and every
record group, and a transaction also reads every point and every run before it yields
(:mod:`~dwl_cli.store.commit`), so every writer refuses such a store before it writes anything.
:func:`~dwl_cli.store.snapshot.read_raw` reads the store without these checks, as plain data
(:func:`dwl_cli.store.verify.raw_group`), for ``dwl check`` (:mod:`dwl_cli.app.check`).

HDF5's own file locking is off (``locking=False``): it fails on many cluster file systems, and the
store's protocol (:mod:`dwl_cli.store.commit`) does not need it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from dwl_cli.core.models import PolicyConfig, RobotConfig, TrackConfig
from dwl_cli.core.rules.base import RunOutcome
from dwl_cli.core.types import Episode, RunTrace
from dwl_cli.errors import InputError, StoreError
from dwl_cli.store import index
from dwl_cli.store.access import (
    array,
    config,
    damaged,
    dataset,
    group,
    has,
    json_attr,
    members,
    numbered,
    refuse,
    stored_values,
    version_of,
    want,
)
from dwl_cli.store.schema import (
    CONFIGS,
    GROUPS,
    INDEX,
    KEYS,
    LEARNER_ARRAYS,
    PAYLOAD,
    POINT_SETS,
    RUN_ARRAYS,
    RUN_INDEX,
    RUN_SCALARS,
    number_key,
)
from dwl_cli.store.values import (
    NOTHING_STORED,
    Problems,
    RunAttrs,
    attributes,
    root_schema,
    run_arrays,
    run_schema,
    source_schema,
    values_of,
)


@dataclass(frozen=True)
class SourceInfo:
    """A data source: ``n_points`` stored points and its current (finite) log-weight."""

    name: str
    kind: str
    description: str
    introduced_run: int | None
    n_points: int
    log_weight: float


@dataclass(frozen=True)
class RunSummary:
    """The scalars of one stored run (its arrays are read with :func:`read_run`)."""

    run_id: int
    kind: str
    source: str | None
    driver: str
    seed: int
    run_index: int
    outcome: str
    steps: int
    distance: float
    mean_speed: float
    reward: float
    extra: dict[str, str] = field(default_factory=dict, compare=False)
    """A learner run's record of its update (rule, eta, entry, select, gamma; driver under run selection)."""

    def history_entry(self) -> RunOutcome:
        """This run as a weight rule's history sees it (:class:`~dwl_cli.core.rules.RunOutcome`)."""
        return RunOutcome(self.reward, self.outcome == "success", self.extra.get("driver") or None)


@dataclass(frozen=True)
class StoreSummary:
    """Everything in a store except the arrays: sources in insertion order, runs by id."""

    path: Path
    schema_version: int
    dwl_version: str
    created: str
    track: TrackConfig
    robot: RobotConfig
    policy: PolicyConfig
    sources: tuple[SourceInfo, ...]
    runs: tuple[RunSummary, ...]
    written_by: str = ""

    @property
    def source_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.sources)

    @property
    def log_weights(self) -> dict[str, float]:
        return {s.name: s.log_weight for s in self.sources}


# ---------------------------------------------------------------- the parts of an open store
def _sources(f: h5py.File, path: Path) -> list[tuple[str, h5py.Group, tuple]]:
    """(name, group, (kind, order, introduced_run, log_weight)) of every source, in insertion order."""
    out = []
    for name, g in members(path, group(f, path, "sources")):
        attrs = source_schema(p := Problems(), f"source '{name}'", attributes(g))
        refuse(path, p)
        out.append((name, g, attrs))
    return sorted(out, key=lambda t: t[2][1])


def source_groups(f: h5py.File, path: Path) -> list[tuple[str, h5py.Group]]:
    """The source groups, in insertion order, their attributes checked."""
    return [(name, g) for name, g, _ in _sources(f, path)]


def source_group(f: h5py.File, name: str, path: Path) -> h5py.Group:
    """The group of source ``name``; an InputError listing the sources if there is none."""
    sources = group(f, path, "sources")
    if not has(sources, name):
        raise InputError(f"{path}: no source '{name}' (the store has: {', '.join(sources) or 'none'}).")
    return want(path, "/sources", sources, name, "group")


def _run_attrs(f: h5py.File, g: h5py.Group, path: Path, run_id: int,
               rows: Any = None) -> tuple[dict[str, Any], RunAttrs]:
    """The attributes of run ``run_id`` (its row of the run index, from ``rows`` when the caller has read
    them, :func:`index_texts`: never in version 1; in version 1, its group's attributes), their types checked
    (:func:`~dwl_cli.store.values.run_schema`)."""
    if rows is not None or version_of(f) >= 2:
        if rows is not None:
            if not 1 <= run_id <= len(rows):
                raise damaged(path, f"run {run_id}: no row in the run index, which has {len(rows)}")
            return _checked_row(path, run_id, rows[run_id - 1])
        return _index_row(f, path, run_id)
    a = attributes(g)
    attrs = run_schema(p := Problems(), f"run {run_id}", a)
    refuse(path, p)
    return a, attrs


def _index_row(f: h5py.File, path: Path, run_id: int) -> tuple[dict, RunAttrs]:
    """Run ``run_id``'s row of the run index, checked."""
    texts = index_texts(f, path)
    if not 1 <= run_id <= len(texts):
        raise damaged(path, f"run {run_id}: no row in the run index, which has {len(texts)}")
    return _checked_row(path, run_id, texts[run_id - 1])


def _checked_row(path: Path, run_id: int, text: Any) -> tuple[dict, RunAttrs]:
    try:
        row = index.parse_row(text)
    except ValueError as e:
        raise damaged(path, f"run_index row {run_id - 1}: not a JSON object ({e})") from None
    attrs = index.row_problems(p := Problems(), run_id, row)
    refuse(path, p)
    return row, attrs


def _summary(a: dict[str, Any], attrs: RunAttrs) -> RunSummary:
    return RunSummary(source=a["source"] or None, **{k: t(a[k]) for k, t in RUN_SCALARS.items()},
                      extra=attrs.extra or {})


def _source_info(name: str, g: h5py.Group, attrs: tuple, path: Path, extendable: bool) -> SourceInfo:
    where = f"source '{name}'"
    n = dataset(path, where, g, "obs", POINT_SETS["obs"], extendable).shape[0]
    for ds, spec in POINT_SETS.items():
        dataset(path, where, g, ds, spec, extendable, n=n)
    kind, _, intro, w = attrs
    return SourceInfo(name=name, kind=kind, description=g.attrs["description"],
                      introduced_run=None if intro < 0 else intro, n_points=int(n), log_weight=w)


def _index_rows(f: h5py.File, path: Path) -> list[tuple[dict, RunAttrs]]:
    """The rows of the run index, each checked (:func:`~dwl_cli.store.index.row_problems`), in run order."""
    return [_checked_row(path, i + 1, text) for i, text in enumerate(index_texts(f, path))]


def _sealed_runs(f: h5py.File, path: Path) -> tuple[RunSummary, ...]:
    """The summaries of every run from the run index of a sealed store, whose rows were checked as they were
    written: parsed in one go, only what cannot be read refused (a store damaged under its seal)."""
    texts = index_texts(f, path)
    try:
        rows = json.loads(b"[" + b",".join(texts) + b"]")
        extras = json.loads("[" + ",".join(row["extra"] for row in rows) + "]")
        runs = tuple(RunSummary(row["run_id"], row["kind"], row["source"] or None, row["driver"], int(row["seed"]),
                                row["run_index"], row["outcome"], row["steps"], float(row["distance"]),
                                float(row["mean_speed"]), float(row["reward"]), extra)
                     for row, extra in zip(rows, extras))
        if not all(isinstance(x, dict) for x in extras):
            raise TypeError("an extra is not a JSON object")
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        raise damaged(path, f"run_index cannot be read ({type(e).__name__}: {e})") from None
    if [r.run_id for r in runs] != list(range(1, len(runs) + 1)):
        raise damaged(path, "run_index: rows not numbered 1, 2, ...")
    return runs


def run_summaries(f: h5py.File, path: Path, sealed: bool = False) -> tuple[RunSummary, ...]:
    """The summaries of every run, by id: the rows of the run index (in version 1, the run groups' attributes).

    ``sealed`` (:func:`trusted`): from the run index alone, read in one go.  Otherwise every row is
    checked as a run's attributes are, and so are the groups under /runs and the records' groups (what
    add_run and put_record extend): groups named by six-digit numbers, the runs' 1, 2, ... one per row.
    """
    if sealed:
        return _sealed_runs(f, path)
    groups = numbered(path, f["runs"], "run")
    for _, g in members(path, f["records"]):
        numbered(path, g, "record")
    if version_of(f) < 2:
        return tuple(_summary(*_run_attrs(f, g, path, run_id)) for run_id, g in groups)
    rows = _index_rows(f, path)
    if (ids := [run_id for run_id, _ in groups]) != list(range(1, len(rows) + 1)):
        raise damaged(path, f"/runs: runs {ids[:3]}...{ids[-3:]} for the {len(rows)} rows of the run index, "
                            "expected runs 1, 2, ... one per row")
    return tuple(_summary(row, attrs) for row, attrs in rows)


def summary_of(f: h5py.File, path: Path, runs: tuple[RunSummary, ...] | None = None,
               sealed: bool = False) -> StoreSummary:
    """The store's summary; ``runs``, when given, stands for reading every run's attributes again.

    Checks the layout against the schema first: the groups, every source's attributes and datasets,
    and (unless ``runs`` is given) the runs as :func:`run_summaries` reads them (``sealed``: the run index
    alone); in a store open for writing, that the sources' datasets can be extended.
    """
    root_schema(p := Problems(), dict(f.attrs))
    refuse(path, p)
    for name in GROUPS:
        group(f, path, name)
    extendable = f.mode != "r"
    infos = tuple(_source_info(name, g, attrs, path, extendable) for name, g, attrs in _sources(f, path))
    if runs is None:
        runs = run_summaries(f, path, sealed)
    track, robot, policy = (config(model, f, name, path) for name, model in CONFIGS.items())
    return StoreSummary(
        path=path, schema_version=int(f.attrs["schema_version"]), dwl_version=str(f.attrs["dwl_version"]),
        created=str(f.attrs["created"]), track=track, robot=robot, policy=policy, sources=infos, runs=runs,
        written_by=str(f.attrs.get("written_by", "")),
    )


def _points(name: str, g: h5py.Group, path: Path) -> tuple[np.ndarray, np.ndarray]:
    where = f"source '{name}'"
    obs = array(path, where, g, "obs", POINT_SETS["obs"])
    act = array(path, where, g, "act", POINT_SETS["act"], n=obs.shape[0])
    return (stored_values(path, f"{where}: obs", obs, POINT_SETS["obs"].shape_for()),
            stored_values(path, f"{where}: act", act, POINT_SETS["act"].shape_for(n=obs.shape[0])))


def _origins(name: str, g: h5py.Group, path: Path) -> tuple[np.ndarray, np.ndarray]:
    where = f"source '{name}'"
    run = array(path, where, g, "origin_run", POINT_SETS["origin_run"])
    return run, array(path, where, g, "origin_step", POINT_SETS["origin_step"], n=run.shape[0])


def points_of(f: h5py.File, path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{source: (obs (n, 5), act (n, 2))}`` for every source, checked, in insertion order."""
    return {name: _points(name, g, path) for name, g in source_groups(f, path)}


_CHECK_ROWS = 1 << 16  # points read at a time by check_points


def check_points(f: h5py.File, path: Path) -> None:
    """Refuse what :func:`points_of` refuses (the same StoreError), reading at most ``_CHECK_ROWS`` points of
    a source at a time instead of every point at once (for a transaction's check of a big store)."""
    for name, g in source_groups(f, path):
        where = f"source '{name}'"
        obs = dataset(path, where, g, "obs", POINT_SETS["obs"])
        act = dataset(path, where, g, "act", POINT_SETS["act"], n=obs.shape[0])
        for lo in range(0, obs.shape[0], _CHECK_ROWS):
            if not (np.isfinite(obs[lo : lo + _CHECK_ROWS]).all() and np.isfinite(act[lo : lo + _CHECK_ROWS]).all()):
                _points(name, g, path)  # raises, naming the first bad value as it does


def _run_group(f: h5py.File, path: Path, run_id: int) -> h5py.Group:
    runs = group(f, path, "runs")
    if not has(runs, key := number_key(run_id)):
        raise InputError(f"{path}: no run {run_id} (the store has {len(runs)} runs). Check the run id.")
    return want(path, "/runs", runs, key, "group")


def _episode(path: Path, g: h5py.Group, where: str, s: RunSummary) -> Episode:
    """The episode of a run group (the arrays every run has), each array checked as it is read."""
    obs = array(path, where, g, "obs", RUN_ARRAYS["obs"])
    k = obs.shape[0]
    arrays = {"obs": obs} | {name: array(path, where, g, name, spec, k=k)
                             for name, spec in RUN_ARRAYS.items() if name != "obs"}
    return Episode(**arrays, outcome=s.outcome, distance=s.distance, mean_speed=s.mean_speed,  # type: ignore[arg-type]
                   reward=s.reward)


def _refused_run(path: Path, run_id: int, e: InputError) -> StoreError:
    return damaged(path, f"stored run {run_id}: {str(e).removesuffix(NOTHING_STORED).rstrip('.')}")


def run_of(f: h5py.File, path: Path, run_id: int, rows: Any = None) -> RunTrace:
    """The full trace of run ``run_id``, checked as a writer checks it (``rows``: the run index, if the caller
    has read it)."""
    g, where = _run_group(f, path, run_id), f"run {run_id}"
    a, attrs = _run_attrs(f, g, path, run_id, rows)
    s = _summary(a, attrs)
    episode = _episode(path, g, where, s)
    k, names = episode.obs.shape[0], attrs.names or ()
    opt = {name: array(path, where, g, name, spec, k=k, m=len(names))
           for name, spec in LEARNER_ARRAYS.items() if has(g, name)}
    keys = dataset(path, where, g, "keys", KEYS, k=k).asstr()[()] if has(g, "keys") else None
    trace = RunTrace(kind=s.kind, episode=episode, seed=s.seed, run_index=s.run_index,  # type: ignore[arg-type]
                     track=a["track"], source=s.source, driver=s.driver, source_names=names, extra=attrs.extra or {},
                     keys=None if keys is None else tuple(map(str, keys)), **opt)
    try:
        run_arrays(trace)  # what a writer checks, checked again on the way in
    except InputError as e:
        raise _refused_run(path, run_id, e) from None
    return trace


def index_texts(f: h5py.File, path: Path) -> list[bytes] | None:
    """Every row of the run index, as stored (None in version 1): one read of its bytes, its lines split."""
    if version_of(f) < 2:
        return None
    data = values_of(dataset(path, "store", f, RUN_INDEX, INDEX, f.mode != "r"))
    try:
        return index.rows_of(data)
    except ValueError as e:
        raise damaged(path, f"run_index: not lines of UTF-8 text ({e})") from None


def episode_of(f: h5py.File, path: Path, run_id: int, rows: Any = None) -> tuple[RunSummary, Episode]:
    """The summary and episode (the arrays every run has, not the learner's) of run ``run_id``, checked as
    :func:`run_of` checks them (``rows``: the run index, if the caller has read it)."""
    g = _run_group(f, path, run_id)
    s = _summary(*_run_attrs(f, g, path, run_id, rows))
    episode = _episode(path, g, f"run {run_id}", s)
    try:
        run_arrays(RunTrace(kind=s.kind, episode=episode, seed=s.seed, run_index=s.run_index,  # type: ignore[arg-type]
                            track="", source=s.source, driver=s.driver))
    except InputError as e:
        raise _refused_run(path, run_id, e) from None
    return s, episode


def origins_of(f: h5py.File, path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{source: (origin_run (n,) int64, origin_step (n,) int64)}`` for every source, in insertion order."""
    return {name: _origins(name, g, path) for name, g in source_groups(f, path)}


def source_points(f: h5py.File, path: Path, name: str) -> tuple[np.ndarray, np.ndarray]:
    """The points of source ``name`` (obs (n, 5), act (n, 2)), checked; an InputError if there is none."""
    return _points(name, source_group(f, name, path), path)


def records_of(f: h5py.File, path: Path, kind: str) -> list[dict]:
    """The payloads of the records of ``kind``, in the order they were put."""
    records = group(f, path, "records")
    if not has(records, kind):
        return []
    return [json_attr(path, f"record {kind} {number_key(n)}: attribute {PAYLOAD}", g.attrs.get(PAYLOAD))
            for n, g in numbered(path, want(path, "/records", records, kind, "group"), "record")]


