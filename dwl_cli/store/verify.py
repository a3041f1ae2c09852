"""The integrity checks of ``dwl check``: log entries, checkpoints and data files against their checksums and
the schema, and the garbage (files no version uses) that ``--repair`` removes."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

from dwl_cli.errors import StoreError
from dwl_cli.store import data
from dwl_cli.store.catalog import (_NAME, DATA, LOG, TMP, NewerStore, State, check_store_path, entry_name, listing,
                                   read_bytes, read_file, unseal)
from dwl_cli.store.schema import CHECKPOINT_EVERY, KEYS, LEARNER_ARRAYS, POINT_SETS, RUN_ARRAYS, layout_of, number_key

GARBAGE_AGE = 3600.0
"""Seconds a file nobody uses must be old before ``--repair`` removes it (a writer may be about to commit it)."""


@dataclass(frozen=True)
class Integrity:
    """What :func:`verify` found: ``problems``, the replayed ``state`` (None if the log breaks), ``garbage``."""

    problems: tuple[str, ...]
    state: State | None
    garbage: tuple[Path, ...]


def _expected(state: State) -> dict[str, dict[str, tuple]]:
    """The datasets (shape with None for any length, dtype) each data file used by ``state`` must hold."""
    out: dict[str, dict[str, tuple]] = {}
    lay = layout_of(state.settings)
    for p in state.points:
        out.setdefault(p.file, {}).update({f"points/{p.source}/{k}": (a.shape_for(n=p.n, d=lay.d, q=lay.q), a.dtype)
                                           for k, a in POINT_SETS.items()})
    for r in state.runs:
        g, m = f"runs/{number_key(r.run_id)}", len(r.source_names)
        want = {f"{g}/{k}": (RUN_ARRAYS[k].shape_for(k=r.steps, d=lay.d, q=lay.q), RUN_ARRAYS[k].dtype)
                for k in lay.run_arrays}
        want |= {f"{g}/{k}": (LEARNER_ARRAYS[k].shape_for(k=r.steps, m=m), LEARNER_ARRAYS[k].dtype) for k in r.learner}
        if r.keys:
            want[f"{g}/{KEYS}"] = ((None,), "u1")
        out.setdefault(r.file, {}).update(want)
    return out


def _why(err: StoreError) -> str:
    return str(err).split(": ", 1)[1].removeprefix("damaged dwl store: ").split(". `dwl")[0]


def replayed(path: Path, state: State, last: int, problems: list[str]) -> State | None:
    """``state`` extended entry by entry to version ``last``, checking each checksum, link and checkpoint.

    Problems are appended to ``problems``; None if the log cannot be read to ``last`` (a bad checkpoint is skipped).
    """
    for v in range(state.version + 1, last + 1):
        try:
            e, sha = read_file(path, entry_name(v))
        except NewerStore:
            raise
        except StoreError as err:
            problems.append(f"the log has no entry for version {v}" if not os.path.lexists(path / entry_name(v))
                            else _why(err))
            return None
        if (p := state.problem(e)) is not None:
            problems.append(f"{entry_name(v)}: {p}")
            return None
        state.apply(e, sha)
        if v % CHECKPOINT_EVERY == 0 and os.path.lexists(path / entry_name(v, True)):
            try:
                if (got := read_bytes(path, entry_name(v, True))) != state.as_checkpoint():
                    unseal(path, entry_name(v, True), got)
                    problems.append(f"{entry_name(v, True)}: does not hold the catalog of version {v}")
            except StoreError as err:
                problems.append(_why(err))
    return state


def verify(path: Path) -> Integrity:
    """Check the whole store at ``path`` (StoreError only if it is not a store at all)."""
    path = Path(path)
    check_store_path(path)
    entries, _ = listing(path)
    if not entries:
        raise StoreError(f"{path}: not a dwl store (its log/ has no entries). Check --store.")
    problems: list[str] = []
    state = replayed(path, State(), entries[-1], problems)
    for name, want in _expected(state).items() if state is not None else ():
        if (p := data.problem(path, name, state.files[name], deep=True)) is not None:
            problems.append(p)
            continue
        try:
            have = data.members(path, name)
        except StoreError as err:
            problems.append(str(err))
            continue
        for key, (shape, dtype) in want.items():
            if (got := have.get(key)) is None:
                problems.append(f"{name}: has no dataset {key}")
            elif got[1][1:] != dtype or len(got[0]) != len(shape) or any(
                    s is not None and s != g for s, g in zip(shape, got[0])):
                problems.append(f"{name}: {key} is {got[1]} {got[0]}, expected {dtype} {shape}")
    return Integrity(tuple(problems), state, tuple(garbage(path, state)))


def garbage(path: Path, state: State | None) -> list[Path]:
    """Files the newest ``state`` does not use (data files only if ``state`` is known), in ``tmp/`` and ``log/``."""
    used = set() if state is None else state.used
    out = []
    for d in (DATA, TMP, LOG):
        try:
            names = os.listdir(path / d)
        except OSError:
            continue
        out += [path / d / n for n in names if (d == DATA and state is not None and f"{DATA}/{n}" not in used)
                or d == TMP or (d == LOG and not _NAME.fullmatch(n))]  # a temp file, or what is no entry
    return out


def repair(path: Path, garbage: tuple[Path, ...], age: float = GARBAGE_AGE) -> list[Path]:
    """Remove the files of ``garbage`` not changed for ``age`` seconds; return those removed."""
    removed = []
    for p in garbage:
        try:
            if time.time() - os.lstat(p).st_mtime >= age:
                os.unlink(p)
                removed.append(p)
        except OSError:
            pass
    return removed
