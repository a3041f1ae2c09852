"""The layout of a dwl store (schema version 2), defined once, as data the reader, the writer and
``dwl check`` (:mod:`dwl_cli.store.verify`, :mod:`dwl_cli.app.check`) read.

Layout::

    /                    attrs: format="dwl-store", schema_version, dwl_version (of the dwl that
                         created it), written_by (the dwl version of the last write; absent in
                         stores written before it was added), created (ISO UTC), track, robot,
                         policy (JSON)
    /sources/<name>      attrs: kind, description, introduced_run (-1 = none), log_weight, order
        obs (n,5) f8  act (n,2) f8  origin_run (n,) i8  origin_step (n,) i8
                         (chunked, resizable; -1 = not taken from a stored run / step)
    /run_index (b,) u1   (chunked, resizable) UTF-8 JSON lines: line i is the attributes of run i + 1
                         as one JSON object: run_id, kind, source ("" = none), driver, seed (decimal
                         string, as seeds may exceed 64 bits), run_index, track, outcome, steps,
                         distance, mean_speed, reward, source_names (JSON list), extra (JSON dict)
    /runs/<run_id:06d>   (no attributes: they are the run's row of /run_index)
        obs (k,5) f8  act (k,2) f8  pose (k,3) f8  speed (k,) f8  progress (k,) f8
        optional: chosen (k,) i2, p (k,m) f8, log_weights_before (m,) f8,
                  log_weights_after (m,) f8, keys (k,) utf-8 strings
    /records/<kind>/<n:06d>  attrs: payload (JSON)

Version 1 had no run index: each run group held its attributes itself.  A version-1 store is read as it
is, and its next write moves the attributes into the index (:mod:`dwl_cli.store.index`).  The index is
what the store's summary reads instead of every run group: a commit costs what it adds, not what is
stored.

Sources are listed in insertion order (``order``), runs and records by number (1, 2, ... after the
highest stored: :func:`next_number`).  NaN and infinity are refused in everything written.
Dataset shapes are written with symbols: ``n`` points of a source, ``k`` steps of a run, ``m``
sources a run chose from (:meth:`Array.shape_for` fills them in).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import get_args

from dwl_cli.core.models import PolicyConfig, RobotConfig, TrackConfig
from dwl_cli.core.types import SOURCE_KINDS, Outcome, RunKind

FORMAT = "dwl-store"
"""The root attribute ``format`` of every dwl store."""
SCHEMA_VERSION = 2
"""The schema version this dwl writes (2: with the run index)."""
SUPPORTED_VERSIONS = (1, 2)
"""The schema versions this dwl reads (a version-1 store becomes version 2 at its next write)."""

GROUPS = ("sources", "runs", "records")
"""The groups under the root."""
ROOT_TEXT_ATTRS = ("dwl_version", "created")
"""Root attributes that are non-empty strings (``written_by`` too, when present)."""
CONFIGS = {"track": TrackConfig, "robot": RobotConfig, "policy": PolicyConfig}
"""Root attributes holding the experiment's settings as JSON, and the model each is read with."""


@dataclass(frozen=True)
class Array:
    """A dataset: its shape, with symbols for the lengths (``n`` points, ``k`` steps, ``m`` sources, ``b``
    bytes), and its dtype (``f8``, ``i8``, ``i2``, ``u1`` or ``str`` for UTF-8 strings)."""

    shape: tuple[int | str, ...]
    dtype: str

    def shape_for(self, **lengths: int | None) -> tuple[int | None, ...]:
        """The shape with the given lengths filled in (a length not given is None: any)."""
        return tuple(d if isinstance(d, int) else lengths.get(d) for d in self.shape)

    @property
    def ints(self) -> bool:
        """Whether the dataset holds integers."""
        return self.dtype.startswith("i")


SOURCE_ATTRS = ("kind", "description", "introduced_run", "log_weight", "order")
"""The attributes of a source group."""
NO_RUN = -1
"""``introduced_run``, ``origin_run`` and ``origin_step`` of what was not taken from a stored run."""
POINT_SETS = {"obs": Array(("n", 5), "f8"), "act": Array(("n", 2), "f8"),
              "origin_run": Array(("n",), "i8"), "origin_step": Array(("n",), "i8")}
"""The datasets of a source, one row per point (chunked and resizable along ``n``)."""
CHUNK = 4096
"""Rows per chunk of a source's datasets."""
EXACT_ACTION_KINDS = ("teacher", "confirmation")
"""Source kinds whose points taken from a run hold that run's executed actions, as they were."""

RUN_SCALARS = {"run_id": int, "kind": str, "driver": str, "seed": int, "run_index": int, "outcome": str,
               "steps": int, "distance": float, "mean_speed": float, "reward": float}
"""The scalar attributes of a run and the type each is read as (``seed`` is stored as a decimal string)."""
RUN_TEXT_ATTRS = ("driver", "track", "source")
"""Run attributes that are strings (``source`` = "" for none)."""
RUN_METRICS = ("distance", "mean_speed", "reward")
"""Run attributes that are finite numbers following from the trace."""
RUN_JSON_ATTRS = ("source_names", "extra")
"""Run attributes holding JSON: the list of the sources a run chose from, and a dict of extras."""
RUN_KINDS: tuple[str, ...] = get_args(RunKind)
OUTCOMES: tuple[str, ...] = get_args(Outcome)
RUN_ARRAYS = {"obs": Array(("k", 5), "f8"), "act": Array(("k", 2), "f8"), "pose": Array(("k", 3), "f8"),
              "speed": Array(("k",), "f8"), "progress": Array(("k",), "f8")}
"""The datasets of every run, one row per step."""
LEARNER_ARRAYS = {"chosen": Array(("k",), "i2"), "p": Array(("k", "m"), "f8"),
                  "log_weights_before": Array(("m",), "f8"), "log_weights_after": Array(("m",), "f8")}
"""The optional datasets of a learner's run; a practice run has all four."""
KEYS = Array(("k",), "str")
"""The optional dataset ``keys`` of a run: the teleop key log of a demonstration."""
RUN_INDEX = "run_index"
"""The root dataset of the run index (version 2): one JSON line per run, its attributes, in run order."""
INDEX = Array(("b",), "u1")
"""The run index: ``b`` bytes of UTF-8 JSON lines (chunked and resizable along ``b``: a commit appends its
runs' lines, so that the index stays a few contiguous chunks, one read)."""
INDEX_CHUNK = 2**13
"""Bytes per chunk of the run index."""
RUN_ATTRS = (*RUN_SCALARS, "source", "track", *RUN_JSON_ATTRS)
"""Every attribute of a run, as a row of the run index holds them."""

RECORD_KINDS = {"import": "points imported from a file", "feedback": "advice on a practice run (``run``)",
                "evaluation": "an evaluation of the learned weights",
                "relearn": "relearned weights (``saved``: whether their mean became the store's)",
                "weights": "source weights of a weighting method (`dwl weigh`; the store's own are unchanged)"}
"""The kinds of record dwl writes, under /records/<kind>."""
WEIGHTS_RECORD = "weights"
"""The record kind of a weighing (`dwl weigh`)."""
PAYLOAD = "payload"
"""The attribute of a record holding its JSON payload."""
NUMBER_DIGITS = 6
"""Runs and records are numbered ``000001``, ``000002``, ..."""


def number_key(n: int) -> str:
    """The group name of run or record number ``n``."""
    return f"{int(n):0{NUMBER_DIGITS}d}"


def is_number_key(key: str) -> bool:
    """Whether ``key`` is the group name of a run or record number."""
    return len(key) == NUMBER_DIGITS and key.isdigit()


def next_number(keys: Iterable[str]) -> int:
    """The number of the next run or record after the groups ``keys``: one past the highest (1 if none)."""
    return max(map(int, keys), default=0) + 1


SOURCE_NAME_RULE = "1-64 letters, digits, '-', '_' or '.'"


def valid_source_name(name: str) -> bool:
    """Whether ``name`` is a source name dwl writes: 1-64 letters, digits, '-', '_' or '.', not starting with '.'."""
    return bool(name) and len(name) <= 64 and all(c.isalnum() or c in "-_." for c in name) and not name.startswith(".")


__all__ = ["CHUNK", "CONFIGS", "EXACT_ACTION_KINDS", "FORMAT", "GROUPS", "INDEX", "INDEX_CHUNK", "KEYS", "LEARNER_ARRAYS", "NO_RUN",
           "NUMBER_DIGITS", "OUTCOMES", "PAYLOAD", "POINT_SETS", "RECORD_KINDS", "ROOT_TEXT_ATTRS", "RUN_ARRAYS",
           "RUN_ATTRS", "RUN_INDEX", "RUN_JSON_ATTRS", "RUN_KINDS", "RUN_METRICS", "RUN_SCALARS", "RUN_TEXT_ATTRS", "SCHEMA_VERSION",
           "SOURCE_ATTRS", "SOURCE_KINDS", "SOURCE_NAME_RULE", "SUPPORTED_VERSIONS", "WEIGHTS_RECORD", "Array", "is_number_key", "next_number", "number_key", "valid_source_name"]
