"""Reading a store: opening it (every h5py call guarded), its summary, points, runs and records, and
the raw view ``dwl check`` reads.

Readers take no lock: a transaction replaces the store file whole, so they see the old or the new
file, never a half-written one.  Reading refuses what no dwl writer produces with a
:class:`StoreError` naming the store and the field, so a hand-edited or damaged store fails as bad
input, never deep inside a computation: a group or dataset missing, of the other kind, or not kept
in the store file (a soft or external link, external storage, a virtual dataset); a shape, dtype or
attribute type other than the schema's; NaN or infinity.  A store open for writing (a transaction's
temp copy) must also be extendable: the datasets of the sources chunked with unlimited rows.  The checks
are :mod:`dwl_cli.store.values`' (which ``dwl check`` applies too).

**What is checked when.**  A store sealed by its last commit (:mod:`dwl_cli.store.seal`: nothing has
written to the file since) is read as sound where it is not read: its summary is the root, the sources
and the run index (:mod:`dwl_cli.store.index`), each checked; points, a run's arrays and records are
checked when they are read.  Any other store (edited, copied, of version 1) is checked in full: its
summary reads every run group's attributes (and, in version 2, checks the index against them) and every
record group, and a transaction also reads every point and every run before it yields
(:mod:`~dwl_cli.store.commit`), so every writer refuses such a store before it writes anything.  :func:`read_raw` reads the store
without them, as plain data (:func:`dwl_cli.store.verify.raw_group`), for ``dwl check``
(:mod:`dwl_cli.app.check`).

HDF5's own file locking is off (``locking=False``): it fails on many cluster file systems, and the
store's protocol (:mod:`dwl_cli.store.commit`) does not need it.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from pydantic import BaseModel, ValidationError

from dwl_cli import __version__
from dwl_cli.core.models import PolicyConfig, RobotConfig, TrackConfig
from dwl_cli.core.rules.base import RunOutcome
from dwl_cli.core.types import Episode, RunTrace
from dwl_cli.errors import InputError, StoreError
from dwl_cli.io.files import HDF5_SIGNATURE, read_signature
from dwl_cli.store import index
from dwl_cli.store.schema import (
    CONFIGS,
    FORMAT,
    GROUPS,
    INDEX,
    KEYS,
    LEARNER_ARRAYS,
    PAYLOAD,
    POINT_SETS,
    RUN_ARRAYS,
    RUN_INDEX,
    RUN_SCALARS,
    SUPPORTED_VERSIONS,
    Array,
    is_number_key,
    number_key,
)
from dwl_cli.store.values import (
    H5_ERRORS,
    NOTHING_STORED,
    Problems,
    RunAttrs,
    as_text,
    attributes,
    checked_array,
    checked_name,
    has_member,
    kind_of_member,
    layout_problem,
    member_of,
    member_problem,
    parse_json,
    root_schema,
    run_arrays,
    run_schema,
    source_schema,
    stored_of,
    values_of,
)
from dwl_cli.store.seal import is_sealed
from dwl_cli.store.verify import RawGroup, raw_group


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


# ---------------------------------------------------------------- opening
def check_path(path: Path) -> None:
    """Refuse a directory or a missing path with a StoreError saying what to pass instead."""
    if path.is_dir():
        raise StoreError(f"{path}: is a directory, not a dwl store. Pass the store file with --store.")
    if not path.exists():
        raise StoreError(f"{path}: no such store. Create one with `dwl demonstrate --store {path}` first.")


@contextmanager
def guard(path: Path) -> Iterator[None]:
    """Turn what h5py, json and pydantic raise on a damaged store into one StoreError."""
    try:
        yield
    except H5_ERRORS as e:
        raise StoreError(f"{path}: damaged dwl store ({e}). Restore it from a backup or start a new store.") from None


@contextmanager
def opened(file: Path, mode: str, path: Path) -> Iterator[h5py.File]:
    """``file`` (the store, or its temp copy) open and version-checked; errors name ``path``."""
    check_path(file)
    try:
        head = read_signature(file)
    except OSError as e:
        raise StoreError(f"{path}: cannot be read ({e.strerror}).") from None
    if head != HDF5_SIGNATURE:
        raise StoreError(f"{path}: not a dwl store (not an HDF5 file). Check the path or pass --store.")
    with guard(path):
        f = h5py.File(file, mode, locking=False)
    with f:
        with guard(path):
            if f.attrs.get("format") != FORMAT or "schema_version" not in f.attrs:
                raise StoreError(f"{path}: not a dwl store (no schema_version attribute). Check the path or pass --store.")
            if (v := int(f.attrs["schema_version"])) not in SUPPORTED_VERSIONS:
                raise StoreError(
                    f"{path}: the store has schema version {v}, but this dwl ({__version__}) reads schema versions "
                    f"{', '.join(map(str, SUPPORTED_VERSIONS))}; use the dwl that wrote it, or start a new store."
                )
        yield f


def version_of(f: h5py.File) -> int:
    """The schema version of an open store (checked by :func:`opened`)."""
    return int(f.attrs["schema_version"])


def trusted(f: h5py.File, real: Path, st: os.stat_result | None) -> bool:
    """Whether the open store ``f``, the file ``real`` as ``fstat`` gave ``st``, is sealed by its last commit
    (:mod:`dwl_cli.store.seal`) and has a run index: then it is read as sound where it is not read."""
    return st is not None and version_of(f) >= 2 and is_sealed(real, st)


def _opened_stat(f: h5py.File) -> os.stat_result | None:
    """``fstat`` of the file HDF5 opened (None if the driver does not say)."""
    try:
        return os.fstat(f.id.get_vfd_handle())
    except (OSError, TypeError, ValueError, RuntimeError):
        return None


@contextmanager
def _reading(path: Path) -> Iterator[h5py.File]:
    with opened(path, "r", path) as f, guard(path):
        yield f


@contextmanager
def _reading_trusted(path: Path) -> Iterator[tuple[h5py.File, bool]]:
    """The store open for reading, and whether it is sealed (:func:`trusted`)."""
    with _reading(path) as f:
        yield f, trusted(f, Path(os.path.realpath(path)), _opened_stat(f))


# ---------------------------------------------------------------- refusals
def _json(path: Path, what: str, text: Any) -> Any:
    """A stored JSON attribute parsed; a damaged-store StoreError naming it if it is not JSON dwl can read."""
    try:
        return parse_json(text)
    except ValueError as e:
        raise _damaged(path, f"{what} is not readable JSON ({e})") from None


def _config(model: type[BaseModel], f: h5py.File, name: str, path: Path) -> Any:
    try:
        return model.model_validate(_json(path, f"attribute {name}", f.attrs[name]))
    except ValidationError as e:
        err = e.errors()[0]
        where = ".".join(map(str, err["loc"]))
        raise StoreError(f"{path}: stored {name} settings are invalid ({where + ': ' if where else ''}{err['msg']}); "
                         "start a new store.") from None


def _damaged(path: Path, what: str) -> StoreError:
    return StoreError(f"{path}: damaged dwl store: {what}; no dwl writes that. "
                      f"Run `dwl check --store {path}` for the full list, and restore the store from a backup.")


damaged = _damaged


def _refuse(path: Path, p: Problems) -> None:
    """A damaged-store StoreError naming the first of the problems found, if any."""
    if p.items:
        raise _damaged(path, p.items[0] + (f" (and {len(p.items) - 1} more)" if len(p.items) > 1 else ""))


def _values(path: Path, field: str, a: Any, shape: tuple[int | None, ...]) -> np.ndarray:
    """Stored numbers checked like written ones (shape, finite), as a StoreError naming ``path``."""
    try:
        return checked_array(field, a, shape, tail="")
    except InputError as e:
        raise _damaged(path, str(e).rstrip(".")) from None


# ---------------------------------------------------------------- members and layouts, checked
def _want(path: Path, where: str, g: h5py.Group, name: str, want: str) -> Any:
    """Member ``name`` of ``g``, a ``want`` ("group" or "dataset") in this file; else a StoreError naming it."""
    item = member_of(g, name)
    if problem := member_problem(f"/{name}" if g.name == "/" else name, kind_of_member(item), want):
        raise _damaged(path, f"{where}: {problem}")
    return item


def _dataset(path: Path, where: str, g: h5py.Group, name: str, spec: Array, extendable: bool = False,
             **lengths: int | None) -> h5py.Dataset:
    """Dataset ``name`` of ``g``, stored as ``spec`` says (:func:`~dwl_cli.store.values.layout_problem`)."""
    ds = _want(path, where, g, name, "dataset")
    if problem := layout_problem(name, stored_of(ds), spec, extendable, **lengths):
        raise _damaged(path, f"{where}: {problem}")
    return ds


def _array(path: Path, where: str, g: h5py.Group, name: str, spec: Array, **lengths: int | None) -> np.ndarray:
    """The values of dataset ``name`` of ``g``, stored as ``spec`` says (as :func:`_dataset` checks it)."""
    ds = _want(path, where, g, name, "dataset")
    if problem := layout_problem(name, stored := stored_of(ds), spec, False, **lengths):
        raise _damaged(path, f"{where}: {problem}")
    return values_of(ds, stored)


def _has(g: h5py.Group, name: str) -> bool:
    return has_member(g, name)


def _group(f: h5py.File, path: Path, name: str) -> h5py.Group:
    """The group ``name`` of :data:`~dwl_cli.store.schema.GROUPS` under the root."""
    return _want(path, "store", f, name, "group")


def _members(path: Path, g: h5py.Group) -> list[tuple[str, h5py.Group]]:
    """The members of ``g`` (/sources, /runs, /records or a kind of record), each a group in this file."""
    out = []
    for name in g:
        if as_text(name) is None:
            raise _damaged(path, f"{g.name}: the name {name!r} is not UTF-8 text")
        out.append((name, _want(path, g.name, g, name, "group")))
    return out


def _numbered(path: Path, g: h5py.Group, what: str) -> list[tuple[int, h5py.Group]]:
    """The members of ``g`` (/runs, or a kind of record) by number: groups named by six-digit numbers."""
    out = []
    for key, member in _members(path, g):
        if not is_number_key(key):
            raise _damaged(path, f"{g.name}: {key!r} is not a six-digit {what} number")
        out.append((int(key), member))
    return sorted(out, key=lambda t: t[0])


# ---------------------------------------------------------------- the parts of an open store
def _sources(f: h5py.File, path: Path) -> list[tuple[str, h5py.Group, tuple]]:
    """(name, group, (kind, order, introduced_run, log_weight)) of every source, in insertion order."""
    out = []
    for name, g in _members(path, _group(f, path, "sources")):
        attrs = source_schema(p := Problems(), f"source '{name}'", attributes(g))
        _refuse(path, p)
        out.append((name, g, attrs))
    return sorted(out, key=lambda t: t[2][1])


def source_groups(f: h5py.File, path: Path) -> list[tuple[str, h5py.Group]]:
    """The source groups, in insertion order, their attributes checked."""
    return [(name, g) for name, g, _ in _sources(f, path)]


def source_group(f: h5py.File, name: str, path: Path) -> h5py.Group:
    """The group of source ``name``; an InputError listing the sources if there is none."""
    sources = _group(f, path, "sources")
    if not _has(sources, name):
        raise InputError(f"{path}: no source '{name}' (the store has: {', '.join(sources) or 'none'}).")
    return _want(path, "/sources", sources, name, "group")


def _run_attrs(g: h5py.Group, path: Path, run_id: int) -> tuple[dict[str, Any], RunAttrs]:
    """The attributes of run ``run_id``, their types checked (:func:`~dwl_cli.store.values.run_schema`)."""
    a = attributes(g)
    attrs = run_schema(p := Problems(), f"run {run_id}", a)
    _refuse(path, p)
    return a, attrs


def _summary(a: dict[str, Any], attrs: RunAttrs) -> RunSummary:
    return RunSummary(source=a["source"] or None, **{k: t(a[k]) for k, t in RUN_SCALARS.items()},
                      extra=attrs.extra or {})


def run_summary(g: h5py.Group, path: Path, run_id: int) -> RunSummary:
    """The summary of run ``run_id`` from its group's attributes."""
    return _summary(*_run_attrs(g, path, run_id))


def _source_info(name: str, g: h5py.Group, attrs: tuple, path: Path, extendable: bool) -> SourceInfo:
    where = f"source '{name}'"
    n = _dataset(path, where, g, "obs", POINT_SETS["obs"], extendable).shape[0]
    for ds, spec in POINT_SETS.items():
        _dataset(path, where, g, ds, spec, extendable, n=n)
    kind, _, intro, w = attrs
    return SourceInfo(name=name, kind=kind, description=g.attrs["description"],
                      introduced_run=None if intro < 0 else intro, n_points=int(n), log_weight=w)


def _index_rows(f: h5py.File, path: Path) -> list[tuple[dict, RunAttrs]]:
    """The rows of the run index, each checked (:func:`~dwl_cli.store.index.row_problems`), in run order."""
    ds = _dataset(path, "store", f, RUN_INDEX, INDEX, f.mode != "r")
    out = []
    for i, text in enumerate(ds[()]):
        try:
            row = index.parse_row(text)
        except ValueError as e:
            raise _damaged(path, f"run_index row {i}: not a JSON object ({e})") from None
        attrs = index.row_problems(p := Problems(), i + 1, row)
        _refuse(path, p)
        out.append((row, attrs))
    return out


def _sealed_runs(f: h5py.File, path: Path) -> tuple[RunSummary, ...]:
    """The summaries of every run from the run index of a sealed store, whose rows were checked as they were
    written: parsed in one go, only what cannot be read refused (a store damaged under its seal)."""
    texts = _dataset(path, "store", f, RUN_INDEX, INDEX, f.mode != "r")[()]
    try:
        rows = json.loads(b"[" + b",".join(t if isinstance(t, bytes) else str(t).encode() for t in texts) + b"]")
        extras = json.loads("[" + ",".join(row["extra"] for row in rows) + "]")
        runs = tuple(RunSummary(row["run_id"], row["kind"], row["source"] or None, row["driver"], int(row["seed"]),
                                row["run_index"], row["outcome"], row["steps"], float(row["distance"]),
                                float(row["mean_speed"]), float(row["reward"]), extra)
                     for row, extra in zip(rows, extras))
        if not all(isinstance(x, dict) for x in extras):
            raise TypeError("an extra is not a JSON object")
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        raise _damaged(path, f"run_index cannot be read ({type(e).__name__}: {e})") from None
    if [r.run_id for r in runs] != list(range(1, len(runs) + 1)):
        raise _damaged(path, "run_index: rows not numbered 1, 2, ...")
    return runs


def run_summaries(f: h5py.File, path: Path, sealed: bool = False) -> tuple[RunSummary, ...]:
    """The summaries of every run, by id.

    ``sealed`` (:func:`trusted`): from the run index alone.  Otherwise from every run group's attributes,
    checked, with the records' groups (what put_record extends); in version 2 the index must say what
    the run groups say, each row checked as a run's attributes are.
    """
    if sealed:
        return _sealed_runs(f, path)
    groups = [(run_id, *_run_attrs(g, path, run_id)) for run_id, g in _numbered(path, f["runs"], "run")]
    for _, g in _members(path, f["records"]):
        _numbered(path, g, "record")
    if version_of(f) >= 2:
        rows = _index_rows(f, path)
        if len(rows) != len(groups) or [a["run_id"] for _, a, _ in groups] != list(range(1, len(rows) + 1)):
            raise _damaged(path, f"run_index has {len(rows)} rows for runs {[run_id for run_id, _, _ in groups][:5]}..., "
                                 "expected one row per run, runs numbered 1, 2, ...")
        for (row, _), (run_id, a, _) in zip(rows, groups):
            if differs := index.disagreement(row, a):
                raise _damaged(path, f"run {run_id}: {differs}")
    return tuple(_summary(a, attrs) for _, a, attrs in groups)


def summary_of(f: h5py.File, path: Path, runs: tuple[RunSummary, ...] | None = None,
               sealed: bool = False) -> StoreSummary:
    """The store's summary; ``runs``, when given, stands for reading every run's attributes again.

    Checks the layout against the schema first: the groups, every source's attributes and datasets,
    and (unless ``runs`` is given) the runs as :func:`run_summaries` reads them (``sealed``: the run index
    alone); in a store open for writing, that the sources' datasets can be extended.
    """
    root_schema(p := Problems(), dict(f.attrs))
    _refuse(path, p)
    for name in GROUPS:
        _group(f, path, name)
    extendable = f.mode != "r"
    infos = tuple(_source_info(name, g, attrs, path, extendable) for name, g, attrs in _sources(f, path))
    if runs is None:
        runs = run_summaries(f, path, sealed)
    track, robot, policy = (_config(model, f, name, path) for name, model in CONFIGS.items())
    return StoreSummary(
        path=path, schema_version=int(f.attrs["schema_version"]), dwl_version=str(f.attrs["dwl_version"]),
        created=str(f.attrs["created"]), track=track, robot=robot, policy=policy, sources=infos, runs=runs,
        written_by=str(f.attrs.get("written_by", "")),
    )


def _points(name: str, g: h5py.Group, path: Path) -> tuple[np.ndarray, np.ndarray]:
    where = f"source '{name}'"
    obs = _array(path, where, g, "obs", POINT_SETS["obs"])
    act = _array(path, where, g, "act", POINT_SETS["act"], n=obs.shape[0])
    return (_values(path, f"{where}: obs", obs, POINT_SETS["obs"].shape_for()),
            _values(path, f"{where}: act", act, POINT_SETS["act"].shape_for(n=obs.shape[0])))


def _origins(name: str, g: h5py.Group, path: Path) -> tuple[np.ndarray, np.ndarray]:
    where = f"source '{name}'"
    run = _array(path, where, g, "origin_run", POINT_SETS["origin_run"])
    return run, _array(path, where, g, "origin_step", POINT_SETS["origin_step"], n=run.shape[0])


def points_of(f: h5py.File, path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{source: (obs (n, 5), act (n, 2))}`` for every source, checked, in insertion order."""
    return {name: _points(name, g, path) for name, g in source_groups(f, path)}


def run_of(f: h5py.File, path: Path, run_id: int) -> RunTrace:
    """The full trace of run ``run_id``, checked as a writer checks it."""
    runs = _group(f, path, "runs")
    if not _has(runs, key := number_key(run_id)):
        raise InputError(f"{path}: no run {run_id} (the store has {len(runs)} runs). Check the run id.")
    g, where = _want(path, "/runs", runs, key, "group"), f"run {run_id}"
    a, attrs = _run_attrs(g, path, run_id)
    s = _summary(a, attrs)
    obs = _array(path, where, g, "obs", RUN_ARRAYS["obs"])
    k = obs.shape[0]
    arrays = {"obs": obs} | {name: _array(path, where, g, name, spec, k=k)
                             for name, spec in RUN_ARRAYS.items() if name != "obs"}
    names = attrs.names or ()
    opt = {name: _array(path, where, g, name, spec, k=k, m=len(names))
           for name, spec in LEARNER_ARRAYS.items() if _has(g, name)}
    keys = _dataset(path, where, g, "keys", KEYS, k=k).asstr()[()] if _has(g, "keys") else None
    episode = Episode(**arrays, outcome=s.outcome, distance=s.distance, mean_speed=s.mean_speed,  # type: ignore[arg-type]
                      reward=s.reward)
    trace = RunTrace(kind=s.kind, episode=episode, seed=s.seed, run_index=s.run_index,  # type: ignore[arg-type]
                     track=a["track"], source=s.source, driver=s.driver, source_names=names, extra=attrs.extra or {},
                     keys=None if keys is None else tuple(map(str, keys)), **opt)
    try:
        run_arrays(trace)  # what a writer checks, checked again on the way in
    except InputError as e:
        raise _damaged(path, f"stored run {run_id}: {str(e).removesuffix(NOTHING_STORED).rstrip('.')}") from None
    return trace


def records_of(f: h5py.File, path: Path, kind: str) -> list[dict]:
    """The payloads of the records of ``kind``, in the order they were put."""
    records = _group(f, path, "records")
    if not _has(records, kind):
        return []
    return [_json(path, f"record {kind} {number_key(n)}: attribute {PAYLOAD}", g.attrs.get(PAYLOAD))
            for n, g in _numbered(path, _want(path, "/records", records, kind, "group"), "record")]


# ---------------------------------------------------------------- the public readers
def store_exists(path: Path) -> bool:
    """Whether ``path`` is an existing file (not checked to be a valid store)."""
    return Path(path).is_file()


def read_summary(path: Path) -> StoreSummary:
    """Configs, sources and run summaries of the store at ``path``."""
    with _reading_trusted(Path(path)) as (f, sealed):
        return summary_of(f, Path(path), sealed=sealed)


def read_points(path: Path, source_name: str) -> tuple[np.ndarray, np.ndarray]:
    """The points of ``source_name``: obs (n, 5) float64 and act (n, 2) float64."""
    with _reading(Path(path)) as f:
        return _points(source_name, source_group(f, source_name, Path(path)), Path(path))


def read_all_points(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{source: (obs (n, 5), act (n, 2))}`` for every source, in insertion order."""
    with _reading(Path(path)) as f:
        return points_of(f, Path(path))


def read_origins(path: Path) -> dict[str, np.ndarray]:
    """``{source: origin_run (n,) int64}``: the run each point was taken from (-1 for none)."""
    with _reading(Path(path)) as f:
        return {name: _origins(name, g, Path(path))[0] for name, g in source_groups(f, Path(path))}


def read_point_origins(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{source: (origin_run (n,) int64, origin_step (n,) int64)}``: where each point was taken (-1 = none)."""
    with _reading(Path(path)) as f:
        return {name: _origins(name, g, Path(path)) for name, g in source_groups(f, Path(path))}


def read_run(path: Path, run_id: int) -> RunTrace:
    """The full trace of run ``run_id``, as it was given to :meth:`Transaction.add_run`."""
    with _reading(Path(path)) as f:
        return run_of(f, Path(path), run_id)


def read_runs(path: Path, run_ids: Iterable[int]) -> dict[int, RunTrace]:
    """The full traces of runs ``run_ids`` (each checked as :func:`read_run` checks it), read in one opening."""
    with _reading(Path(path)) as f:
        return {run_id: run_of(f, Path(path), run_id) for run_id in dict.fromkeys(run_ids)}


def read_records(path: Path, kind: str) -> list[dict]:
    """The payloads of the records of ``kind``, in the order they were put (``[]`` if none)."""
    checked_name("record kind", kind)
    with _reading(Path(path)) as f:
        return records_of(f, Path(path), kind)


def read_raw(path: Path) -> RawGroup:
    """The whole store as plain data, without the checks of the other readers (for ``dwl check``).

    Refuses (StoreError) only what cannot be read at all: a missing path, a directory, a file that
    is not HDF5 or not a dwl store, a schema version this dwl does not read, unreadable HDF5.
    """
    with _reading(Path(path)) as f:
        return raw_group(f["/"])
