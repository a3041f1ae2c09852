"""The track piece types by ``type`` tag: the registry :data:`PIECES` and the union :data:`Piece`.  A new
type is a module here with a STRICT pydantic model (``type: Literal["tag"]``, ``primitives()``) as ``PIECE``."""

from __future__ import annotations

from typing import Annotated, Union, get_args

from pydantic import BaseModel, Field

from dwl_cli.core.pieces import arc, straight
from dwl_cli.core.pieces.arc import Arc
from dwl_cli.core.pieces.base import (
    STRICT,
    ArcPrimitive,
    LinePrimitive,
    PieceType,
    Primitive,
)
from dwl_cli.core.pieces.straight import Straight


def _tag(model: type[BaseModel]) -> str:
    return get_args(model.model_fields["type"].annotation)[0]


PIECES: dict[str, type[BaseModel]] = {_tag(m.PIECE): m.PIECE for m in (straight, arc)}

Piece = Annotated[Union[tuple(PIECES.values())], Field(discriminator="type")]  # type: ignore[valid-type]
"""A piece of any registered type, told apart by its ``type``."""

__all__ = ["PIECES", "STRICT", "Arc", "ArcPrimitive", "LinePrimitive", "Piece", "PieceType", "Primitive", "Straight"]
