"""The ``arc`` piece: a circular arc of centerline."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field

from dwl_cli.core.pieces.base import STRICT, Primitive, arc


class Arc(BaseModel):
    """A circular arc of centerline: ``radius`` m, ``angle_deg`` degrees, turning ``direction``."""

    model_config = STRICT
    type: Literal["arc"]
    radius: float = Field(strict=True, gt=0, le=1e4)
    angle_deg: float = Field(strict=True, gt=0, lt=360)
    direction: Literal["left", "right"]

    def primitives(self) -> tuple[Primitive, ...]:
        return (arc(self.radius, self.angle_deg, self.direction),)


PIECE = Arc
