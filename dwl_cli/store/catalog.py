"""The catalog: the log of commits naming the data files of each version (README, "What a commit guarantees")."""

from __future__ import annotations

import hashlib
import os
import re
import stat
import uuid
from contextlib import suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from dwl_cli.errors import InputError, StoreError
from dwl_cli.files.fs import HDF5_SIGNATURE, file_kind, fsync_dir, read_input, read_signature, write_new
from dwl_cli.store.schema import (ENTRY_LIMIT, FORMAT, SCHEMA_VERSION, SUPPORTED_VERSIONS, Entry, FileRow, PointsRow,
                                  RunRow, SourceRow)

LOG, DATA, TMP = "log", "data", "tmp"
_NAME = re.compile(r"([0-9]{20})(\.checkpoint)?\.json")


def entry_name(version: int, checkpoint: bool = False) -> str:
    return f"{LOG}/{version:020d}{'.checkpoint' if checkpoint else ''}.json"


def damaged(path: Path, what: str) -> StoreError:
    return StoreError(f"{path}: damaged dwl store: {what}. `dwl check --store {path}` lists its problems; "
                      "restore the store from a backup.")


class NewerStore(StoreError):
    """A log entry of a schema newer than this dwl reads."""


@dataclass
class State:
    """The catalog at one version: what the entries up to it add up to."""

    version: int = 0
    sha: str | None = None
    """The SHA-256 of this version's entry (the next entry's ``parent``)."""
    settings: dict[str, Any] = field(default_factory=dict)
    sources: dict[str, SourceRow] = field(default_factory=dict)
    files: dict[str, FileRow] = field(default_factory=dict)
    points: list[PointsRow] = field(default_factory=list)
    runs: list[RunRow] = field(default_factory=list)
    records: list[tuple[str, dict[str, Any]]] = field(default_factory=list)
    dwl_version: str = ""
    time: str = ""
    """When this version's entry was made."""
    schema_version: int = SCHEMA_VERSION
    """The schema of the store's entries (3: a racetrack store; 4: another domain's)."""

    def copy(self) -> State:
        return State(**{k: (list(v) if isinstance(v, list) else dict(v) if isinstance(v, dict) else v)
                        for k, v in vars(self).items()})

    def apply(self, e: Entry, sha: str) -> None:
        if e.base:
            self.__init__()  # type: ignore[misc]
        self.version, self.sha, self.dwl_version, self.time = e.version, sha, e.dwl_version, e.time
        self.schema_version = e.schema_version
        self.settings |= e.settings
        self.sources |= e.sources
        for name, w in e.log_weights.items():
            self.sources[name] = self.sources[name].model_copy(update={"log_weight": w})
        self.files |= e.files
        self.points = list(e.points) if e.repack else self.points + list(e.points)
        self.runs += e.runs
        self.records += e.records

    @property
    def used(self) -> set[str]:
        return {p.file for p in self.points} | {r.file for r in self.runs}

    def as_checkpoint(self) -> bytes:
        """This state as the bytes of a checkpoint entry, naming only the files it uses."""
        used = self.used
        e = Entry(format=FORMAT, schema_version=self.schema_version, version=self.version, parent=self.sha, base=True,
                  dwl_version=self.dwl_version, time=self.time, settings=self.settings, sources=self.sources,
                  files={k: v for k, v in self.files.items() if k in used}, points=self.points, repack=True,
                  runs=self.runs, records=self.records)
        return seal(e.model_dump_json().encode())

    def problem(self, e: Entry) -> str | None:
        """What is wrong with ``e`` as the entry after this state (None: nothing)."""
        if e.version != self.version + 1 and not e.base:
            return f"version {e.version} follows version {self.version}"
        if e.parent != self.sha:
            return "its parent is not the entry before it"
        if self.version and e.schema_version != self.schema_version:
            return f"is schema {e.schema_version} in a store of schema {self.schema_version}"
        names = set(self.sources) | set(e.sources)
        if bad := [n for n in e.log_weights if n not in names] + [p.source for p in e.points if p.source not in names]:
            return f"names source '{bad[0]}', which it does not have"
        files = set(self.files) | set(e.files)
        if bad := [x.file for x in (*e.points, *e.runs) if x.file not in files]:
            return f"names the data file {bad[0]}, which no entry lists"
        if any(r.run_id != len(self.runs) + i + 1 for i, r in enumerate(e.runs)):
            return f"numbers its runs {[r.run_id for r in e.runs][:3]} after run {len(self.runs)}"
        return None


def seal(body: bytes) -> bytes:
    """An entry's bytes: its JSON line, then that line's SHA-256."""
    return body + b"\n" + hashlib.sha256(body).hexdigest().encode() + b"\n"


def read_bytes(path: Path, name: str) -> bytes:
    """The bytes of the entry ``path/name``; a StoreError if it is not a regular file or is too large."""
    try:
        return read_input(path / name, "a log entry", ENTRY_LIMIT)
    except InputError as e:  # not a regular file, or too large: never read whole
        raise damaged(path, f"{name}: {str(e).split(': ', 1)[1].split('; expected')[0].split('. Check')[0]}") from None
    except OSError as e:
        raise StoreError(f"{path}: cannot read {name} ({e.strerror}).") from None


def unseal(path: Path, name: str, data: bytes) -> tuple[bytes, str]:
    """The JSON line of entry bytes ``data`` and its SHA-256; StoreError if it fails its checksum."""
    body, _, tail = data.rstrip(b"\n").rpartition(b"\n")
    sha = hashlib.sha256(body).hexdigest()
    if tail.decode("ascii", "replace") != sha:
        raise damaged(path, f"{name} fails its checksum")
    return body, sha


def read_file(path: Path, name: str) -> tuple[Entry, str]:
    """The entry in ``path/name`` and its SHA-256; StoreError if unreadable, too large or invalid."""
    body, sha = unseal(path, name, read_bytes(path, name))
    try:
        return Entry.model_validate_json(body), sha
    except ValidationError as e:
        for err in e.errors():
            v = err.get("input")
            if err["loc"] == ("schema_version",) and isinstance(v, int) and v > max(SUPPORTED_VERSIONS):
                raise NewerStore(f"{path}: {name} was made by a newer dwl (schema {v}); upgrade dwl to read "
                                 "this store.") from None
        err = e.errors()[0]
        raise damaged(path, f"{name}: {'.'.join(map(str, err['loc']))}: {err['msg']}") from None


def listing(path: Path) -> tuple[list[int], list[int]]:
    entries, checkpoints = [], []
    try:
        names = os.listdir(path / LOG)
    except FileNotFoundError:
        return [], []
    except OSError as e:
        raise StoreError(f"{path}: cannot list its log ({e.strerror}).") from None
    for n in names:
        if m := _NAME.fullmatch(n):
            (checkpoints if m.group(2) else entries).append(int(m.group(1)))
    return sorted(entries), sorted(checkpoints)


def check_store_path(path: Path) -> None:
    """Refuse a path that is not a store directory (a StoreError saying what it is)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise StoreError(f"{path}: no such store. Create one with `dwl demonstrate --store {path}`.") from None
    except OSError as e:
        raise StoreError(f"{path}: cannot be read ({e.strerror}).") from None
    if stat.S_ISDIR(st.st_mode):
        return
    if stat.S_ISREG(st.st_mode) and read_signature(path) == HDF5_SIGNATURE:
        raise StoreError(f"{path}: a single-file store of an older dwl, which this dwl does not read; "
                         "a store is now a directory: make a new one with `dwl demonstrate`.")
    raise StoreError(f"{path}: is {file_kind(st.st_mode) if not stat.S_ISREG(st.st_mode) else 'a file'}, "
                     "not a dwl store (a directory). Check --store.")


def _extend(path: Path, state: State, last: int | None = None) -> State:
    """``state`` with the entries after it applied: up to ``last``, or while there is a next one."""
    v = state.version + 1
    while (v <= last) if last is not None else os.path.lexists(path / entry_name(v)):
        e, sha = read_file(path, entry_name(v))
        if (p := state.problem(e)) is not None:
            raise damaged(path, f"{entry_name(v)}: {p}")
        state.apply(e, sha)
        v += 1
    return state


KNOWN: dict[str, State] = {}
"""The newest state this process read or committed of each store (by absolute path), never changed in place."""


def read_state(path: Path) -> State:
    """The newest version's catalog, extended from this process's last state (or the newest checkpoint)."""
    check_store_path(path)
    known = KNOWN.get(root := os.path.abspath(path))
    if known is not None and known.version > 0:
        try:
            sha = read_file(path, entry_name(known.version))[1]
        except StoreError:
            sha = None
        if sha == known.sha:
            KNOWN[root] = _extend(path, known.copy())
            return KNOWN[root]
    KNOWN[root] = _read_state(path)
    return KNOWN[root]


def _read_state(path: Path) -> State:
    entries, checkpoints = listing(path)
    if not entries:
        raise StoreError(f"{path}: not a dwl store (its log/ has no entries). Check --store.")
    last = entries[-1]
    if len(entries) != last - entries[0] + 1:  # (a planted name may be of any version: no range is built)
        missing = next(a + 1 for a, b in zip(entries, entries[1:]) if b != a + 1)
        raise damaged(path, f"the log has no entry for version {missing}")
    for v in reversed([c for c in checkpoints if entries[0] <= c <= last]):
        try:
            cp, _ = read_file(path, entry_name(v, True))
            sha = read_file(path, entry_name(v))[1]
        except StoreError:
            continue  # a checkpoint is a shortcut: an earlier one, or the whole log, gives the same state
        if cp.version == v and cp.base and cp.parent == sha:
            state = State()
            state.apply(cp, sha)
            return _extend(path, state, last)
    if entries[0] != 1:
        raise damaged(path, "no checkpoint of the log can be read, and the log does not start at version 1"
                      if checkpoints else f"the log starts at version {entries[0]} without a checkpoint")
    return _extend(path, State(), last)


def put(path: Path, name: str, data: bytes) -> bool:
    """Create ``path/name`` holding ``data``, whole, only if the name is free (False if it is taken)."""
    tmp = path / LOG / f".tmp-{uuid.uuid4().hex}"
    try:
        write_new(tmp, data)
        try:
            os.link(tmp, path / name)
        except OSError as e:  # on NFS a link that was made may still fail (a retried request): the count tells
            if os.stat(tmp).st_nlink < 2:
                if isinstance(e, FileExistsError) or os.path.lexists(path / name):
                    return False  # taken (sshfs says EPERM where the name exists)
                raise
        fsync_dir(path / LOG)
        return True
    finally:
        with suppress(OSError):
            os.unlink(tmp)
