"""The ``straight`` piece: ``length`` metres of straight centerline."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field

from dwl_cli.core.pieces.base import STRICT, LinePrimitive, Primitive


class Straight(BaseModel):
    """A straight piece of centerline, ``length`` metres long."""

    model_config = STRICT
    type: Literal["straight"]
    length: float = Field(strict=True, gt=0, le=1e4)

    def primitives(self) -> tuple[Primitive, ...]:
        return (LinePrimitive(self.length),)


PIECE = Straight
