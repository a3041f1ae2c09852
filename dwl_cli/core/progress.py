"""Progress of long work as a callback ``progress(done, total)``: ``done`` may be fractional and never
decreases; None means nobody is watching."""

from __future__ import annotations

from typing import Callable, Sequence

Progress = Callable[[float, float], None]
"""``progress(done, total)``: ``done`` of ``total`` units of work finished (the unit is the caller's)."""


def stages(progress: Progress | None, sizes: Sequence[float]) -> list[Progress | None]:
    """One callback per consecutive stage, stage k of size ``sizes[k]`` (all None when ``progress`` is)."""
    total = float(sum(sizes))
    return [scaled(progress, float(sum(sizes[:k])), float(size), total) for k, size in enumerate(sizes)]


def scaled(progress: Progress | None, start: float, size: float, total: float) -> Progress | None:
    """``progress`` of a part of a whole of ``total``: the part, from ``start`` on, of size ``size``."""
    if progress is None:
        return None

    def report(done: float, of: float) -> None:
        progress(start + size * (min(done / of, 1.0) if of > 0 else 1.0), total)

    return report
