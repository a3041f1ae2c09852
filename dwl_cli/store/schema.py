"""The layout of a dwl store (README, "The store"): ``log/`` entries (:class:`Entry`), ``data/`` files of datasets
(``runs/<run_id:06d>/<name>``, ``points/<source>/<name>``) and ``tmp/``.  A racetrack store is schema version 3
(one without ``settings.domain`` is the racetrack of its ``track`` and ``robot``); a store of another domain is 4."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any, Iterable, Literal, Union, get_args

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, field_validator, model_serializer, model_validator

from dwl_cli.core.spaces import ACT_NAMES, OBS_NAMES
from dwl_cli.core.types import Outcome, RunKind, SourceKind

FORMAT = "dwl-store"
SCHEMA_VERSION = 3
"""The schema of a racetrack store."""
DOMAIN_SCHEMA_VERSION = 4
"""The schema of a store of any other domain."""
SUPPORTED_VERSIONS = (3, 4)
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
POINT_SETS = {"obs": Array(("n", "d"), "f8"), "act": Array(("n", "q"), "f8"),
              "origin_run": Array(("n",), "i8"), "origin_step": Array(("n",), "i8")}
EXACT_ACTION_KINDS = ("teacher", "confirmation")
"""Source kinds whose points taken from a run hold that run's executed actions, as they were."""
RUN_ARRAYS = {"obs": Array(("k", "d"), "f8"), "act": Array(("k", "q"), "f8"), "pose": Array(("k", 3), "f8"),
              "speed": Array(("k",), "f8"), "progress": Array(("k",), "f8")}
"""A run's datasets (d, q: the domain's observation and action dimensions); a racetrack run has all of them."""
RACETRACK_ARRAYS = ("pose", "speed", "progress")
"""The datasets only a racetrack run has."""
RACETRACK_METRICS = ("distance", "mean_speed")
"""The run metrics only a racetrack run has."""
LEARNER_ARRAYS = {"chosen": Array(("k",), "i2"), "p": Array(("k", "m"), "f8"),
                  "log_weights_before": Array(("m",), "f8"), "log_weights_after": Array(("m",), "f8")}
"""The optional datasets of a learner's run; a practice run has all four."""
KEYS = "keys"
"""The optional dataset of a demonstration's teleop key log: a JSON list of strings as UTF-8 bytes."""
RUN_METRICS = ("distance", "mean_speed", "reward")
"""A racetrack run's metrics; a run of another domain has ``reward`` and may have ``ret`` and ``metrics``."""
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


# ---------------------------------------------------------------- the domain (settings.domain)
Bound = Annotated[float | None, Field(allow_inf_nan=False)]
"""A space's bound: a finite number, or None for an infinite one."""


class SpaceRecord(BaseModel):
    """A Box space: low (n,), high (n,) (None: unbounded) and a name per dimension."""

    model_config = _STRICT
    low: tuple[Bound, ...] = Field(min_length=1)
    high: tuple[Bound, ...] = Field(min_length=1)
    names: tuple[str, ...] = Field(min_length=1)

    @model_validator(mode="after")
    def _consistent(self) -> SpaceRecord:
        if not len(self.low) == len(self.high) == len(self.names):
            raise ValueError(f"low, high and names must have one entry per dimension; got {len(self.low)}, "
                             f"{len(self.high)} and {len(self.names)}")
        if bad := [i for i, (lo, hi) in enumerate(zip(self.low, self.high)) if lo is not None and hi is not None
                   and lo > hi]:
            raise ValueError(f"low[{bad[0]}] = {self.low[bad[0]]} is above high[{bad[0]}] = {self.high[bad[0]]}")
        return self

    @property
    def dim(self) -> int:
        return len(self.names)


class SuccessRecord(BaseModel):
    """How a run's success is decided: by ``info["is_success"]``, or by its return reaching ``threshold``."""

    model_config = _STRICT
    by: Literal["is_success", "return"]
    threshold: float | None = None

    @model_validator(mode="after")
    def _threshold(self) -> SuccessRecord:
        if self.by == "return" and self.threshold is None:
            raise ValueError("by 'return' needs a threshold (a number)")
        return self


class GymDomainRecord(BaseModel):
    """A Gymnasium environment: its id and kwargs, the package versions it ran with, its spaces, step limit,
    success criterion and the bounds [lo, hi] of the return that normalise a run's reward to [0, 1]."""

    model_config = _STRICT
    kind: Literal["gym"]
    env_id: str = Field(min_length=1)
    kwargs: dict[str, Any] = {}
    versions: dict[str, str] = {}
    observation: SpaceRecord
    action: SpaceRecord
    max_steps: int = Field(gt=0)
    success: SuccessRecord
    reward_bounds: tuple[float, float]

    @field_validator("reward_bounds")
    @classmethod
    def _bounds(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not v[0] < v[1]:
            raise ValueError(f"expected [lo, hi] with lo < hi, got {list(v)}")
        return v


class RacetrackDomainRecord(BaseModel):
    """The racetrack of a track and a robot (as the ``track`` and ``robot`` settings)."""

    model_config = _STRICT
    kind: Literal["racetrack"]
    track: dict[str, Any]
    robot: dict[str, Any]
    observation: SpaceRecord
    action: SpaceRecord
    max_steps: int = Field(gt=0)


DomainRecord = Annotated[Union[GymDomainRecord, RacetrackDomainRecord], Field(discriminator="kind")]
DOMAIN = TypeAdapter(DomainRecord)
"""Validates a ``settings.domain``: ``DOMAIN.validate_python(d)``."""
RACETRACK_DIMS = (len(OBS_NAMES), len(ACT_NAMES))
"""The observation and action dimensions of the racetrack (a store without ``settings.domain``)."""


def domain_problem(d: Any) -> str | None:
    """What is wrong with ``d`` as a ``settings.domain`` (``field: message``), or None."""
    try:
        DOMAIN.validate_python(d)
    except ValidationError as e:
        err = e.errors()[0]
        where = ".".join(map(str, ("domain", *err["loc"])))
        return f"{where}: {err['msg'].removeprefix('Value error, ')}"
    return None


@dataclass(frozen=True)
class Layout:
    """What a store's domain sets of its datasets: observation and action dimensions d and q, and whether its
    runs are racetrack runs (with :data:`RACETRACK_ARRAYS` and :data:`RACETRACK_METRICS`)."""

    d: int
    q: int
    racetrack: bool

    @property
    def run_arrays(self) -> tuple[str, ...]:
        return tuple(RUN_ARRAYS) if self.racetrack else tuple(k for k in RUN_ARRAYS if k not in RACETRACK_ARRAYS)

    @property
    def schema_version(self) -> int:
        return SCHEMA_VERSION if self.racetrack else DOMAIN_SCHEMA_VERSION


def layout_of(settings: dict[str, Any]) -> Layout:
    """The layout of a store with ``settings`` (already validated: see :class:`Entry`)."""
    d = settings.get("domain")
    if not isinstance(d, dict):
        return Layout(*RACETRACK_DIMS, True)
    return Layout(len(d["observation"]["names"]), len(d["action"]["names"]), d["kind"] == "racetrack")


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
    distance: float | None = None
    """A racetrack run's distance in m and mean speed in m/s (None: not a racetrack run)."""
    mean_speed: float | None = None
    reward: float
    ret: float | None = None
    """The raw return (the sum of the steps' rewards), if the domain gives one."""
    metrics: dict[str, float] = {}
    """The domain's other metrics of the run, by name."""
    source_names: tuple[str, ...]
    extra: dict[str, Any]
    learner: tuple[Literal["chosen", "p", "log_weights_before", "log_weights_after"], ...]
    """Which of :data:`LEARNER_ARRAYS` the run's data has."""
    keys: bool
    file: str = FileName

    @model_serializer(mode="wrap")
    def _dump(self, handler: Any) -> dict[str, Any]:
        """Without the fields a racetrack run does not set (so a schema 3 entry is as an older dwl wrote it)."""
        out = handler(self)
        for k in ("distance", "mean_speed", "ret"):
            if out.get(k, 0) is None:
                del out[k]
        if not out.get("metrics", 1):
            del out["metrics"]
        return out


class Entry(BaseModel):
    """One commit: what it changes.  A checkpoint is an Entry with ``base`` set, holding everything."""

    model_config = _STRICT
    format: Literal["dwl-store"]
    schema_version: Literal[3, 4]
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

    @field_validator("settings")
    @classmethod
    def _domain(cls, v: dict[str, Any]) -> dict[str, Any]:
        if "domain" in v and (p := domain_problem(v["domain"])) is not None:
            raise ValueError(p)
        return v

    @model_validator(mode="after")
    def _version(self) -> Entry:
        if (d := self.settings.get("domain")) is not None and (d["kind"] == "racetrack") != (self.schema_version == 3):
            raise ValueError(f"schema {self.schema_version} with a {d['kind']} domain (3 is the racetrack's, "
                             f"{DOMAIN_SCHEMA_VERSION} any other's)")
        return self
