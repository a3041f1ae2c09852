"""Changing a store: :func:`transaction` runs a change on the newest version and commits it as the next one
(README, "What a commit guarantees")."""

from __future__ import annotations

import hashlib
import json
import os
import random
import shutil
import time
from collections.abc import Callable
from contextlib import suppress
from dataclasses import replace
from datetime import datetime, timezone
from pathlib import Path
from typing import TypeVar

import numpy as np

from dwl_cli import __version__, cancel
from dwl_cli.core.models import PolicyConfig, RobotConfig, TrackConfig, to_json
from dwl_cli.core.types import SOURCE_KINDS, RunTrace, SourceInfo
from dwl_cli.errors import InputError, LockTimeout, StoreError, WorkError
from dwl_cli.files.fs import discard
from dwl_cli.store import data
from dwl_cli.store.catalog import (DATA, KNOWN, LOG, TMP, State, check_store_path, damaged, entry_name, listing,
                                   put, read_file, read_state, seal)
from dwl_cli.store.reader import Snapshot, StoreSummary, run_summary, summary_of
from dwl_cli.store.schema import (CHECKPOINT_EVERY, FORMAT, NO_RUN, POINT_SETS, RACETRACK_METRICS, Entry, FileRow,
                                  NUMBERED_RECORDS, Layout, PointsRow, RunRow, SourceRow, domain_problem, layout_of,
                                  number_key, numbered, valid_source_name)
from dwl_cli.store.values import checked_array, checked_finite, run_arrays
from dwl_cli.store.verify import garbage, repair, replayed

__all__ = ["TRANSACTION_STAGES", "Transaction", "on_stage", "remove", "transaction"]

T = TypeVar("T")
TRANSACTION_STAGES = ("changed", "written", "placed", "committed")
"""A commit's stages: the change ran; its data file is fsynced in ``tmp/``; renamed into ``data/``; its entry made."""
on_stage: Callable[[str], None] | None = None
"""Called with each stage's name as a commit reaches it, if set (tests kill a writer there)."""


def _stage(name: str) -> None:
    if on_stage is not None:
        on_stage(name)


_PENDING = "data/" + "0" * 32 + ".h5"  # what the rows of writes not yet in a file name


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


class Transaction:
    """The store open for one change: reads see the version the change started on plus its own writes."""

    def __init__(self, path: Path, base: State, created: bool):
        self.path, self.base, self.created = path, base, created
        """``created``: this transaction makes the store."""
        self._snap = Snapshot(path, base)
        self.entry: dict = {"settings": {}, "sources": {}, "log_weights": {}, "runs": [], "records": []}
        self.arrays: dict[str, np.ndarray] = {}
        self.new_points: dict[str, list[dict[str, np.ndarray]]] = {}
        self._traces: dict[int, RunTrace] = {}
        self._summary: StoreSummary | None = None

    # ---------------------------------------------------------------- reads
    @property
    def layout(self) -> Layout:
        """The store's observation and action dimensions d, q and whether its runs are racetrack runs."""
        return layout_of(self.base.settings | self.entry["settings"])

    def _state(self) -> State:
        s = self.base.copy()
        s.apply(self._entry(_PENDING, FileRow(sha256="0" * 64, size=0)), "0" * 64)
        return s

    @property
    def summary(self) -> StoreSummary:
        """The summary of the version this transaction would commit: read once, then kept up to date by each write."""
        if self._summary is None:  # its runs before its own: as the reader last summarised them, if they are these
            first = None if not self.entry["runs"] else self._snap.summary().runs if self.base.settings else ()
            self._summary = summary_of(self.path, self._state(), first)
        return self._summary

    def _sources_changed(self, change: Callable[[SourceInfo], SourceInfo], names: set[str]) -> None:
        """The kept summary with ``change`` applied to the sources ``names`` (nothing kept: nothing to do)."""
        if self._summary is not None:
            self._summary = replace(self._summary, sources=tuple(change(x) if x.name in names else x
                                                                 for x in self._summary.sources))

    def points(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """``{source: (obs (n, d), act (n, q))}`` with this transaction's points, in insertion order."""
        out, lay = {}, self.layout
        for name in (*self.base.sources, *self.entry["sources"]):
            obs, act = self._snap.points(name) if name in self.base.sources else (np.zeros((0, lay.d)), np.zeros((0, lay.q)))
            if new := self.new_points.get(name):
                obs, act = np.concatenate([obs, *(p["obs"] for p in new)]), np.concatenate([act, *(p["act"] for p in new)])
            out[name] = (obs, act)
        return out

    def run(self, run_id: int) -> RunTrace:
        return self._traces[run_id] if run_id in self._traces else self._snap.run(run_id)

    def records(self, kind: str) -> list[dict]:
        return self._snap.records(kind) + [p for k, p in self.entry["records"] if k == kind]

    def numbered(self) -> list[tuple[int, str, dict]]:
        """As :meth:`Snapshot.numbered`, with this transaction's records."""
        return numbered([*self.base.records, *self.entry["records"]])

    def next_run_id(self) -> int:
        """The id :meth:`add_run` gives the next run: one past the highest stored (1 in an empty store)."""
        return len(self.base.runs) + len(self.entry["runs"]) + 1

    # ---------------------------------------------------------------- writes
    def _has(self, source: str) -> bool:
        return source in self.base.sources or source in self.entry["sources"]

    def set_policy(self, policy: PolicyConfig) -> None:
        """Record the policy settings (the command that creates the store, once the bandwidth is chosen)."""
        self.entry["settings"]["policy"] = json.loads(to_json(policy))
        self._summary = None  # read again, validated as a fresh read validates it (once, at a store's creation)

    def add_source(self, name: str, kind: str, description: str = "", introduced_run: int | None = None,
                   log_weight: float = 0.0) -> None:
        """Add an empty source; a name already in the store is refused."""
        if not isinstance(name, str) or not valid_source_name(name):
            raise InputError(f"source {name!r}: expected 1-64 letters, digits, '-', '_' or '.'.")
        if self._has(name):
            raise InputError(f"{self.path}: already has a source '{name}'; choose another source name.")
        if kind not in SOURCE_KINDS:
            raise InputError(f"source '{name}': kind {kind!r} must be one of {', '.join(SOURCE_KINDS)}.")
        if introduced_run is not None and (not isinstance(introduced_run, int) or introduced_run < 0):
            raise InputError(f"source '{name}': introduced_run must be a run id (>= 0) or None.")
        w = checked_finite(f"source '{name}': log_weight", log_weight)
        row = self.entry["sources"][name] = SourceRow(kind=kind, description=description,  # type: ignore[arg-type]
                                                      introduced_run=introduced_run, log_weight=w)
        if self._summary is not None:
            self._summary = replace(self._summary, sources=(*self._summary.sources, SourceInfo(
                name, row.kind, row.description, row.introduced_run, 0, row.log_weight)))

    def add_points(self, source: str, obs: np.ndarray, act: np.ndarray, run_id: int | None = None,
                   steps: np.ndarray | None = None) -> None:
        """Append obs (n, d) and act (n, q) to ``source``, taken from run ``run_id`` at ``steps`` (n,)."""
        if not self._has(source):
            raise InputError(f"{self.path}: no source '{source}'.")
        field, lay = f"points of source '{source}'", self.layout
        o = checked_array(f"{field}: obs", obs, POINT_SETS["obs"].shape_for(d=lay.d))
        n = o.shape[0]
        if run_id is not None and not 1 <= run_id < self.next_run_id():
            raise InputError(f"{field}: run_id {run_id} is not a stored run.")
        new = {"obs": o, "act": checked_array(f"{field}: act", act, POINT_SETS["act"].shape_for(n=n, q=lay.q)),
               "origin_run": np.full(n, NO_RUN if run_id is None else run_id, np.int64),
               "origin_step": np.full(n, NO_RUN, np.int64) if steps is None
               else checked_array(f"{field}: steps", steps, POINT_SETS["origin_step"].shape_for(n=n), True)}
        if n:
            self.new_points.setdefault(source, []).append(new)
            self._sources_changed(lambda x: replace(x, n_points=x.n_points + n), {source})

    def add_run(self, trace: RunTrace) -> int:
        """Store ``trace`` as the next run (:meth:`next_run_id`); return its id.  In a store of another domain than
        the racetrack, its racetrack arrays and metrics (distance, mean speed) are not stored."""
        lay = self.layout
        arrays, e = run_arrays(trace, lay), trace.episode
        scalars = {k: checked_finite(f"run: {k}", getattr(e, k)) for k in (*RACETRACK_METRICS, "reward")
                   if lay.racetrack or k == "reward"}
        if e.ret is not None:
            scalars["ret"] = checked_finite("run: ret", e.ret)
        if e.metrics:
            if bad := [k for k in e.metrics if not isinstance(k, str) or not k]:
                raise InputError(f"run: metrics: name {bad[0]!r} is not a non-empty string.")
            scalars["metrics"] = {k: checked_finite(f"run: metrics: {k}", v) for k, v in e.metrics.items()}
        try:
            extra = json.loads(json.dumps(dict(trace.extra), allow_nan=False))
        except (TypeError, ValueError) as err:
            raise InputError(f"run: extra is not JSON-serialisable ({err}).") from None
        run_id = self.next_run_id()
        g = f"runs/{number_key(run_id)}"
        self.arrays |= {f"{g}/{k}": v for k, v in arrays.items()}
        if trace.keys is not None:
            self.arrays[f"{g}/keys"] = np.frombuffer(json.dumps(list(map(str, trace.keys))).encode(), np.uint8)
        self.entry["runs"].append(dict(
            run_id=run_id, kind=trace.kind, source=trace.source or None, driver=trace.driver, seed=int(trace.seed),
            run_index=int(trace.run_index), track=trace.track, outcome=e.outcome, steps=int(arrays["obs"].shape[0]),
            source_names=tuple(trace.source_names), extra=extra, keys=trace.keys is not None,
            learner=tuple(k for k in ("chosen", "p", "log_weights_before", "log_weights_after") if k in arrays),
            **scalars))
        self._traces[run_id] = trace
        if self._summary is not None:
            row = RunRow(**self.entry["runs"][-1], file=_PENDING)
            self._summary = replace(self._summary, runs=(*self._summary.runs, run_summary(row)))
        return run_id

    def set_log_weights(self, weights: dict[str, float]) -> None:
        """Set the log-weights of the named sources (the others keep theirs); all must be finite."""
        if bad := [n for n in weights if not self._has(n)]:
            raise InputError(f"{self.path}: no source '{bad[0]}' (the store has: {', '.join(self.summary.source_names)}).")
        checked = {n: checked_finite(f"log-weight of source '{n}'", w) for n, w in weights.items()}
        self.entry["log_weights"] |= checked
        self._sources_changed(lambda x: replace(x, log_weight=checked[x.name]), set(checked))

    def put_record(self, kind: str, payload: dict) -> int | None:
        """Store the JSON-serialisable ``payload`` as the next record of ``kind``; return its number (None for a
        kind without numbers: :data:`~dwl_cli.store.schema.NUMBERED_RECORDS`)."""
        if not isinstance(kind, str) or not kind or "/" in kind:
            raise InputError(f"record kind {kind!r}: expected a non-empty name without '/'.")
        try:
            payload = json.loads(json.dumps(payload, sort_keys=True, allow_nan=False))
        except (TypeError, ValueError) as err:
            raise InputError(f"record '{kind}': payload is not JSON without NaN/infinity ({err}).") from None
        self.entry["records"].append((kind, payload))  # a summary holds no records: the kept one stays true
        return self.numbered()[-1][0] if kind in NUMBERED_RECORDS else None

    # ---------------------------------------------------------------- the commit
    def _entry(self, file: str, row: FileRow | None, repack: list[PointsRow] | None = None) -> Entry:
        points = repack if repack is not None else [
            PointsRow(source=s, file=file, n=sum(len(p["obs"]) for p in parts)) for s, parts in self.new_points.items()]
        return Entry(format=FORMAT, schema_version=self.layout.schema_version, version=self.base.version + 1, parent=self.base.sha,
                     dwl_version=__version__, time=_now(), settings=self.entry["settings"],
                     sources=self.entry["sources"], log_weights=self.entry["log_weights"],
                     files={} if row is None else {file: row}, points=points, repack=repack is not None,
                     runs=[RunRow(**r, file=file) for r in self.entry["runs"]], records=self.entry["records"])

    def _pack(self) -> list[str]:
        """The files whose points this commit repacks into its own: only at a checkpoint (docs/design.md, "Design choices")."""
        if (self.base.version + 1) % CHECKPOINT_EVERY:
            return []
        counts: dict[str, int] = {}
        for p in self.base.points:
            counts[p.file] = counts.get(p.file, 0) + p.n
        acc, group = sum(len(x["obs"]) for parts in self.new_points.values() for x in parts), []
        for f in reversed(counts):
            if group and counts[f] > acc:
                break
            group.append(f)
            acc += counts[f]
        return group if len(group) > 1 else []

    def commit(self) -> State | None:
        """Write the data file and claim the next version: the new state, or None if another writer took it."""
        arrays, group = dict(self.arrays), self._pack()
        packed = set(group)
        for name in dict.fromkeys([*self.new_points, *(p.source for p in self.base.points if p.file in packed)]):
            old = [self._snap.segments(name, tuple(POINT_SETS), packed)] if packed else []
            merged = [np.concatenate(col) for col in zip(*old, *([p[k] for k in POINT_SETS] for p in self.new_points.get(name, [])))]
            if merged and len(merged[0]):
                arrays |= {f"points/{name}/{k}": v for k, v in zip(POINT_SETS, merged)}
        file, row = data.write(self.path, arrays, _stage) if arrays else (_PENDING, None)
        repack = None
        if packed:
            repack = [p for p in self.base.points if p.file not in packed] + [
                PointsRow(source=k.split("/")[1], file=file, n=len(v))
                for k, v in arrays.items() if k.startswith("points/") and k.endswith("/obs")]
        e = self._entry(file, row, repack)
        body = e.model_dump_json().encode()
        claimed = False
        try:
            claimed = put(self.path, entry_name(e.version), seal(body))
        finally:  # not claimed, or failed before the entry was made: no entry names the file
            if row is not None and not claimed:
                discard(self.path / file)
        if not claimed:
            return None
        _stage("committed")
        state = self.base.copy()
        state.apply(e, hashlib.sha256(body).hexdigest())
        if e.version % CHECKPOINT_EVERY == 0:
            with suppress(OSError):  # the commit is made; a checkpoint is only a shortcut (the log reads the same)
                put(self.path, entry_name(e.version, True), state.as_checkpoint())
            for f in packed - state.used:  # freshened, as git freshens objects: removed only GARBAGE_AGE after now
                with suppress(OSError):
                    os.utime(self.path / f)
            with suppress(OSError):
                repair(self.path, garbage(self.path, state))
        return state


_SOUND: set[tuple[str, int, str]] = set()
_REPLAYED: dict[str, State] = {}


def _verified(path: Path, state: State) -> None:
    """StoreError if the log up to ``state`` or a data file fails its checksums (checked once a process)."""
    root = os.path.abspath(path)
    if (key := (root, state.version, state.sha or "")) in _SOUND:
        return
    replay, problems = _REPLAYED.get(root), []
    if replay is None or replay.version > state.version or read_file(path, entry_name(replay.version))[1] != replay.sha:
        replay = State()
    replay = replayed(path, replay, state.version, problems)
    if problems or replay is None or replay.sha != state.sha:
        raise damaged(path, problems[0] if problems else "the log read from its start and from its newest checkpoint differ")
    _REPLAYED[root] = replay
    for name in state.used:
        if (p := data.problem(path, name, state.files[name], deep=True)) is not None:
            raise damaged(path, p)
    _SOUND.add(key)


Create = tuple[TrackConfig, RobotConfig, PolicyConfig] | tuple[dict, PolicyConfig]
"""What a store is made with: a racetrack's (track, robot, policy), or (domain, policy) with a domain's
``record()`` (:data:`~dwl_cli.store.schema.DomainRecord`)."""


def _created(create: Create) -> dict:
    """The settings a store made with ``create`` starts with (InputError naming a bad domain field)."""
    if len(create) == 2:
        domain, policy = create  # type: ignore[misc]
        if (p := domain_problem(domain)) is not None:
            raise InputError(f"{p}; nothing was written. Check the domain's record.")
        domain = json.loads(json.dumps(domain, allow_nan=False))
        racetrack = {k: domain[k] for k in ("track", "robot")} if domain["kind"] == "racetrack" else {}
        return {**racetrack, "policy": json.loads(to_json(policy)), "domain": domain}
    track, robot, policy = create  # type: ignore[misc]
    from dwl_cli.core.domain import RacetrackDomain  # lazy: start-up time
    from dwl_cli.core.track import Track  # lazy: start-up time
    return {**{k: json.loads(to_json(v)) for k, v in (("track", track), ("robot", robot), ("policy", policy))},
            "domain": RacetrackDomain(Track(track), robot).record()}


def transaction(path: Path, change: Callable[[Transaction], T], *,
                create: Create | None = None, timeout: float = 30.0) -> T:
    """Run ``change`` on the newest version of the store at ``path`` and commit its writes as one version.

    ``change`` runs again when another writer commits first, so it must act only through its Transaction;
    an exception in it commits nothing.

    Parameters
    ----------
    create : (track, robot, policy), or (domain record, policy), to make the store with if it does not exist;
        None: it must exist.
    timeout : seconds to keep retrying while other writers commit first, then LockTimeout.

    Returns
    -------
    What ``change`` returns.
    """
    path = Path(path)
    deadline, delay, made = time.monotonic() + timeout, 0.005, []
    settings = None if create is None else _created(create)
    while True:
        exists = os.path.abspath(path) in KNOWN or ((path / LOG).is_dir() and listing(path)[0] != [])
        if exists:
            state = read_state(path)
            _verified(path, state)
        elif create is None:
            check_store_path(path)
            raise StoreError(f"{path}: not a dwl store (it has no log). Check --store.")
        else:
            if path.exists():
                check_store_path(path)
                if extra := sorted(set(os.listdir(path)) - {LOG, DATA, TMP}):
                    raise InputError(f"{path}: is a directory that is not a dwl store (it holds {extra[0]!r}); "
                                     "nothing was written. Give --store a new or empty directory.")
            made += [path / d for d in ("", LOG, DATA, TMP) if not (path / d).exists()]
            try:
                for d in ("", LOG, DATA, TMP):
                    (path / d).mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise WorkError(f"{path}: cannot create the store ({e.strerror}).") from None
            state = State()
        tx = Transaction(path, state, created=not exists)
        if not exists:
            tx.entry["settings"] = {"created": _now(), "dwl_version": __version__, **settings}  # type: ignore[dict-item]
        elif create is not None:
            s = summary_of(path, state)
            same = (s.track == create[0] and s.robot == create[1]) if len(create) == 3 else (
                Snapshot(path, state).domain() == settings["domain"])  # type: ignore[index]
            if not same:
                what = "track or robot" if len(create) == 3 else "domain"
                raise InputError(f"{path}: another process created this store meanwhile, for another {what}; "
                                 "nothing was written. Use another --store.")
        try:
            result = change(tx)
            _stage("changed")
            try:
                with cancel.held():  # a first Ctrl-C lets the commit finish and be counted (dwl_cli.cancel)
                    new = tx.commit()
                    if new is not None:
                        cancel.committed()
            except OSError as e:
                raise WorkError(f"{path}: the commit failed ({e.strerror or e}); nothing was committed.") from None
        except BaseException:
            for d in reversed(made):  # a store this call began to make and did not commit: not made
                with suppress(OSError):
                    d.rmdir()
            raise
        if new is not None:
            KNOWN[os.path.abspath(path)] = new
            _SOUND.add((os.path.abspath(path), new.version, new.sha or ""))
            return result
        if time.monotonic() > deadline:
            raise LockTimeout(f"{path}: other writers kept committing for {timeout:g} s; nothing was written. "
                              "Try again, or give the other job its own store and `dwl merge` them.")
        time.sleep(delay * (1 + random.random()))
        delay = min(delay * 2, 0.5)


def remove(path: Path) -> None:
    """Delete the store at ``path`` (`dwl reproduce --force`); anything that is not a dwl store is refused."""
    path = Path(path)
    read_state(path)
    KNOWN.pop(os.path.abspath(path), None)
    try:
        shutil.rmtree(path)
    except OSError as e:
        raise WorkError(f"{path}: cannot remove the store ({e.strerror}).") from None
