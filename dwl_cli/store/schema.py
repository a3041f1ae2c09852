"""The layout of a dwl store (schema version 3; README, "The store"): ``log/`` entries (:class:`Entry`), ``data/``
files of datasets (``runs/<run_id:06d>/<name>``, ``points/<source>/<name>``) and ``tmp/``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable, Literal, get_args

from pydantic import BaseModel, ConfigDict, Field

from dwl_cli.core.types import Outcome, RunKind, SourceKind

FORMAT = "dwl-store"
SCHEMA_VERSION = 3
SUPPORTED_VERSIONS = (3,)
CHECKPOINT_EVERY = 64
"""Every this many versions a commit also writes a checkpoint, packs points and removes old garbage."""
ENTRY_LIMIT = 256 * 2**20
"""The most bytes a log entry or checkpoint may have; a larger file is refused unread."""


@dataclass(frozen=True)
class Array:
    """A dataset's shape (symbols ``n`` points, ``k`` steps, ``m`` sources for lengths) and dtype (``f8``, ``i2``)."""

    shape: tuple[int | str, ...]
    dtype: str

    def shape_for(self, **lengths: int | None) -> tuple[int | None, ...]:
        """The shape with the given lengths filled in (a length not given is None: any)."""
        return tuple(d if isinstance(d, int) else lengths.get(d) for d in self.shape)

    @property
    def ints(self) -> bool:
        return self.dtype.startswith("i")


NO_RUN = -1
"""``origin_run`` and ``origin_step`` of a point not taken from a stored run."""
POINT_SETS = {"obs": Array(("n", 5), "f8"), "act": Array(("n", 2), "f8"),
              "origin_run": Array(("n",), "i8"), "origin_step": Array(("n",), "i8")}
EXACT_ACTION_KINDS = ("teacher", "confirmation")
"""Source kinds whose points taken from a run hold that run's executed actions, as they were."""
RUN_ARRAYS = {"obs": Array(("k", 5), "f8"), "act": Array(("k", 2), "f8"), "pose": Array(("k", 3), "f8"),
              "speed": Array(("k",), "f8"), "progress": Array(("k",), "f8")}
LEARNER_ARRAYS = {"chosen": Array(("k",), "i2"), "p": Array(("k", "m"), "f8"),
                  "log_weights_before": Array(("m",), "f8"), "log_weights_after": Array(("m",), "f8")}
"""The optional datasets of a learner's run; a practice run has all four."""
KEYS = "keys"
"""The optional dataset of a demonstration's teleop key log: a JSON list of strings as UTF-8 bytes."""
RUN_METRICS = ("distance", "mean_speed", "reward")
RUN_KINDS: tuple[str, ...] = get_args(RunKind)
OUTCOMES: tuple[str, ...] = get_args(Outcome)
WEIGHTS_RECORD = "weights"
NUMBERED_RECORDS = (WEIGHTS_RECORD, "evaluation", "relearn")
"""The kinds of record a user names by number (`dwl evaluate --weights N`, `dwl plot --record N`): one numbering
across them, 1, 2, ... in the order they were put; the others (feedback, import) have no number."""


def numbered(records: Iterable[tuple[str, Any]]) -> list[tuple[int, str, Any]]:
    """The (number, kind, payload) of each record of a :data:`NUMBERED_RECORDS` kind in ``records``, in order."""
    kept = [(k, p) for k, p in records if k in NUMBERED_RECORDS]
    return [(i, k, p) for i, (k, p) in enumerate(kept, start=1)]


def number_key(n: int) -> str:
    return f"{int(n):06d}"


SOURCE_NAME_RULE = "1-64 letters, digits, '-', '_' or '.'"


def valid_source_name(name: str) -> bool:
    """Whether ``name`` is :data:`SOURCE_NAME_RULE` and does not start with '.'."""
    return bool(name) and len(name) <= 64 and all(c.isalnum() or c in "-_." for c in name) and not name.startswith(".")


# ---------------------------------------------------------------- the log
_STRICT = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
FileName = Field(pattern=r"^data/[0-9a-f]{32}\.h5$")


class FileRow(BaseModel):
    """A data file of the store: its SHA-256 and its size in bytes."""

    model_config = _STRICT
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    size: int = Field(ge=0)


class SourceRow(BaseModel):
    """A source: its kind, description, the run that introduced it (None: none) and its log-weight."""

    model_config = _STRICT
    kind: SourceKind
    description: str = ""
    introduced_run: int | None = Field(default=None, ge=0)
    log_weight: float = 0.0


class PointsRow(BaseModel):
    """``n`` points of ``source`` in ``file`` (under ``points/<source>``)."""

    model_config = _STRICT
    source: str
    file: str = FileName
    n: int = Field(gt=0)


class RunRow(BaseModel):
    """A run's scalars, and the data file holding its arrays (under ``runs/<run_id:06d>``)."""

    model_config = _STRICT
    run_id: int = Field(gt=0)
    kind: RunKind
    source: str | None
    driver: str
    seed: int
    run_index: int
    track: str
    outcome: Outcome
    steps: int = Field(ge=0)
    distance: float
    mean_speed: float
    reward: float
    source_names: tuple[str, ...]
    extra: dict[str, Any]
    learner: tuple[Literal["chosen", "p", "log_weights_before", "log_weights_after"], ...]
    """Which of :data:`LEARNER_ARRAYS` the run's data has."""
    keys: bool
    file: str = FileName


class Entry(BaseModel):
    """One commit: what it changes.  A checkpoint is an Entry with ``base`` set, holding everything."""

    model_config = _STRICT
    format: Literal["dwl-store"]
    schema_version: Literal[3]
    version: int = Field(gt=0)
    parent: str | None = Field(pattern=r"^[0-9a-f]{64}$")
    """The SHA-256 of the previous version's entry (None for version 1)."""
    base: bool = False
    dwl_version: str
    time: str
    settings: dict[str, Any] = {}
    """``created``, ``track``, ``robot``, ``policy``: the ones this commit sets."""
    sources: dict[str, SourceRow] = {}
    """The sources this commit adds, in insertion order."""
    log_weights: dict[str, float] = {}
    files: dict[str, FileRow] = {}
    points: list[PointsRow] = []
    repack: bool = False
    """``points`` replaces every earlier points row (the points packed into fewer files)."""
    runs: list[RunRow] = []
    records: list[tuple[str, dict[str, Any]]] = []
