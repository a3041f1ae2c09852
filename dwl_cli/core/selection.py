"""When the DWL policy draws the source that acts (``--select``: ``step``, ``segment:N``, ``run``),
each draw from q(z) = (1 - gamma) p(z) + gamma / m' over the m' sources with data and weight (Exp3)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from dwl_cli.core.values import BadValue

FORMS = "step, segment:N (N >= 1 steps) or run"


@dataclass(frozen=True)
class SourceSelection:
    """``hold`` (1 every step, N every N steps, 0 once a run) and ``gamma`` in [0, 1); BadValue otherwise."""

    hold: int = 1
    gamma: float = 0.0
    greedy: bool = False
    """Each draw takes the most probable source (argmax p) instead of sampling (a deployment, never practice)."""

    def __post_init__(self) -> None:
        if isinstance(self.hold, bool) or not isinstance(self.hold, int) or self.hold < 0:
            raise BadValue("source selection", f"expected {FORMS}, got hold {self.hold!r}.")
        if not (isinstance(self.gamma, (int, float)) and math.isfinite(self.gamma) and 0 <= self.gamma < 1):
            raise BadValue("gamma", f"expected a number in [0, 1), got {self.gamma!r}.")

    @property
    def label(self) -> str:
        """How ``--select`` spells it."""
        return "run" if self.hold == 0 else "step" if self.hold == 1 else f"segment:{self.hold}"

    @property
    def per_run(self) -> bool:
        return self.hold == 0

    def deployed(self, greedy: bool = False) -> SourceSelection:
        """The same holding without exploration (sampled from p, or ``greedy`` argmax), for evaluation."""
        return SourceSelection(self.hold, 0.0, greedy)


STEP = SourceSelection()
"""The paper's selection: a source sampled from p(z) at every step, no mixing."""


MAX_HOLD = 2**31 - 1
"""The longest segment, in steps (a step count is a 32-bit integer on every platform)."""


def parse_hold(text: str) -> int:
    """``step`` -> 1, ``segment:N`` -> N (N >= 1), ``run`` -> 0; a :class:`BadValue` about the ``source selection``."""
    t = str(text).strip().lower()
    if t == "step":
        return 1
    if t == "run":
        return 0
    head, _, n = t.partition(":")
    if head == "segment":
        try:
            hold = int(n)
        except ValueError:
            hold = 0
        if 1 <= hold <= MAX_HOLD:
            return hold
        raise BadValue("source selection", f"a segment is 1 to {MAX_HOLD} steps (one longer than a run is `run`): "
                       f"expected segment:N with 1 <= N <= {MAX_HOLD}, got '{text}'.")
    raise BadValue("source selection", f"expected {FORMS}, got '{text}'.")


def parse_selection(text: str, gamma: float = 0.0) -> SourceSelection:
    """``--select`` and ``--gamma`` as a :class:`SourceSelection`."""
    return SourceSelection(parse_hold(text), float(gamma))
