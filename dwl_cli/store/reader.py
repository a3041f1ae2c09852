"""Reading a store: opening it (every h5py call guarded), its summary, points, runs and records, and
the raw view ``dwl check`` reads.

Readers take no lock: a transaction replaces the store file whole, so they see the old or the new
file, never a half-written one.  Reading refuses what no dwl writer produces (NaN or infinity,
wrong shapes or dtypes of the points and runs) with a :class:`StoreError` naming the store and the
field, so a hand-edited or damaged store fails as bad input, never deep inside a computation.
:func:`read_raw` reads the store without those checks, for ``dwl check`` (:mod:`dwl_cli.app.check`).

HDF5's own file locking is off (``locking=False``): it fails on many cluster file systems, and the
store's protocol (:mod:`dwl_cli.store.commit`) does not need it.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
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
from dwl_cli.io.loaders import parser_limit
from dwl_cli.store.schema import (
    CONFIGS,
    FORMAT,
    LEARNER_ARRAYS,
    PAYLOAD,
    POINT_SETS,
    RUN_SCALARS,
    SUPPORTED_VERSIONS,
    number_key,
)
from dwl_cli.store.values import NOTHING_STORED, checked_array, checked_name, run_arrays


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


@dataclass(frozen=True)
class RawGroup:
    """One HDF5 group as plain data: its attributes, its datasets (arrays; strings as ``str`` objects)
    and its subgroups, by name."""

    attrs: dict[str, Any]
    arrays: dict[str, np.ndarray]
    groups: dict[str, RawGroup]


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
    except (OSError, KeyError, ValueError, TypeError) as e:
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


@contextmanager
def _reading(path: Path) -> Iterator[h5py.File]:
    with opened(path, "r", path) as f, guard(path):
        yield f


# ---------------------------------------------------------------- the parts of an open store
def _json(path: Path, what: str, text: Any) -> Any:
    """A stored JSON attribute parsed; a damaged-store StoreError naming it if it is not JSON dwl can read."""
    try:
        return json.loads(text)
    except (RecursionError, ValueError, TypeError) as e:
        raise _damaged(path, f"{what} is not readable JSON ({parser_limit(e) or type(e).__name__})") from None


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


def _stored(path: Path, field: str, a: Any, shape: tuple[int | None, ...], ints: bool = False) -> np.ndarray:
    """A stored array checked like a written one (shape, dtype, finite), as a StoreError naming ``path``."""
    try:
        return checked_array(field, a, shape, ints, tail="")
    except InputError as e:
        raise _damaged(path, str(e).rstrip(".")) from None


def source_groups(f: h5py.File) -> list[tuple[str, h5py.Group]]:
    """The source groups, in insertion order."""
    return sorted(f["sources"].items(), key=lambda kv: int(kv[1].attrs["order"]))


def source_group(f: h5py.File, name: str, path: Path) -> h5py.Group:
    """The group of source ``name``; an InputError listing the sources if there is none."""
    if name not in f["sources"]:
        raise InputError(f"{path}: no source '{name}' (the store has: {', '.join(f['sources']) or 'none'}).")
    return f["sources"][name]


def run_summary(a: h5py.AttributeManager) -> RunSummary:
    """The summary of a run from its group's attributes."""
    try:
        extra = json.loads(a["extra"]) if "extra" in a else {}
    except (TypeError, ValueError, RecursionError):
        extra = {}
    return RunSummary(source=str(a["source"]) or None, **{k: t(a[k]) for k, t in RUN_SCALARS.items()},
                      extra=extra if isinstance(extra, dict) else {})


def _source_info(name: str, g: h5py.Group, path: Path) -> SourceInfo:
    n = g["obs"].shape[0] if len(g["obs"].shape) else -1
    for ds, spec in POINT_SETS.items():
        if g[ds].shape != (want := spec.shape_for(n=n)):
            raise _damaged(path, f"source '{name}': {ds} has shape {g[ds].shape}, expected {want}")
    return SourceInfo(name=name, kind=str(g.attrs["kind"]), description=str(g.attrs["description"]),
                      introduced_run=None if (r := int(g.attrs["introduced_run"])) < 0 else r, n_points=int(n),
                      log_weight=_stored(path, f"source '{name}': log_weight", g.attrs["log_weight"], ()).item())


def summary_of(f: h5py.File, path: Path, runs: tuple[RunSummary, ...] | None = None) -> StoreSummary:
    """The store's summary; ``runs``, when given, stands for reading every run's attributes again."""
    infos = tuple(_source_info(name, g, path) for name, g in source_groups(f))
    if runs is None:
        runs = tuple(run_summary(f["runs"][k].attrs) for k in sorted(f["runs"], key=int))
    track, robot, policy = (_config(model, f, name, path) for name, model in CONFIGS.items())
    return StoreSummary(
        path=path, schema_version=int(f.attrs["schema_version"]), dwl_version=str(f.attrs["dwl_version"]),
        created=str(f.attrs["created"]), track=track, robot=robot, policy=policy, sources=infos, runs=runs,
        written_by=str(f.attrs.get("written_by", "")),
    )


def _points(name: str, g: h5py.Group, path: Path) -> tuple[np.ndarray, np.ndarray]:
    obs = _stored(path, f"source '{name}': obs", g["obs"][()], POINT_SETS["obs"].shape_for())
    return obs, _stored(path, f"source '{name}': act", g["act"][()], POINT_SETS["act"].shape_for(n=obs.shape[0]))


def points_of(f: h5py.File, path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{source: (obs (n, 5), act (n, 2))}`` for every source, checked, in insertion order."""
    return {name: _points(name, g, path) for name, g in source_groups(f)}


def run_of(f: h5py.File, path: Path, run_id: int) -> RunTrace:
    """The full trace of run ``run_id``, checked as a writer checks it."""
    if (key := number_key(run_id)) not in f["runs"]:
        raise InputError(f"{path}: no run {run_id} (the store has {len(f['runs'])} runs). Check the run id.")
    g = f["runs"][key]
    s, a = run_summary(g.attrs), g.attrs
    opt = {name: g[name][()] for name in LEARNER_ARRAYS if name in g}
    episode = Episode(obs=g["obs"][()], act=g["act"][()], pose=g["pose"][()], speed=g["speed"][()],
                      progress=g["progress"][()], outcome=s.outcome,  # type: ignore[arg-type]
                      distance=s.distance, mean_speed=s.mean_speed, reward=s.reward)
    trace = RunTrace(kind=s.kind, episode=episode, seed=s.seed, run_index=s.run_index,  # type: ignore[arg-type]
                     track=str(a["track"]), source=s.source, driver=s.driver,
                     source_names=tuple(_json(path, f"run {run_id} source_names", a["source_names"])),
                     extra=_json(path, f"run {run_id} extra", a["extra"]),
                     keys=tuple(map(str, g["keys"].asstr()[()])) if "keys" in g else None, **opt)
    try:
        run_arrays(trace)  # what a writer checks, checked again on the way in
    except InputError as e:
        raise _damaged(path, f"stored run {run_id}: {str(e).removesuffix(NOTHING_STORED).rstrip('.')}") from None
    return trace


def records_of(f: h5py.File, kind: str) -> list[dict]:
    """The payloads of the records of ``kind``, in the order they were put."""
    g = f["records"].get(kind, {})
    return [json.loads(g[n].attrs[PAYLOAD]) for n in sorted(g, key=int)]


def _raw(g: h5py.Group) -> RawGroup:
    arrays, groups = {}, {}
    for name, item in g.items():
        if isinstance(item, h5py.Group):
            groups[name] = _raw(item)
        elif h5py.check_string_dtype(item.dtype) is not None:
            arrays[name] = np.array(item.asstr()[()], dtype=object)
        else:
            arrays[name] = item[()]
    return RawGroup(attrs=dict(g.attrs), arrays=arrays, groups=groups)


# ---------------------------------------------------------------- the public readers
def store_exists(path: Path) -> bool:
    """Whether ``path`` is an existing file (not checked to be a valid store)."""
    return Path(path).is_file()


def read_summary(path: Path) -> StoreSummary:
    """Configs, sources and run summaries of the store at ``path``."""
    with _reading(Path(path)) as f:
        return summary_of(f, Path(path))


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
        return {name: g["origin_run"][()] for name, g in source_groups(f)}


def read_point_origins(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{source: (origin_run (n,) int64, origin_step (n,) int64)}``: where each point was taken (-1 = none)."""
    with _reading(Path(path)) as f:
        return {name: (g["origin_run"][()], g["origin_step"][()]) for name, g in source_groups(f)}


def read_run(path: Path, run_id: int) -> RunTrace:
    """The full trace of run ``run_id``, as it was given to :meth:`Transaction.add_run`."""
    with _reading(Path(path)) as f:
        return run_of(f, Path(path), run_id)


def read_records(path: Path, kind: str) -> list[dict]:
    """The payloads of the records of ``kind``, in the order they were put (``[]`` if none)."""
    checked_name("record kind", kind)
    with _reading(Path(path)) as f:
        return records_of(f, kind)


def read_raw(path: Path) -> RawGroup:
    """The whole store as plain data, without the checks of the other readers (for ``dwl check``).

    Refuses (StoreError) only what cannot be read at all: a missing path, a directory, a file that
    is not HDF5 or not a dwl store, a schema version this dwl does not read, unreadable HDF5.
    """
    with _reading(Path(path)) as f:
        return _raw(f)
