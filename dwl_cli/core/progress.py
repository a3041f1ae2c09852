"""Progress of long work as a plain callback: ``progress(done, total)``, called as the work goes on.

``done`` may be fractional (runs part-way through a lockstep simulation: :func:`dwl_cli.core.sim.simulate`)
and never decreases; ``total`` is fixed for one piece of work.  The core calls it and knows nothing of how
it is shown (the command line draws a bar on a terminal: :mod:`dwl_cli.cli.progress`).  Every function that
takes one accepts None for "nobody is watching", at no cost.
"""

from __future__ import annotations

from typing import Callable, Sequence

Progress = Callable[[float, float], None]
"""``progress(done, total)``: ``done`` of ``total`` units of work finished (the unit is the caller's)."""


def stages(progress: Progress | None, sizes: Sequence[float]) -> list[Progress | None]:
    """One callback per consecutive stage of a piece of work, stage ``k`` of size ``sizes[k]``: stage k's
    ``(d, t)`` is reported as ``progress(sizes[0] + ... + sizes[k-1] + sizes[k] * d / t, sum(sizes))``.
    All None when ``progress`` is."""
    total = float(sum(sizes))
    return [scaled(progress, float(sum(sizes[:k])), float(size), total) for k, size in enumerate(sizes)]


def scaled(progress: Progress | None, start: float, size: float, total: float) -> Progress | None:
    """``progress`` of a part of a whole of ``total``: the part, from ``start`` on, of size ``size``."""
    if progress is None:
        return None

    def report(done: float, of: float) -> None:
        progress(start + size * (min(done / of, 1.0) if of > 0 else 1.0), total)

    return report
