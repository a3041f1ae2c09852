"""The track piece types, by their ``type`` tag: the registry :data:`PIECES` and the union :data:`Piece`.

A track file's ``[[pieces]]`` are validated against :data:`Piece`, the discriminated union of
the registered models, and :class:`~dwl_cli.core.track.Track` is built from their
``primitives()`` (:mod:`dwl_cli.core.pieces.base`: lines and circular arcs only, so rays are cast
exactly).  To add a piece type, write a module here with a pydantic model (``model_config =
STRICT``, a ``type: Literal["tag"]`` field, its own fields, ``primitives()``) assigned to
``PIECE``, and add the module to the import and the tuple below.
"""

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
