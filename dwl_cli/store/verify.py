"""The raw view of a store (:class:`RawGroup`, read by :func:`dwl_cli.store.read_raw`) and the structural
checks of ``dwl check`` on it: that every group and dataset is what :mod:`dwl_cli.store.schema` says
and is kept in the store file, every attribute has its type, every dataset the shape, dtype and
finite values the schema gives it, and runs and records are numbered as a writer numbers them.
The raw view reads what it can and says what it cannot (a damaged attribute table, an unreadable
member, a link, which it does not follow), so that a damaged store is listed as problems.

The checks of one member, one dataset's layout or one group's attributes are
:mod:`dwl_cli.store.values`' (:func:`~dwl_cli.store.values.member_problem`,
:func:`~dwl_cli.store.values.layout_problem`, :func:`~dwl_cli.store.values.source_schema`,
:func:`~dwl_cli.store.values.run_schema`), which every reader and writer applies to the open file:
``dwl check`` lists every problem a writer would refuse the store for, and adds what the values must
agree on (numbering, entry runs, source names).

Each check adds what it finds to a :class:`Problems` list and returns what it read soundly (None
for what it could not), so that :mod:`dwl_cli.app.check` can go on to what the values mean (the
track's geometry, metrics, weight updates, bounds, where points came from).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import h5py
import numpy as np
from pydantic import BaseModel, ValidationError

from dwl_cli.io.loaders import validation_message
from dwl_cli.store.index import parse_row, rows_of
from dwl_cli.store.schema import (
    CONFIGS,
    GROUPS,
    INDEX,
    KEYS,
    LEARNER_ARRAYS,
    NO_RUN,
    PAYLOAD,
    POINT_SETS,
    RUN_ARRAYS,
    RUN_INDEX,
    SOURCE_NAME_RULE,
    Array,
    is_number_key,
    number_key,
    valid_source_name,
)
from dwl_cli.store.values import (
    H5_ERRORS,
    Problems,
    RunAttrs,
    Stored,
    as_int,
    attributes,
    as_text,
    extend_problem,
    layout_problem,
    member_of,
    member_problem,
    parse_json,
    root_schema,
    run_schema,
    show,
    source_schema,
    stored_of,
    values_of,
)

__all__ = ["EMPTY", "Problems", "RawGroup", "RunAttrs", "as_text", "dataset", "float_text", "group", "groups", "kind_of",
           "learner_arrays", "members", "point_arrays", "raw_group", "records", "root", "run_arrays", "run_attrs", "run_ids",
           "run_index",
           "show", "source_attrs", "unreadable"]

# ---------------------------------------------------------------- the raw view
@dataclass(frozen=True)
class RawGroup:
    """One HDF5 group as plain data: its attributes, its datasets (arrays; strings as ``str`` objects)
    and its subgroups, by name.

    ``stored`` describes every dataset; ``arrays`` holds the values of those the store file holds
    (not of one kept outside it, or one claiming more bytes than it has).  ``others`` are the members
    that are neither a group nor a dataset, by what they are (``"a soft link to '/x'"``,
    ``"unreadable (...)"``); links are not followed.  ``attr_error`` says why the attributes could not
    be read ("" when they were).
    """

    attrs: dict[str, Any]
    arrays: dict[str, np.ndarray]
    groups: dict[str, RawGroup]
    stored: dict[str, Stored] = field(default_factory=dict)
    others: dict[str, str] = field(default_factory=dict)
    attr_error: str = ""


def raw_group(g: h5py.Group, seen: dict[int, str] | None = None, fd: int | None = None) -> RawGroup:
    """``g`` as plain data (links not followed, each group read once: ``seen`` maps the groups read to their
    names); what cannot be read is said so.

    Read with h5py's low-level calls where a store has one object per run (its groups, their datasets
    and attributes): the high-level objects cost tens of microseconds each.  What is not a hard link to
    a group or dataset, and attributes of other types than dwl writes, are read as h5py reads them.
    """
    if seen is None:  # the first group: its file's descriptor, to read numbers from (:func:`values_of`), if
        # HDF5 holds nothing of the file unwritten (open read-only: not shared with a writing handle)
        seen, fd = {}, g.file.id.get_vfd_handle() if g.file.driver == "sec2" and g.file.mode == "r" else None
    seen[hash(g.id)] = g.name
    try:
        attrs, attr_error = attributes(g), ""
    except H5_ERRORS as e:
        attrs, attr_error = {}, str(e) or type(e).__name__
    arrays, groups, stored, others = {}, {}, {}, {}
    gid = g.id
    for key in gid:
        name = key.decode("utf-8", "surrogateescape")
        try:
            obj = h5py.h5o.open(gid, key) if gid.links.get_info(key).type == h5py.h5l.TYPE_HARD else None
            if isinstance(obj, h5py.h5g.GroupID):
                if (first := seen.get(hash(obj))) is not None:
                    others[name] = f"another name of the group {first!r}"
                else:
                    groups[name] = raw_group(h5py.Group(obj), seen, fd)
            elif isinstance(obj, h5py.h5d.DatasetID):
                s = stored_of(obj)
                if s.readable:
                    arrays[name] = values_of(obj, s, fd)
                stored[name] = s
            else:
                item = member_of(g, name)
                if isinstance(item, (h5py.Group, h5py.Dataset)):  # pragma: no cover - a hard link, handled above
                    raise TypeError(f"unexpected {type(item).__name__}")
                others[name] = item or "unreadable"
        except H5_ERRORS as e:
            others[name] = f"unreadable ({str(e) or type(e).__name__})"
    return RawGroup(attrs=attrs, arrays=arrays, groups=groups, stored=stored, others=others, attr_error=attr_error)


EMPTY = RawGroup({}, {}, {})


def float_text(v: Any) -> float | None:
    """``v`` (a number or its text) as a finite float, else None."""
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def group(raw: RawGroup, name: str) -> RawGroup:
    """Subgroup ``name`` of ``raw`` (empty if missing: :func:`root` reports that)."""
    return raw.groups.get(name, EMPTY)


def kind_of(g: RawGroup, name: str) -> str | None:
    """What member ``name`` of ``g`` is: ``"group"``, ``"dataset"`` (kept in the file or not), what else it is
    as text (``"a soft link to '/x'"``), or None if there is none."""
    if name in g.groups:
        return "group"
    if name in g.stored:
        return "dataset"
    return g.others.get(name)


# ---------------------------------------------------------------- the checks of `dwl check` on the raw store
def dataset(p: Problems, where: str, g: RawGroup, name: str, spec: Array, extendable: bool = False,
            **lengths: int | None) -> np.ndarray | None:
    """Dataset ``name`` of ``g`` if it is stored as ``spec`` says (:func:`layout_problem`) and its values are
    finite (numbers) or text (strings); else None.  One writers cannot extend (``extendable``: they must)
    is listed, and its values checked all the same."""
    if problem := member_problem(name, kind_of(g, name), "dataset") or layout_problem(
            name, g.stored[name], spec, **lengths):
        p.add(where, problem)
        return None
    if extendable and (problem := extend_problem(name, g.stored[name])):
        p.add(where, problem)
    a = g.arrays[name]
    if spec.dtype.startswith("f") and not np.isfinite(a).all():
        at = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])
        p.add(where, f"{name} contains NaN or infinity (first at index {at})")
        return None
    if spec.dtype == "str" and not all(as_text(x) is not None for x in a.flat):
        p.add(where, f"{name}: expected strings of UTF-8 text")
        return None
    return a


def members(p: Problems, where: str, g: RawGroup) -> None:
    """Every member of ``g`` (/sources, /runs, /records or a kind of record) is a group kept in the store file."""
    for name in (*g.stored, *g.others):
        p.add(where, member_problem(name, kind_of(g, name), "group") or "")


def unreadable(p: Problems, raw: RawGroup, at: str = "") -> None:
    """Every group whose attributes could not be read, anywhere in ``raw``."""
    if raw.attr_error:
        p.add(at or "/", f"attributes cannot be read ({raw.attr_error})")
    for name, g in raw.groups.items():
        unreadable(p, g, f"{at}/{name}")


# ---------------------------------------------------------------- the root
def _config(p: Problems, attrs: dict, name: str, model: type[BaseModel]) -> Any:
    try:
        return model.model_validate(parse_json(attrs.get(name)))
    except ValidationError as e:
        p.add("store", validation_message(f"{name} settings", e).removesuffix(" Fix the file and run again."))
    except ValueError as e:
        p.add("store", f"attribute {name}: not valid JSON settings ({e})")
    return None


def root(p: Problems, raw: RawGroup) -> tuple[Any, ...]:
    """The root's attributes; returns the settings (track, robot, policy), None where invalid."""
    root_schema(p, raw.attrs)
    return tuple(_config(p, raw.attrs, name, model) for name, model in CONFIGS.items())


def groups(p: Problems, raw: RawGroup) -> None:
    """The groups under the root are there, kept in the store file, and hold only groups."""
    for name in GROUPS:
        if problem := member_problem(f"/{name}", kind_of(raw, name), "group"):
            p.add("store", f"{problem}")
        else:
            members(p, f"/{name}", raw.groups[name])


# ---------------------------------------------------------------- runs
def run_ids(p: Problems, runs: RawGroup) -> list[int]:
    """The stored run numbers, sorted; they must be 1, 2, ... without gaps."""
    ids = []
    for key in runs.groups:
        if not is_number_key(key):
            p.add(f"run group {key!r}", "expected a six-digit run number")
        else:
            ids.append(int(key))
    ids.sort()
    if ids != list(range(1, len(ids) + 1)):
        missing = sorted(set(range(1, max(ids, default=0) + 1)) - set(ids))
        p.add("runs", f"numbered {ids[:3]}...{ids[-3:]}, expected 1..{len(ids)} without gaps (missing {missing[:5]})")
    return ids


def run_index(p: Problems, raw: RawGroup, n_runs: int) -> list[dict | None]:
    """The run index of a version-2 store (resizable, one row per run, each a JSON object); returns the rows,
    None where a row is not a JSON object (their attributes are checked as the runs' attributes:
    :func:`run_attrs`)."""
    data = dataset(p, "store", raw, RUN_INDEX, INDEX, extendable=True)
    if data is None:
        return []
    try:
        texts = rows_of(data)
    except ValueError as e:
        p.add("run_index", f"expected lines of UTF-8 text ({e})")
        return []
    if len(texts) != n_runs:
        p.add("run_index", f"has {len(texts)} rows for {n_runs} runs, expected one row per run")
    rows: list[dict | None] = []
    for i, text in enumerate(texts):
        try:
            rows.append(parse_row(text))
        except ValueError as e:
            p.add(f"run_index row {i}", f"not a JSON object ({e})")
            rows.append(None)
    return rows


def run_attrs(p: Problems, where: str, a: dict, run_id: int, source_kinds: dict) -> RunAttrs:
    """The attributes of run ``run_id`` (:func:`run_schema`, then what they must agree on); ``source_kinds``
    are the store's sources' kinds by name."""
    attrs = run_schema(p, where, a)
    if (stored_id := as_int(a.get("run_id"))) is not None and stored_id != run_id:
        p.add(where, f"attribute run_id is {stored_id}, expected {run_id}")
    run_index = as_int(a.get("run_index"))
    if attrs.kind in ("demonstration", "practice") and run_index is not None and run_index != run_id:
        p.add(where, f"run_index is {run_index}, expected the run number {run_id} (run i draws its numbers from (seed, i))")
    src = as_text(a.get("source"))
    if attrs.kind == "demonstration" and src and (src not in source_kinds or source_kinds[src] != "teacher"):
        p.add(where, f"attribute source: {src!r} is not a teacher source of the store")
    if attrs.names is not None and (unknown := [n for n in attrs.names if n not in source_kinds]):
        p.add(where, f"source_names lists {unknown}, which the store has no sources of")
    return attrs


def run_arrays(p: Problems, where: str, g: RawGroup) -> dict[str, np.ndarray] | None:
    """The datasets every run has, all with one row per step (None if any is unsound); ``steps`` and
    ``keys`` agree with them."""
    arrays = {name: dataset(p, where, g, name, spec) for name, spec in RUN_ARRAYS.items()}
    if arrays["obs"] is None or any(v is None for v in arrays.values()):
        return None
    k = arrays["obs"].shape[0]
    if any(v.shape[0] != k for v in arrays.values()):
        p.add(where, f"arrays have {[v.shape[0] for v in arrays.values()]} rows, expected {k} each")
        return None
    if (steps := as_int(g.attrs.get("steps"))) is not None and steps != k:
        p.add(where, f"attribute steps is {steps}, expected {k} (the rows of obs)")
    if kind_of(g, "keys") is not None:
        dataset(p, where, g, "keys", KEYS, k=k)
    return arrays


def learner_arrays(p: Problems, where: str, g: RawGroup, k: int, m: int | None) -> dict[str, np.ndarray | None]:
    """The learner's datasets the run has (None where unsound; none if ``m``, the number of its
    sources, is unknown): chosen sources and selection probabilities (rows in [0, 1] summing to 1,
    the chosen source with p > 0)."""
    opt = {}
    for name, spec in LEARNER_ARRAYS.items():
        if kind_of(g, name) is not None:
            if m is None:
                continue
            opt[name] = dataset(p, where, g, name, spec, k=k, m=m)
    if opt.get("chosen") is not None and opt.get("p") is not None:
        c, pr = opt["chosen"], opt["p"]
        if c.size and (c.min() < -1 or c.max() >= m):
            p.add(where, f"chosen: expected source indices in -1..{m - 1}, got {c.min()}..{c.max()}")
            opt["chosen"] = None
        elif pr.size and ((pr < 0).any() or (pr > 1).any() or np.abs(pr.sum(axis=1) - 1.0).max() > 1e-9):
            p.add(where, "p: expected probabilities in [0, 1] with every row summing to 1")
        elif c.size and (pr[np.arange(k)[c >= 0], c[c >= 0]] <= 0).any():
            p.add(where, "chosen: a step chose a source whose probability p was 0")
    return opt


# ---------------------------------------------------------------- sources
def source_attrs(p: Problems, where: str, name: str, a: dict, n_runs: int) -> tuple[str | None, int | None, float | None]:
    """The attributes of source ``name`` (:func:`source_schema`, its name, its entry run a stored run);
    returns its kind, order and log-weight (None where invalid)."""
    if not valid_source_name(name):
        p.add(where, f"expected a name of {SOURCE_NAME_RULE}")
    kind, order, intro, w = source_schema(p, where, a)
    if intro is not None and not (intro == NO_RUN or 1 <= intro <= n_runs):
        p.add(where, f"attribute introduced_run is {intro}, expected -1 or a stored run (1..{n_runs})")
    return kind, order, w


def point_arrays(p: Problems, where: str, g: RawGroup) -> dict[str, np.ndarray | None] | None:
    """The datasets of a source by name, one row per point, resizable (None where unsound; None for all
    without obs)."""
    obs = dataset(p, where, g, "obs", POINT_SETS["obs"], extendable=True)
    if obs is None:
        return None
    n = obs.shape[0]
    return {"obs": obs, **{name: dataset(p, where, g, name, spec, extendable=True, n=n)
                           for name, spec in POINT_SETS.items() if name != "obs"}}


# ---------------------------------------------------------------- records
def records(p: Problems, raw: RawGroup, practice_ids: set[int]) -> tuple[int, bool]:
    """Every record: numbering, a JSON object without NaN or infinity as payload, feedback naming a
    practice run.  Returns the number of records, and whether relearned weights were saved."""
    total, saved = 0, False
    for kind, g in group(raw, "records").groups.items():
        members(p, f"records '{kind}'", g)
        keys = sorted(g.groups)
        if not all(is_number_key(n) for n in keys) or keys != [number_key(i) for i in range(1, len(keys) + 1)]:
            p.add(f"records '{kind}'", f"numbered {keys[:5]}, expected 000001, 000002, ... without gaps")
        for n in keys:
            total += 1
            try:
                payload = parse_json(g.groups[n].attrs.get(PAYLOAD))
                if not isinstance(payload, dict):
                    raise ValueError("expected a JSON object")
            except (ValueError, TypeError) as e:
                p.add(f"record {kind} {n}", f"payload: {e}")
                continue
            if kind == "feedback" and payload.get("run") not in practice_ids:
                p.add(f"record {kind} {n}", f"run {show(payload.get('run'))} is not a stored practice run")
            saved = saved or (kind == "relearn" and bool(payload.get("saved")))
    return total, saved
