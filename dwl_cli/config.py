"""Pydantic models of every file and setting a user writes, and their loaders.

Files: track (TOML, ``tracks/``), teacher profile (TOML, ``teachers/``),
robot settings (TOML, optional).  Every loader turns a parse or validation
failure into one :class:`~dwl_cli.errors.InputError` line naming the file, the
field, what was expected and what to do.  NaN and infinity are refused
everywhere (``allow_inf_nan=False``).

Shipped files are found by name (``paper``, ``expert``) in the package data of
an installed wheel, or in the source tree's ``tracks/`` and ``teachers/``; any
other value is taken as a path to the user's own file.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from dwl_cli.errors import InputError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

_STRICT = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


# ---------------------------------------------------------------- tracks
class Straight(BaseModel):
    """A straight piece of centerline, ``length`` metres long."""

    model_config = _STRICT
    type: Literal["straight"]
    length: float = Field(strict=True, gt=0, le=1e4)


class Arc(BaseModel):
    """A circular arc of centerline: ``radius`` m, ``angle_deg`` degrees, turning ``direction``."""

    model_config = _STRICT
    type: Literal["arc"]
    radius: float = Field(strict=True, gt=0, le=1e4)
    angle_deg: float = Field(strict=True, gt=0, lt=360)
    direction: Literal["left", "right"]


Piece = Annotated[Union[Straight, Arc], Field(discriminator="type")]


class StartPose(BaseModel):
    """Where the centerline (and the robot) starts: position in m, heading in degrees (0 = +x, ccw)."""

    model_config = _STRICT
    x: float = Field(strict=True, default=0.0, ge=-1e4, le=1e4)
    y: float = Field(strict=True, default=0.0, ge=-1e4, le=1e4)
    heading_deg: float = Field(strict=True, default=0.0, ge=-360, le=360)


class TrackConfig(BaseModel):
    """A track file: a centerline of pieces, a corridor width, a start pose."""

    model_config = _STRICT
    name: str = Field(min_length=1, max_length=100)
    description: str = ""
    width: float = Field(strict=True, gt=0, le=100)
    start: StartPose = StartPose()
    pieces: list[Piece] = Field(min_length=1, max_length=1000)

    @property
    def length(self) -> float:
        """Centerline length in metres."""
        return float(sum(_piece_length(p) for p in self.pieces))


def _piece_length(p: Straight | Arc) -> float:
    return p.length if isinstance(p, Straight) else p.radius * math.radians(p.angle_deg)


# ---------------------------------------------------------------- robot
class RobotConfig(BaseModel):
    """The robot, its sensors and the episode rules (DESIGN §1 defaults)."""

    model_config = _STRICT
    dt: float = Field(strict=True, default=1 / 30, gt=0, le=1)
    v_max: float = Field(strict=True, default=1.0, gt=0, le=100)
    omega_max: float = Field(strict=True, default=0.52, gt=0, le=100)
    accel: float = Field(strict=True, default=0.6, gt=0, le=1000, description="m/s^2 bound on the change of speed")
    speed_noise: float = Field(strict=True, default=0.05, ge=0, le=1)
    turn_noise: float = Field(strict=True, default=0.05, ge=0, le=1)
    sensor_noise: float = Field(strict=True, default=0.05, ge=0, le=1)
    sensor_angles_deg: tuple[float, float, float] = (45.0, 0.0, -45.0)
    max_range: float = Field(strict=True, default=3.0, gt=0, le=1e3)
    ratio_max: float = Field(strict=True, default=10.0, gt=0, le=1e6)
    time_limit: float = Field(strict=True, default=120.0, gt=0, le=1e5)
    start_lateral_std: float = Field(strict=True, default=0.0, ge=0, le=10, description="m, std of the start pose's sideways offset")
    start_heading_std_deg: float = Field(strict=True, default=0.0, ge=0, le=90, description="std of the start heading, degrees")

    @field_validator("sensor_angles_deg")
    @classmethod
    def _angles(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if any(not math.isfinite(a) or abs(a) > 180 for a in v):
            raise ValueError("each angle must be a finite number of degrees in [-180, 180]")
        return v

    @property
    def max_steps(self) -> int:
        return int(round(self.time_limit / self.dt))


# ---------------------------------------------------------------- policy
OBS_NAMES = ("lr", "cr", "rr", "ratio", "flag")
ACT_NAMES = ("v_target", "omega")


class PolicyConfig(BaseModel):
    """Kernel regression settings kept in the store: bandwidth ``h`` on observations scaled to [0, 1].

    The default h = 0.15 is tuned (README, "Practice on the default experiment"):
    it blurs a single novice demonstration's braking and turning at the hairpin
    with its neighbouring data, so that the T-only policy fails there in most
    seeds and the advisor's corrections have something to fix; at h = 0.05 every
    T-only run completed and practice could not raise the distance.
    """

    model_config = _STRICT
    bandwidth: float = Field(strict=True, default=0.15, gt=0, le=100)
    obs_low: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    obs_high: tuple[float, float, float, float, float] = (3.0, 3.0, 3.0, 10.0, 1.0)

    @classmethod
    def for_robot(cls, robot: RobotConfig, bandwidth: float | None = None) -> "PolicyConfig":
        r = robot.max_range
        kw: dict[str, Any] = {"obs_high": (r, r, r, robot.ratio_max, 1.0)}
        if bandwidth is not None:
            kw["bandwidth"] = bandwidth
        return cls(**kw)


# ---------------------------------------------------------------- teachers
class TeacherProfile(BaseModel):
    """A scripted teleoperating teacher: how it sees, decides and presses keys.

    The teacher steers towards the centerline from the (possibly delayed and
    noisy) true state and holds speed set-points; it can only press keys, each
    press moving a set-point by ``speed_step`` or ``turn_step``, at most
    ``press_rate`` presses per second per axis.
    """

    model_config = _STRICT
    name: str = Field(min_length=1, max_length=100)
    description: str = ""
    press_rate: float = Field(strict=True, gt=0, le=1000, description="presses per second, per axis")
    speed_step: float = Field(strict=True, gt=0, le=10, description="m/s per speed key press")
    turn_step: float = Field(strict=True, gt=0, le=10, description="rad/s per turn key press")
    speed_factor: float = Field(strict=True, gt=0, le=1, description="fraction of v_max it drives at on a straight")
    corner_factor: float = Field(strict=True, default=0.9, gt=0, le=1, description="fraction of the turn-rate limit it uses in curves")
    reaction_delay: float = Field(strict=True, default=0.0, ge=0, le=10, description="seconds between seeing and acting")
    noise: float = Field(strict=True, default=0.0, ge=0, le=10, description="perception noise (std of lateral error, m; heading error, rad)")
    lateral_gain: float = Field(strict=True, default=2.0, ge=0, le=100)
    heading_gain: float = Field(strict=True, default=2.0, ge=0, le=100)
    lookahead: float = Field(strict=True, default=0.6, ge=0, le=100, description="seconds (times speed) ahead it looks for the curvature it steers into")
    brake_distance: float = Field(strict=True, default=0.8, ge=0, le=100, description="metres before a turn by which it has slowed to the turn's speed")


# ---------------------------------------------------------------- loading
def _format_loc(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in ("straight", "arc"):  # discriminator tags
            continue
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


def validation_message(source: str, exc: ValidationError) -> str:
    """One line: ``source: field: what was wrong``, for the first error."""
    err = exc.errors()[0]
    field = _format_loc(tuple(err.get("loc", ())))
    msg = err.get("msg", "invalid value")
    got = err.get("input")
    got_s = ""
    if err.get("type") not in ("missing",) and not isinstance(got, (dict, list)):
        got_s = f" (got {got!r})"
    more = len(exc.errors()) - 1
    tail = f"; and {more} more problem(s)" if more > 0 else ""
    return f"{source}: field '{field}': {msg}{got_s}{tail}. Fix the file and run again."


def read_text(path: Path, expected: str = "a text file") -> str:
    """The UTF-8 text of ``path``; a directory, a missing, unreadable or binary file is an InputError."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a directory, expected {expected}.")
    try:
        return path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise InputError(f"{path}: no such file. Check the path.") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: is not UTF-8 text, expected {expected}.") from None
    except OSError as e:
        raise InputError(f"{path}: cannot be read ({e.strerror}).") from None


def read_toml(path: Path) -> dict[str, Any]:
    """Parse a TOML file, turning every failure into an InputError naming it."""
    text = read_text(path, "a TOML file")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"{path}: not valid TOML: {e}. Fix the file and run again.") from None


def _data_dirs(kind: str) -> list[Path]:
    here = Path(__file__).resolve().parent
    return [here / "_data" / kind, here.parent / kind]


def shipped_names(kind: str, suffix: str = ".toml") -> list[str]:
    """Names of the shipped files of ``kind`` (``tracks`` or ``teachers``)."""
    for d in _data_dirs(kind):
        if d.is_dir():
            return sorted(p.name[: -len(suffix)] for p in d.glob(f"*{suffix}"))
    return []


def resolve(kind: str, name_or_path: str, suffix: str = ".toml", what: str | None = None) -> Path:
    """A shipped file by name, or a user's file by path.

    A value with a path separator or a suffix, or naming an existing file, is
    a path; otherwise it is looked up among the shipped files of ``kind``.
    """
    p = Path(name_or_path)
    if p.is_file() or "/" in name_or_path or "\\" in name_or_path or p.suffix:
        if not p.exists():
            raise InputError(f"{name_or_path}: no such file. Check the path.")
        return p
    for d in _data_dirs(kind):
        cand = d / f"{name_or_path}{suffix}"
        if cand.is_file():
            return cand
    names = ", ".join(shipped_names(kind, suffix)) or "none"
    raise InputError(
        f"unknown {what or kind.rstrip('s')} '{name_or_path}': expected one of the shipped {kind} ({names}) "
        f"or a path to a {suffix} file."
    )


def _load_model(model: type[BaseModel], path: Path, data: dict[str, Any]) -> Any:
    try:
        return model.model_validate(data)
    except ValidationError as e:
        raise InputError(validation_message(str(path), e)) from None


def load_track(name_or_path: str) -> TrackConfig:
    """Load and validate a track by shipped name or path (geometry is checked by ``track.Track``)."""
    path = resolve("tracks", name_or_path)
    data = read_toml(path)
    data.setdefault("name", path.stem)
    cfg = _load_model(TrackConfig, path, data)
    from dwl_cli.track import Track  # geometry check; track imports config, not the reverse at import time

    Track(cfg, source=str(path))
    return cfg


def load_profile(name_or_path: str) -> TeacherProfile:
    """Load and validate a teacher profile by shipped name or path."""
    path = resolve("teachers", name_or_path, what="teacher profile")
    data = read_toml(path)
    data.setdefault("name", path.stem)
    return _load_model(TeacherProfile, path, data)


def load_robot(path_str: str | None) -> RobotConfig:
    """The robot settings from a TOML file, or the defaults when ``None``."""
    if path_str is None:
        return RobotConfig()
    path = Path(path_str)
    return _load_model(RobotConfig, path, read_toml(path))


def to_json(model: BaseModel) -> str:
    """Canonical JSON of a model (sorted keys), as kept in the store."""
    return json.dumps(model.model_dump(mode="json"), sort_keys=True)
