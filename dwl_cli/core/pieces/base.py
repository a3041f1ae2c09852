"""What a track piece is made of: lines and circular arcs (so rays meet the borders in closed form),
each starting where the previous ends, with its heading."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, Union

from pydantic import ConfigDict

STRICT = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
"""The model config of every file a user writes: unknown keys, NaN and infinity refused; frozen."""


@dataclass(frozen=True)
class LinePrimitive:
    """A straight stretch of centerline, ``length`` m along the current heading."""

    length: float


@dataclass(frozen=True)
class ArcPrimitive:
    """A circular arc of centerline: ``radius`` m, turning ``sweep`` rad (> 0) to the left
    (``sign`` +1) or the right (-1)."""

    radius: float
    sweep: float
    sign: float

    @property
    def length(self) -> float:
        return self.radius * self.sweep


Primitive = Union[LinePrimitive, ArcPrimitive]


class PieceType(Protocol):
    """A piece model: its ``type`` tag and the primitives it is made of."""

    type: str

    def primitives(self) -> tuple[Primitive, ...]:
        ...


def arc(radius: float, angle_deg: float, direction: str) -> ArcPrimitive:
    """The arc primitive of ``angle_deg`` degrees turning ``direction`` ("left" or "right")."""
    return ArcPrimitive(radius, math.radians(angle_deg), 1.0 if direction == "left" else -1.0)
