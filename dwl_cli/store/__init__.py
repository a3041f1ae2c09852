"""The HDF5 store of one experiment and its transactions.

Only this package imports h5py: this module for the store, :mod:`dwl_cli.store.interop` for the
robomimic and Minari files (which are not the store).

Layout (schema version 1)::

    /                    attrs: format="dwl-store", schema_version, dwl_version (of the dwl that
                         created it), written_by (the dwl version of the last write; absent in
                         stores written before it was added), created (ISO UTC), track, robot,
                         policy (JSON)
    /sources/<name>      attrs: kind, description, introduced_run (-1 = none), log_weight, order
        obs (n,5) f8  act (n,2) f8  origin_run (n,) i8  origin_step (n,) i8
                         (chunked, resizable; -1 = not taken from a stored run / step)
    /runs/<run_id:06d>   attrs: run_id, kind, source ("" = none), driver, seed (decimal string, as
                         seeds may exceed 64 bits), run_index, track, outcome, steps, distance,
                         mean_speed, reward, source_names (JSON list), extra (JSON dict)
        obs (k,5) f8  act (k,2) f8  pose (k,3) f8  speed (k,) f8  progress (k,) f8
        optional: chosen (k,) i2, p (k,m) f8, log_weights_before (m,) f8,
                  log_weights_after (m,) f8, keys (k,) utf-8 strings
    /records/<kind>/<n:06d>  attrs: payload (JSON)

Sources are listed in insertion order (``order``), runs and records by number.  NaN and infinity
are refused in everything written.

Writes happen only inside :func:`transaction`: under an inter-process lock the store is copied to
a temporary file beside it, changed there, fsynced and ``os.replace``-d over the store, and the
directory is fsynced.  A failed or killed command leaves the old store.  Readers take no lock:
they see the old or the new file, never a half-written one.  The lock is described in
:mod:`dwl_cli.locking`.  A writer killed mid-transaction leaves its temporary file
(``.<store>.XXXXXXXX.tmp``) behind: readers never look at it, and the next writer removes it
under the lock (any such file then belongs to a writer that is gone).

Reading refuses what no dwl writer produces (NaN or infinity, wrong shapes or dtypes of the
points and runs) with a :class:`StoreError` naming the store and the field, so a hand-edited or
damaged store fails as bad input, never deep inside a computation.  A transaction checks the
summary, every point and every run before it starts, so damage is never carried into a new
version of the store.  :func:`read_raw` reads the
store without those checks, for ``dwl check`` (:mod:`dwl_cli.check`).

HDF5's own file locking is off (``locking=False``): it fails on many cluster file systems, and
the protocol above does not need it.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, get_args

import h5py
import numpy as np
from pydantic import BaseModel, ValidationError

from dwl_cli import __version__
from dwl_cli.core.models import PolicyConfig, RobotConfig, TrackConfig, to_json
from dwl_cli.core.types import SOURCE_KINDS, Episode, Outcome, RunKind, RunTrace
from dwl_cli.errors import InputError, StoreError
from dwl_cli.io.files import HDF5_SIGNATURE, current_umask, read_signature
from dwl_cli.store.locking import fsync_path, store_lock

SCHEMA_VERSION = 1
SUPPORTED_VERSIONS = (1,)

_FORMAT = "dwl-store"
_POINT_SETS = {"obs": ((5,), "f8"), "act": ((2,), "f8"), "origin_run": ((), "i8"), "origin_step": ((), "i8")}
_RUN_SCALARS = {"run_id": int, "kind": str, "driver": str, "seed": int, "run_index": int, "outcome": str,
                "steps": int, "distance": float, "mean_speed": float, "reward": float}
_CHUNK = 4096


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


# ---------------------------------------------------------------- checking what is written
def _name(what: str, name: str) -> str:
    if not isinstance(name, str) or not name or "/" in name or name in (".", ".."):
        raise InputError(f"{what} {name!r}: expected a non-empty name without '/'.")
    return name


def _array(field: str, a: Any, shape: tuple[int | None, ...], ints: bool = False,
           tail: str = "; nothing was stored.") -> np.ndarray:
    """``a`` as a float64 (or int64) array of ``shape`` (None = any length), all values finite."""
    want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
    try:
        arr = np.asarray(a)
    except ValueError:
        raise InputError(f"{field}: expected an array of shape {want}, got a ragged sequence.") from None
    if arr.size and not (np.issubdtype(arr.dtype, np.integer) or (not ints and np.issubdtype(arr.dtype, np.floating))):
        what = "integers" if ints else "numbers"
        got = f"dtype {arr.dtype}" if isinstance(a, np.ndarray) else f"{a!r:.60}"
        raise InputError(f"{field}: expected {what}, got {got}.")
    if arr.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, arr.shape)):
        raise InputError(f"{field}: expected an array of shape {want}, got shape {arr.shape}.")
    arr = arr.astype(np.int64 if ints else np.float64)
    bad = ~np.isfinite(arr)
    if bad.any():
        at = f" (first at index {tuple(int(i) for i in np.argwhere(bad)[0])})" if arr.ndim else ""
        raise InputError(f"{field}: contains NaN or infinity{at}{tail}")
    return arr


def _finite(field: str, x: Any) -> float:
    return float(_array(field, x, ()))


def _run_arrays(t: RunTrace) -> dict[str, np.ndarray]:
    """The checked arrays of a run by dataset name (obs (k,5), act (k,2), ...; ``keys`` aside)."""
    f, e, m = f"run ({t.kind}, seed {t.seed}, index {t.run_index})", t.episode, len(t.source_names)
    if t.kind not in get_args(RunKind) or e.outcome not in get_args(Outcome):
        raise InputError(f"{f}: kind must be one of {get_args(RunKind)} and outcome one of {get_args(Outcome)}.")
    out = {"obs": _array(f"{f}: obs", e.obs, (None, 5))}
    k = out["obs"].shape[0]
    for name, shape in (("act", (k, 2)), ("pose", (k, 3)), ("speed", (k,)), ("progress", (k,))):
        out[name] = _array(f"{f}: {name}", getattr(e, name), shape)
    for name, shape in (("p", (k, m)), ("log_weights_before", (m,)), ("log_weights_after", (m,))):
        if getattr(t, name) is not None:
            out[name] = _array(f"{f}: {name}", getattr(t, name), shape)
    if t.chosen is not None:
        chosen = _array(f"{f}: chosen", t.chosen, (k,), ints=True)
        if chosen.size and (chosen.min() < -1 or chosen.max() >= m):
            raise InputError(f"{f}: chosen must index source_names (0..{m - 1}) or be -1.")
        out["chosen"] = chosen.astype(np.int16)
    if t.keys is not None and len(t.keys) != k:
        raise InputError(f"{f}: keys has {len(t.keys)} entries for {k} steps.")
    return out


# ---------------------------------------------------------------- opening and reading
def _check_path(path: Path) -> None:
    if path.is_dir():
        raise StoreError(f"{path}: is a directory, not a dwl store. Pass the store file with --store.")
    if not path.exists():
        raise StoreError(f"{path}: no such store. Create one with `dwl demonstrate --store {path}` first.")


@contextmanager
def _guard(path: Path) -> Iterator[None]:
    """Turn what h5py, json and pydantic raise on a damaged store into one StoreError."""
    try:
        yield
    except (OSError, KeyError, ValueError, TypeError) as e:
        raise StoreError(f"{path}: damaged dwl store ({e}). Restore it from a backup or start a new store.") from None


@contextmanager
def _opened(file: Path, mode: str, path: Path) -> Iterator[h5py.File]:
    """``file`` (the store, or its temp copy) open and version-checked; errors name ``path``."""
    _check_path(file)
    try:
        head = read_signature(file)
    except OSError as e:
        raise StoreError(f"{path}: cannot be read ({e.strerror}).") from None
    if head != HDF5_SIGNATURE:
        raise StoreError(f"{path}: not a dwl store (not an HDF5 file). Check the path or pass --store.")
    with _guard(path):
        f = h5py.File(file, mode, locking=False)
    with f:
        with _guard(path):
            if f.attrs.get("format") != _FORMAT or "schema_version" not in f.attrs:
                raise StoreError(f"{path}: not a dwl store (no schema_version attribute). Check the path or pass --store.")
            if (v := int(f.attrs["schema_version"])) not in SUPPORTED_VERSIONS:
                raise StoreError(
                    f"{path}: the store has schema version {v}, but this dwl ({__version__}) reads schema versions "
                    f"{', '.join(map(str, SUPPORTED_VERSIONS))}; use the dwl that wrote it, or start a new store."
                )
        yield f


@contextmanager
def _reading(path: Path) -> Iterator[h5py.File]:
    with _opened(path, "r", path) as f, _guard(path):
        yield f


def _config(model: type[BaseModel], f: h5py.File, name: str, path: Path) -> Any:
    try:
        return model.model_validate(json.loads(f.attrs[name]))
    except ValidationError as e:
        raise StoreError(f"{path}: stored {name} settings are invalid ({e.errors()[0]['msg']}); start a new store.") from None


def _damaged(path: Path, what: str) -> StoreError:
    return StoreError(f"{path}: damaged dwl store: {what}; no dwl writes that. "
                      f"Run `dwl check --store {path}` for the full list, and restore the store from a backup.")


def _stored(path: Path, field: str, a: Any, shape: tuple[int | None, ...], ints: bool = False) -> np.ndarray:
    """A stored array checked like a written one (shape, dtype, finite), as a StoreError naming ``path``."""
    try:
        return _array(field, a, shape, ints, tail="")
    except InputError as e:
        raise _damaged(path, str(e).rstrip(".")) from None


def _sources(f: h5py.File) -> list[tuple[str, h5py.Group]]:
    return sorted(f["sources"].items(), key=lambda kv: int(kv[1].attrs["order"]))


def _source(f: h5py.File, name: str, path: Path) -> h5py.Group:
    if name not in f["sources"]:
        raise InputError(f"{path}: no source '{name}' (the store has: {', '.join(f['sources']) or 'none'}).")
    return f["sources"][name]


def _run_summary(a: h5py.AttributeManager) -> RunSummary:
    return RunSummary(source=str(a["source"]) or None, **{k: t(a[k]) for k, t in _RUN_SCALARS.items()})


def _source_info(name: str, g: h5py.Group, path: Path) -> SourceInfo:
    n = g["obs"].shape[0] if len(g["obs"].shape) else -1
    for ds, (row, _) in _POINT_SETS.items():
        if g[ds].shape != (n, *row):
            raise _damaged(path, f"source '{name}': {ds} has shape {g[ds].shape}, expected {(n, *row)}")
    return SourceInfo(name=name, kind=str(g.attrs["kind"]), description=str(g.attrs["description"]),
                      introduced_run=None if (r := int(g.attrs["introduced_run"])) < 0 else r, n_points=int(n),
                      log_weight=_stored(path, f"source '{name}': log_weight", g.attrs["log_weight"], ()).item())


def _summary(f: h5py.File, path: Path, runs: tuple[RunSummary, ...] | None = None) -> StoreSummary:
    """The store's summary; ``runs``, when given, stands for reading every run's attributes again."""
    sources = tuple(_source_info(name, g, path) for name, g in _sources(f))
    if runs is None:
        runs = tuple(_run_summary(f["runs"][k].attrs) for k in sorted(f["runs"], key=int))
    return StoreSummary(
        path=path, schema_version=int(f.attrs["schema_version"]), dwl_version=str(f.attrs["dwl_version"]),
        created=str(f.attrs["created"]), track=_config(TrackConfig, f, "track", path),
        robot=_config(RobotConfig, f, "robot", path), policy=_config(PolicyConfig, f, "policy", path),
        sources=sources, runs=runs,
        written_by=str(f.attrs.get("written_by", "")),
    )


def store_exists(path: Path) -> bool:
    """Whether ``path`` is an existing file (not checked to be a valid store)."""
    return Path(path).is_file()


def read_summary(path: Path) -> StoreSummary:
    """Configs, sources and run summaries of the store at ``path``."""
    with _reading(Path(path)) as f:
        return _summary(f, Path(path))


def read_points(path: Path, source: str) -> tuple[np.ndarray, np.ndarray]:
    """The points of ``source``: obs (n, 5) float64 and act (n, 2) float64."""
    with _reading(Path(path)) as f:
        return _points(f, source, _source(f, source, Path(path)), Path(path))


def read_all_points(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{source: (obs (n, 5), act (n, 2))}`` for every source, in insertion order."""
    with _reading(Path(path)) as f:
        return _all_points(f, Path(path))


def read_origins(path: Path) -> dict[str, np.ndarray]:
    """``{source: origin_run (n,) int64}``: the run each point was taken from (-1 for none)."""
    with _reading(Path(path)) as f:
        return {name: g["origin_run"][()] for name, g in _sources(f)}


def read_point_origins(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{source: (origin_run (n,) int64, origin_step (n,) int64)}``: where each point was taken (-1 = none)."""
    with _reading(Path(path)) as f:
        return {name: (g["origin_run"][()], g["origin_step"][()]) for name, g in _sources(f)}


def _points(f: h5py.File, name: str, g: h5py.Group, path: Path) -> tuple[np.ndarray, np.ndarray]:
    obs = _stored(path, f"source '{name}': obs", g["obs"][()], (None, 5))
    return obs, _stored(path, f"source '{name}': act", g["act"][()], (obs.shape[0], 2))


def _all_points(f: h5py.File, path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    return {name: _points(f, name, g, path) for name, g in _sources(f)}


def read_run(path: Path, run_id: int) -> RunTrace:
    """The full trace of run ``run_id``, as it was given to :meth:`Transaction.add_run`."""
    with _reading(Path(path)) as f:
        return _read_run(f, Path(path), run_id)


def _read_run(f: h5py.File, path: Path, run_id: int) -> RunTrace:
    if (key := f"{int(run_id):06d}") not in f["runs"]:
        raise InputError(f"{path}: no run {run_id} (the store has {len(f['runs'])} runs). Check the run id.")
    g = f["runs"][key]
    s, a = _run_summary(g.attrs), g.attrs
    opt = {name: g[name][()] for name in ("chosen", "p", "log_weights_before", "log_weights_after") if name in g}
    episode = Episode(obs=g["obs"][()], act=g["act"][()], pose=g["pose"][()], speed=g["speed"][()],
                      progress=g["progress"][()], outcome=s.outcome,  # type: ignore[arg-type]
                      distance=s.distance, mean_speed=s.mean_speed, reward=s.reward)
    trace = RunTrace(kind=s.kind, episode=episode, seed=s.seed, run_index=s.run_index,  # type: ignore[arg-type]
                     track=str(a["track"]), source=s.source, driver=s.driver,
                     source_names=tuple(json.loads(a["source_names"])), extra=json.loads(a["extra"]),
                     keys=tuple(map(str, g["keys"].asstr()[()])) if "keys" in g else None, **opt)
    try:
        _run_arrays(trace)  # what a writer checks, checked again on the way in
    except InputError as e:
        raise _damaged(path, f"stored run {run_id}: {str(e).removesuffix('; nothing was stored.').rstrip('.')}") from None
    return trace


def read_records(path: Path, kind: str) -> list[dict]:
    """The payloads of the records of ``kind``, in the order they were put (``[]`` if none)."""
    _name("record kind", kind)
    with _reading(Path(path)) as f:
        return _records(f, kind)


def _records(f: h5py.File, kind: str) -> list[dict]:
    g = f["records"].get(kind, {})
    return [json.loads(g[n].attrs["payload"]) for n in sorted(g, key=int)]


@dataclass(frozen=True)
class RawGroup:
    """One HDF5 group as plain data: its attributes, its datasets (arrays; strings as ``str`` objects)
    and its subgroups, by name."""

    attrs: dict[str, Any]
    arrays: dict[str, np.ndarray]
    groups: dict[str, "RawGroup"]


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


def read_raw(path: Path) -> RawGroup:
    """The whole store as plain data, without the checks of the other readers (for ``dwl check``).

    Refuses (StoreError) only what cannot be read at all: a missing path, a directory, a file that
    is not HDF5 or not a dwl store, a schema version this dwl does not read, unreadable HDF5.
    """
    with _reading(Path(path)) as f:
        return _raw(f)


def temp_files(path: Path) -> list[Path]:
    """Temp files a killed writer left beside the store (removed by the next write)."""
    pattern = _orphan_pattern(Path(path))
    return sorted(p for p in Path(path).parent.iterdir() if pattern.fullmatch(p.name))


# ---------------------------------------------------------------- writing
def _next_number(g: h5py.Group) -> int:
    return max(map(int, g), default=0) + 1


class Transaction:
    """The store open for writing inside :func:`transaction`; every write goes to a temp copy."""

    def __init__(self, f: h5py.File, path: Path) -> None:
        self._f = f
        self._path = path
        self._runs: tuple[RunSummary, ...] | None = None  # run attributes change only by add_run

    @property
    def summary(self) -> StoreSummary:
        """The state inside the transaction, including the writes made so far."""
        with _guard(self._path):
            s = _summary(self._f, self._path, self._runs)
        self._runs = s.runs
        return s

    def points(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """``{source: (obs (n, 5), act (n, 2))}`` inside the transaction, in insertion order."""
        with _guard(self._path):
            return _all_points(self._f, self._path)

    def run(self, run_id: int) -> RunTrace:
        """The full trace of run ``run_id`` inside the transaction."""
        with _guard(self._path):
            return _read_run(self._f, self._path, run_id)

    def records(self, kind: str) -> list[dict]:
        """The payloads of the records of ``kind`` inside the transaction."""
        _name("record kind", kind)
        with _guard(self._path):
            return _records(self._f, kind)

    def add_source(self, name: str, kind: str, description: str = "", introduced_run: int | None = None,
                   log_weight: float = 0.0) -> None:
        """Add an empty source; a name already in the store is refused."""
        if _name("source", name) in self._f["sources"]:
            raise InputError(f"{self._path}: already has a source '{name}'; choose another source name.")
        if kind not in SOURCE_KINDS:
            raise InputError(f"source '{name}': kind {kind!r} must be one of {', '.join(SOURCE_KINDS)}.")
        if introduced_run is not None and (not isinstance(introduced_run, int) or introduced_run < 0):
            raise InputError(f"source '{name}': introduced_run must be a run id (>= 0) or None.")
        w = _finite(f"source '{name}': log_weight", log_weight)
        order = len(self._f["sources"])
        g = self._f["sources"].create_group(name)
        g.attrs.update(kind=kind, description=description, log_weight=w, order=order,
                       introduced_run=-1 if introduced_run is None else introduced_run)
        for ds, (row, dtype) in _POINT_SETS.items():
            g.create_dataset(ds, shape=(0, *row), maxshape=(None, *row), chunks=(_CHUNK, *row), dtype=dtype)

    def add_points(self, source: str, obs: np.ndarray, act: np.ndarray, run_id: int | None = None,
                   steps: np.ndarray | None = None) -> None:
        """Append obs (n, 5) and act (n, 2) to ``source``, taken from run ``run_id`` at ``steps`` (n,)."""
        g = _source(self._f, source, self._path)
        field = f"points of source '{source}'"
        o = _array(f"{field}: obs", obs, (None, 5))
        n = o.shape[0]
        new = {"obs": o, "act": _array(f"{field}: act", act, (n, 2)),
               "origin_run": np.full(n, -1 if run_id is None else run_id, np.int64),
               "origin_step": np.full(n, -1, np.int64) if steps is None else _array(f"{field}: steps", steps, (n,), True)}
        if run_id is not None and f"{run_id:06d}" not in self._f["runs"]:
            raise InputError(f"{field}: run_id {run_id} is not a stored run.")
        for ds, values in new.items():
            g[ds].resize(g[ds].shape[0] + n, axis=0)
            g[ds][g[ds].shape[0] - n:] = values

    def add_run(self, trace: RunTrace) -> int:
        """Store ``trace`` as the next run (ids 1, 2, ... after the highest stored); return its id."""
        arrays, e = _run_arrays(trace), trace.episode
        scalars = {k: _finite(f"run: {k}", getattr(e, k)) for k in ("distance", "mean_speed", "reward")}
        try:
            extra = json.dumps(dict(trace.extra), sort_keys=True)
        except (TypeError, ValueError) as err:
            raise InputError(f"run: extra is not JSON-serialisable ({err}).") from None
        run_id = _next_number(self._f["runs"])
        g = self._f["runs"].create_group(f"{run_id:06d}")
        g.attrs.update(run_id=run_id, kind=trace.kind, source=trace.source or "", driver=trace.driver,
                       seed=str(int(trace.seed)), run_index=int(trace.run_index), track=trace.track,
                       outcome=e.outcome, steps=arrays["obs"].shape[0], extra=extra,
                       source_names=json.dumps(list(trace.source_names)), **scalars)
        for name, values in arrays.items():
            g.create_dataset(name, data=values)
        if trace.keys is not None:
            g.create_dataset("keys", data=list(trace.keys), dtype=h5py.string_dtype())
        if self._runs is not None:
            self._runs = (*self._runs, _run_summary(g.attrs))
        return run_id

    def set_log_weights(self, weights: dict[str, float]) -> None:
        """Set the log-weights of the named sources (the others keep theirs); all must be finite."""
        groups = {n: _source(self._f, n, self._path) for n in weights}
        checked = {n: _finite(f"log-weight of source '{n}'", w) for n, w in weights.items()}
        for n, w in checked.items():
            groups[n].attrs["log_weight"] = w

    def put_record(self, kind: str, payload: dict) -> int:
        """Store the JSON-serialisable ``payload`` as the next record of ``kind``; return its number."""
        _name("record kind", kind)
        try:
            text = json.dumps(payload, sort_keys=True, allow_nan=False)
        except (TypeError, ValueError) as err:
            raise InputError(f"record '{kind}': payload is not JSON without NaN/infinity ({err}).") from None
        g = self._f["records"].require_group(kind)
        n = _next_number(g)
        g.create_group(f"{n:06d}").attrs["payload"] = text
        return n


def _init(file: Path, track: TrackConfig, robot: RobotConfig, policy: PolicyConfig) -> None:
    """Write an empty store to ``file``."""
    with h5py.File(file, "w", locking=False) as f:
        f.attrs.update(format=_FORMAT, schema_version=SCHEMA_VERSION, dwl_version=__version__,
                       created=datetime.now(timezone.utc).isoformat(timespec="seconds"),
                       track=to_json(track), robot=to_json(robot), policy=to_json(policy))
        for name in ("sources", "runs", "records"):
            f.create_group(name)


_PAUSED: dict[str, int] = {}
TRANSACTION_STAGES = ("locked", "copied", "written", "synced", "replaced")


def _test_pause(stage: str) -> None:
    """Crash-test hook; does nothing unless ``DWL_TEST_PAUSE`` is set (only the tests set it).

    With ``DWL_TEST_PAUSE="<stage>:<n>:<marker path>"`` the n-th transaction of this process that
    reaches ``stage`` (one of :data:`TRANSACTION_STAGES`) creates the marker file and sleeps for
    60 s, so that a test can kill it exactly there: ``locked`` (lock held, no temp file yet),
    ``copied`` (temp copy made), ``written`` (changes written, the HDF5 file still open),
    ``synced`` (temp file closed and fsynced, not yet renamed), ``replaced`` (renamed over the
    store, directory not yet fsynced).  ``DWL_TEST_SLOW=<seconds>`` makes every transaction sleep
    that long at ``written``.
    """
    slow = os.environ.get("DWL_TEST_SLOW")
    if slow and stage == "written":  # every commit takes this long: timed kills land in a process still at work
        time.sleep(float(slow))
    spec = os.environ.get("DWL_TEST_PAUSE")
    if not spec:
        return
    want, n, marker = spec.split(":", 2)
    if want != stage:
        return
    _PAUSED[stage] = _PAUSED.get(stage, 0) + 1
    if _PAUSED[stage] == int(n):
        Path(marker).write_text(f"{os.getpid()} {stage}\n")
        time.sleep(60)


def _orphan_pattern(path: Path) -> re.Pattern[str]:
    return re.compile(rf"\.{re.escape(path.name)}\.[a-z0-9_]{{8}}\.tmp")  # the names mkstemp gives


def _remove_orphans(path: Path) -> None:
    """Delete temp files of writers that died mid-transaction (call with the lock held)."""
    for p in temp_files(path):
        p.unlink(missing_ok=True)


@contextmanager
def _signals_deferred() -> Iterator[None]:
    """Hold Ctrl-C (SIGINT) for the block and deliver it when the block ends (main thread only).

    A handler swap, not a signal mask: a SIGINT that the interpreter has already caught but not
    yet acted on is then held too.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    before = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, before if before is not None else signal.SIG_DFL)
        if caught and callable(before):
            before(signal.SIGINT, None)  # the default handler raises KeyboardInterrupt here


@contextmanager
def transaction(path: Path, *, create: tuple[TrackConfig, RobotConfig, PolicyConfig] | None = None,
                lock_timeout: float = 30.0) -> Iterator[Transaction]:
    """Open the store for one atomic change; with ``create``, make it first if it does not exist.

    Everything written through the yielded :class:`Transaction` becomes visible at once when the
    ``with`` block ends normally; an exception leaves the store byte-for-byte as it was.
    """
    path = Path(path)
    if create is None or path.is_dir():
        _check_path(path)
    with store_lock(path, lock_timeout):
        exists = path.exists()
        if not exists and create is None:
            _check_path(path)  # removed while we waited for the lock
        _test_pause("locked")
        _remove_orphans(path)
        tmp: Path | None = None
        try:
            with _signals_deferred():  # Ctrl-C cannot fall between making the temp file and naming it in tmp
                fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
                tmp = Path(tmp_name)
                os.close(fd)
            if create is not None and not exists:
                os.chmod(tmp, 0o666 & ~current_umask())  # mkstemp makes it 0600; a new store gets the usual mode
                _init(tmp, *create)
            else:
                shutil.copyfile(path, tmp)
                shutil.copymode(path, tmp)
            _test_pause("copied")
            with _opened(tmp, "r+", path) as f:
                with _guard(path):
                    _summary(f, path)  # refuse a damaged store before any work is done: never copy
                    _all_points(f, path)  # NaN, infinity or wrong shapes on into a new version
                    for key in f["runs"]:
                        _read_run(f, path, int(key))
                yield Transaction(f, path)
                f.attrs["written_by"] = __version__
                _test_pause("written")
            fsync_path(tmp, os.O_RDWR)
            _test_pause("synced")
            os.replace(tmp, path)
            _test_pause("replaced")
            fsync_path(path.parent, os.O_RDONLY)
        except BaseException:
            if tmp is not None:
                tmp.unlink(missing_ok=True)
            raise
