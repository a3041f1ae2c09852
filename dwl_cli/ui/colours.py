"""The colour (``#rrggbb``) of each source, the same in every figure and on every terminal screen."""

from __future__ import annotations

from collections.abc import Iterable

CORE_COLOURS = {"T": "#1f77b4", "C": "#2ca02c", "A": "#d62728"}
EXTRA_COLOURS = ("#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22")
NEUTRAL = "#7f7f7f"
"""Steps without a chosen source."""


def ordered_sources(names: Iterable[str]) -> list[str]:
    """Distinct ``names``: T, C, A first (those present), then the others in order of appearance."""
    seen = list(dict.fromkeys(names))
    return [n for n in CORE_COLOURS if n in seen] + [n for n in seen if n not in CORE_COLOURS]


def source_colours(names: Iterable[str]) -> dict[str, str]:
    """A colour per source: fixed for T, C, A; the extra palette, cycled, for the others in order."""
    extras = [n for n in ordered_sources(names) if n not in CORE_COLOURS]
    colours = dict(CORE_COLOURS)
    colours.update({n: EXTRA_COLOURS[i % len(EXTRA_COLOURS)] for i, n in enumerate(extras)})
    return colours
