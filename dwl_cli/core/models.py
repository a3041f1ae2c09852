"""Pydantic models of the files and settings a user writes: track, teacher profile, robot, policy.
NaN, infinity and unknown keys are refused; :mod:`dwl_cli.files.loaders` reads the files."""

from __future__ import annotations

import json
import math
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, Field, SerializerFunctionWrapHandler, field_validator, model_serializer, model_validator

from dwl_cli.core.pieces import STRICT, Arc, Piece, Straight

_STRICT = STRICT

__all__ = ["Arc", "BandwidthSelection", "ObsScaling", "Piece", "PolicyConfig", "RobotConfig", "ScalingMethod",
           "SourceCurve", "StartPose", "Straight", "TeacherProfile", "TrackConfig", "to_json"]


# ---------------------------------------------------------------- tracks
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
    width: float = Field(strict=True, ge=0.01, le=100)
    start: StartPose = StartPose()
    pieces: list[Piece] = Field(min_length=1, max_length=1000)

    @property
    def length(self) -> float:
        """Centerline length in metres."""
        return float(sum(q.length for p in self.pieces for q in p.primitives()))


# ---------------------------------------------------------------- robot
class RobotConfig(BaseModel):
    """The robot, its sensors and the episode rules (defaults: docs/design.md)."""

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
ScalingMethod = Literal["bounds", "standardize"]

_OMITTED = {"method": "bounds", "cut_dim": None}  # left out of the JSON at these values: a racetrack config's bytes


class ObsScaling(BaseModel):
    """S scales each observation dimension k to (x_k - low_k) / (high_k - low_k), any dimension d >= 1.
    ``method`` "bounds": low, high the configured bounds (the racetrack's, to [0, 1]); "standardize": low the
    mean and high the mean + std of the stored points per dimension (std 0: 1)."""

    model_config = _STRICT
    obs_low: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    obs_high: tuple[float, ...] = (3.0, 3.0, 3.0, 10.0, 1.0)
    method: ScalingMethod = "bounds"

    @model_validator(mode="after")
    def _bounds(self) -> ObsScaling:
        if not self.obs_low or len(self.obs_low) != len(self.obs_high):
            raise ValueError(f"obs_low and obs_high must have the same length >= 1, got {len(self.obs_low)} "
                             f"and {len(self.obs_high)}")
        if any(not h > lo for lo, h in zip(self.obs_low, self.obs_high)):
            raise ValueError("each obs_high must be above its obs_low")
        return self

    @model_serializer(mode="wrap")
    def _dump(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        return {k: v for k, v in handler(self).items() if k not in _OMITTED or v != _OMITTED[k]}

    @property
    def dim(self) -> int:
        """The observation dimension d."""
        return len(self.obs_low)

    @classmethod
    def for_robot(cls, robot: RobotConfig) -> ObsScaling:
        r = robot.max_range
        return cls(obs_high=(r, r, r, robot.ratio_max, 1.0))

    @classmethod
    def standardized(cls, points: Any) -> ObsScaling:
        """The "standardize" scaling of points (n, d), n >= 1, finite: low the mean, high the mean + std (std 0: 1)."""
        low, high = standard_bounds(points)
        return cls(obs_low=low, obs_high=high, method="standardize")


def standard_bounds(points: Any) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(mean, mean + std) per dimension of points (n, d), a std of 0 taken as 1; ValueError unless n >= 1, finite."""
    x = np.asarray(points, dtype=float)
    if x.ndim != 2 or x.shape[0] < 1 or x.shape[1] < 1 or not np.all(np.isfinite(x)):
        raise ValueError(f"points to standardize must be finite (n, d) with n, d >= 1, got shape {x.shape}")
    mean = x.mean(axis=0)
    std = x.std(axis=0)
    high = mean + np.where(std > 0, std, 1.0)
    high = np.where(high > mean, high, mean + 1.0)  # a std below the mean's rounding: a unit scale
    return tuple(map(float, mean)), tuple(map(float, high))


class SourceCurve(BaseModel):
    """One source's CV curve on the grid, its argmin, ``window`` ("run" or k steps) and the points predicted."""

    model_config = _STRICT
    curve: tuple[float, ...]
    argmin: float = Field(strict=True, gt=0)
    window: Literal["run"] | int
    points: int = Field(strict=True, ge=1)


class BandwidthSelection(BaseModel):
    """How the bandwidth was chosen: "cv" (h the argmin over ``grid`` of the point-weighted ``curve``)
    or "fixed" (given; no curve)."""

    model_config = _STRICT
    method: Literal["cv", "fixed"]
    grid: tuple[float, ...] = ()
    curve: tuple[float, ...] = ()
    sources: dict[str, SourceCurve] = {}
    points: int = Field(strict=True, default=0, ge=0)


BANDWIDTH_MIN = 1e-150
"""The smallest bandwidth h: the kernel's exponent -d^2 / (2 h^2) needs h^2 a normal float (it underflows to 0
below about 1.5e-154) and 1 / (2 h^2) finite."""
BANDWIDTH_MAX = 100.0
"""The largest bandwidth h (observations are scaled to [0, 1] or to unit std: any h above a few is already nearly
a constant kernel)."""


class PolicyConfig(ObsScaling):
    """Kernel regression settings kept in the store: bandwidth h on observations scaled by S (no default),
    ``selection`` how it was chosen (None: not recorded), ``cut_dim`` the scaled dimension the cut-off sorts
    each source by (None: the racetrack's border-side flag, dimension 4, or d - 1 if d <= 4)."""

    bandwidth: float = Field(strict=True, ge=BANDWIDTH_MIN, le=BANDWIDTH_MAX)
    selection: BandwidthSelection | None = None
    cut_dim: int | None = Field(strict=True, default=None, ge=0)

    @model_validator(mode="after")
    def _cut(self) -> PolicyConfig:
        if self.cut_dim is not None and self.cut_dim >= len(self.obs_low):
            raise ValueError(f"cut_dim {self.cut_dim} must be below the observation dimension {len(self.obs_low)}")
        return self

    @classmethod
    def for_robot(cls, robot: RobotConfig, bandwidth: float,  # type: ignore[override]
                  selection: BandwidthSelection | None = None) -> PolicyConfig:
        return cls(obs_high=ObsScaling.for_robot(robot).obs_high, bandwidth=bandwidth, selection=selection)

    @classmethod
    def standardized(cls, points: Any, bandwidth: float = 1.0,  # type: ignore[override]
                     selection: BandwidthSelection | None = None) -> PolicyConfig:
        """The "standardize" config of points (n, d): S from their mean and std, ``cut_dim`` the dimension of
        the widest scaled range (the cut-off's window then holds the fewest points)."""
        low, high = standard_bounds(points)
        z = (np.asarray(points, dtype=float) - np.array(low)) / (np.array(high) - np.array(low))
        cut = int(np.argmax(z.max(axis=0) - z.min(axis=0)))
        return cls(obs_low=low, obs_high=high, method="standardize", bandwidth=bandwidth, selection=selection,
                   cut_dim=cut)


# ---------------------------------------------------------------- teachers
class TeacherProfile(BaseModel):
    """A scripted teleoperating teacher: it steers toward the centerline from the (delayed, noisy) state
    with key presses of ``speed_step`` / ``turn_step``, at most ``press_rate`` per second per axis."""

    model_config = _STRICT
    name: str = Field(min_length=1, max_length=100)
    description: str = ""
    press_rate: float = Field(strict=True, ge=0.01, le=1000, description="presses per second, per axis")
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


def to_json(model: BaseModel) -> str:
    return json.dumps(model.model_dump(mode="json"), sort_keys=True)
