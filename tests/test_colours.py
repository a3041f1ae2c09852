"""The sources' colours (dwl_cli/ui/colours.py): the same in the figures and on the terminal screens."""

from __future__ import annotations

from dwl_cli.ui.colours import CORE_COLOURS, EXTRA_COLOURS, ordered_sources, source_colours


def test_palette_is_fixed_for_core_names_and_ordered_for_others():
    assert ordered_sources(["X", "A", "T", "X", "Y"]) == ["T", "A", "X", "Y"]
    colours = source_colours(["Y", "T", "X"])
    assert colours["T"] == CORE_COLOURS["T"]
    assert (colours["Y"], colours["X"]) == EXTRA_COLOURS[:2]


def test_the_extra_palette_cycles():
    names = [f"s{i}" for i in range(len(EXTRA_COLOURS) + 2)]
    colours = source_colours(names)
    assert [colours[n] for n in names] == [*EXTRA_COLOURS, *EXTRA_COLOURS[:2]]
