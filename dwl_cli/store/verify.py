"""The structural checks of ``dwl check`` on a raw store (:func:`dwl_cli.store.read_raw`): that every
attribute has its type, every dataset the shape, dtype and finite values :mod:`dwl_cli.store.schema`
gives it, and runs and records are numbered as a writer numbers them.

Each check adds what it finds to a :class:`Problems` list and returns what it read soundly (None
for what it could not), so that :mod:`dwl_cli.app.check` can go on to what the values mean (the
track's geometry, metrics, weight updates, bounds, where points came from).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

import numpy as np
from pydantic import BaseModel, ValidationError

from dwl_cli.io.loaders import parser_limit, validation_message
from dwl_cli.store.reader import RawGroup
from dwl_cli.store.schema import (
    CONFIGS,
    GROUPS,
    KEYS,
    LEARNER_ARRAYS,
    NO_RUN,
    OUTCOMES,
    PAYLOAD,
    POINT_SETS,
    ROOT_TEXT_ATTRS,
    RUN_ARRAYS,
    RUN_KINDS,
    RUN_METRICS,
    RUN_TEXT_ATTRS,
    SOURCE_KINDS,
    SOURCE_NAME_RULE,
    Array,
    is_number_key,
    number_key,
    valid_source_name,
)

EMPTY = RawGroup({}, {}, {})


@dataclass
class Problems:
    """Every problem found, as ``"<where>: <text>"`` lines in the order found."""

    items: list[str] = field(default_factory=list)

    def add(self, where: str, text: str) -> None:
        self.items.append(f"{where}: {text}")


def show(v: Any) -> str:
    """``repr`` of a stored value, numpy scalars shown as Python numbers."""
    return repr(v.item() if isinstance(v, np.generic) else v)


def as_int(v: Any) -> int | None:
    """``v`` as an int if it is an integer (numpy or Python, not bool), else None."""
    if isinstance(v, (bool, np.bool_)):
        return None
    if isinstance(v, (int, np.integer)):
        return int(v)
    return None


def as_float(v: Any) -> float | None:
    """``v`` as a finite float if it is a real number, else None."""
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
        return None
    return float(v) if math.isfinite(float(v)) else None


def as_text(v: Any) -> str | None:
    return v if isinstance(v, str) else None


def float_text(v: Any) -> float | None:
    """``v`` (a number or its text) as a finite float, else None."""
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def parse_json(v: Any) -> Any:
    """JSON text parsed, refusing NaN and infinity (ValueError)."""
    def refuse(c: str) -> None:
        raise ValueError(f"{c} is not allowed")

    if not isinstance(v, str):
        raise ValueError(f"expected JSON text, got {type(v).__name__}")
    try:
        return json.loads(v, parse_constant=refuse)
    except RecursionError:
        raise ValueError(parser_limit(RecursionError())) from None


def group(raw: RawGroup, name: str) -> RawGroup:
    """Subgroup ``name`` of ``raw`` (empty if missing: :func:`root` reports that)."""
    return raw.groups.get(name, EMPTY)


def dataset(p: Problems, where: str, arrays: dict, name: str, spec: Array, **lengths: int | None) -> np.ndarray | None:
    """Dataset ``name`` if it has the shape of ``spec`` (lengths not given: any), its dtype (f8, or any
    integers) and finite values."""
    shape = spec.shape_for(**lengths)
    if name not in arrays:
        p.add(where, f"dataset {name} is missing")
        return None
    a = np.asarray(arrays[name])
    want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        p.add(where, f"{name} has shape {a.shape}, expected {want}")
        return None
    if not spec.ints and a.dtype != np.float64:
        p.add(where, f"{name} has dtype {a.dtype}, expected float64")
        return None
    if spec.ints and a.dtype.kind not in "iu":
        p.add(where, f"{name} has dtype {a.dtype}, expected integers")
        return None
    if not spec.ints and not np.isfinite(a).all():
        at = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])
        p.add(where, f"{name} contains NaN or infinity (first at index {at})")
        return None
    return a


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
    a = raw.attrs
    for name in ROOT_TEXT_ATTRS:
        if not as_text(a.get(name)):
            p.add("store", f"attribute {name}: expected a non-empty string, got {show(a.get(name))}")
    if "written_by" in a and not as_text(a["written_by"]):
        p.add("store", f"attribute written_by: expected a dwl version, got {show(a['written_by'])}")
    try:
        datetime.fromisoformat(str(a.get("created")))
    except ValueError:
        p.add("store", f"attribute created: expected an ISO date and time, got {show(a.get('created'))}")
    return tuple(_config(p, a, name, model) for name, model in CONFIGS.items())


def groups(p: Problems, raw: RawGroup) -> None:
    """The groups under the root are there."""
    for name in GROUPS:
        if name not in raw.groups:
            p.add("store", f"group /{name} is missing")


# ---------------------------------------------------------------- runs
@dataclass(frozen=True)
class RunAttrs:
    """What a run's attributes say, None where a check failed."""

    kind: str | None
    scalars: dict[str, float | None]
    names: tuple[str, ...] | None
    extra: dict | None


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


def run_attrs(p: Problems, where: str, a: dict, run_id: int, source_kinds: dict) -> RunAttrs:
    """The attributes of run ``run_id``; ``source_kinds`` are the store's sources' kinds by name."""
    if as_int(a.get("run_id")) != run_id:
        p.add(where, f"attribute run_id is {show(a.get('run_id'))}, expected {run_id}")
    kind = as_text(a.get("kind"))
    if kind not in RUN_KINDS:
        p.add(where, f"attribute kind is {show(a.get('kind'))}, expected one of {', '.join(RUN_KINDS)}")
    if a.get("outcome") not in OUTCOMES:
        p.add(where, f"attribute outcome is {show(a.get('outcome'))}, expected one of {', '.join(OUTCOMES)}")
    for name in RUN_TEXT_ATTRS:
        if as_text(a.get(name)) is None:
            p.add(where, f"attribute {name}: expected a string, got {show(a.get(name))}")
    seed = as_text(a.get("seed"))
    if seed is None or not seed.isdigit():
        p.add(where, f"attribute seed: expected a decimal string of a seed >= 0, got {show(a.get('seed'))}")
    run_index = as_int(a.get("run_index"))
    if run_index is None:
        p.add(where, f"attribute run_index: expected an integer, got {show(a.get('run_index'))}")
    elif kind in ("demonstration", "practice") and run_index != run_id:
        p.add(where, f"run_index is {run_index}, expected the run number {run_id} (run i draws its numbers from (seed, i))")
    src = a.get("source")
    if kind == "demonstration" and src and (src not in source_kinds or source_kinds[src] != "teacher"):
        p.add(where, f"attribute source: {src!r} is not a teacher source of the store")
    scalars = {name: as_float(a.get(name)) for name in RUN_METRICS}
    for name, v in scalars.items():
        if v is None:
            p.add(where, f"attribute {name}: expected a finite number, got {show(a.get(name))}")
    try:
        names = tuple(parse_json(a.get("source_names")))
        if not all(isinstance(n, str) for n in names) or len(set(names)) != len(names):
            raise ValueError("expected distinct source names")
    except (ValueError, TypeError) as e:
        p.add(where, f"attribute source_names: expected a JSON list of source names ({e})")
        names = None
    try:
        extra = parse_json(a.get("extra"))
        if not isinstance(extra, dict):
            raise ValueError("expected a JSON object")
    except (ValueError, TypeError) as e:
        p.add(where, f"attribute extra: {e}")
        extra = None
    if names is not None and (unknown := [n for n in names if n not in source_kinds]):
        p.add(where, f"source_names lists {unknown}, which the store has no sources of")
    return RunAttrs(kind, scalars, names, extra)


def run_arrays(p: Problems, where: str, g: RawGroup) -> dict[str, np.ndarray] | None:
    """The datasets every run has, all with one row per step (None if any is unsound); ``steps`` and
    ``keys`` agree with them."""
    arrays = {name: dataset(p, where, g.arrays, name, spec) for name, spec in RUN_ARRAYS.items()}
    if arrays["obs"] is None or any(v is None for v in arrays.values()):
        return None
    k = arrays["obs"].shape[0]
    if any(v.shape[0] != k for v in arrays.values()):
        p.add(where, f"arrays have {[v.shape[0] for v in arrays.values()]} rows, expected {k} each")
        return None
    if as_int(g.attrs.get("steps")) != k:
        p.add(where, f"attribute steps is {show(g.attrs.get('steps'))}, expected {k} (the rows of obs)")
    if "keys" in g.arrays and (np.asarray(g.arrays["keys"]).shape != KEYS.shape_for(k=k)
                               or not all(isinstance(x, str) for x in g.arrays["keys"])):
        p.add(where, f"keys: expected {k} strings")
    return arrays


def learner_arrays(p: Problems, where: str, g: RawGroup, k: int, m: int | None) -> dict[str, np.ndarray | None]:
    """The learner's datasets the run has (None where unsound; none if ``m``, the number of its
    sources, is unknown): chosen sources and selection probabilities (rows in [0, 1] summing to 1,
    the chosen source with p > 0)."""
    opt = {}
    for name, spec in LEARNER_ARRAYS.items():
        if name in g.arrays:
            if m is None:
                continue
            opt[name] = dataset(p, where, g.arrays, name, spec, k=k, m=m)
    if opt.get("chosen") is not None and opt.get("p") is not None:
        c, pr = opt["chosen"], opt["p"]
        if c.size and (c.min() < -1 or c.max() >= m):
            p.add(where, f"chosen: expected source indices in -1..{m - 1}, got {c.min()}..{c.max()}")
            opt["chosen"] = None
        elif pr.size and ((pr < 0).any() or (pr > 1).any() or not np.allclose(pr.sum(axis=1), 1.0, rtol=0, atol=1e-9)):
            p.add(where, "p: expected probabilities in [0, 1] with every row summing to 1")
        elif c.size and (pr[np.arange(k)[c >= 0], c[c >= 0]] <= 0).any():
            p.add(where, "chosen: a step chose a source whose probability p was 0")
    return opt


# ---------------------------------------------------------------- sources
def source_attrs(p: Problems, where: str, name: str, a: dict, n_runs: int) -> tuple[str | None, int | None, float | None]:
    """The attributes of source ``name``; returns its kind, order and log-weight (None where invalid)."""
    if not valid_source_name(name):
        p.add(where, f"expected a name of {SOURCE_NAME_RULE}")
    kind = a.get("kind")
    if kind not in SOURCE_KINDS:
        p.add(where, f"attribute kind is {kind!r}, expected one of {', '.join(SOURCE_KINDS)}")
        kind = None
    if as_text(a.get("description")) is None:
        p.add(where, f"attribute description: expected a string, got {show(a.get('description'))}")
    if (order := as_int(a.get("order"))) is None:
        p.add(where, f"attribute order: expected an integer, got {show(a.get('order'))}")
    intro = as_int(a.get("introduced_run"))
    if intro is None or not (intro == NO_RUN or 1 <= intro <= n_runs):
        p.add(where, f"attribute introduced_run is {show(a.get('introduced_run'))}, expected -1 or a stored run (1..{n_runs})")
    if (w := as_float(a.get("log_weight"))) is None:
        p.add(where, f"attribute log_weight: expected a finite number, got {show(a.get('log_weight'))}")
    return kind, order, w


def point_arrays(p: Problems, where: str, g: RawGroup) -> dict[str, np.ndarray | None] | None:
    """The datasets of a source by name, one row per point (None where unsound; None for all without obs)."""
    obs = dataset(p, where, g.arrays, "obs", POINT_SETS["obs"])
    if obs is None:
        return None
    n = obs.shape[0]
    return {"obs": obs, **{name: dataset(p, where, g.arrays, name, spec, n=n)
                           for name, spec in POINT_SETS.items() if name != "obs"}}


# ---------------------------------------------------------------- records
def records(p: Problems, raw: RawGroup, practice_ids: set[int]) -> tuple[int, bool]:
    """Every record: numbering, a JSON object without NaN or infinity as payload, feedback naming a
    practice run.  Returns the number of records, and whether relearned weights were saved."""
    total, saved = 0, False
    for kind, g in group(raw, "records").groups.items():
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
