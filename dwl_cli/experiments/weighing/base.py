"""A weighting method's input, output and needs, and the maths several share.

A per-point loss weight becomes a source weight as the source's share of the total (:func:`shares`).  u(S) =
success rate + mean reward of the sources S's per-step policy at equal weights (u({}) = 0)."""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import combinations
from typing import Callable, Mapping, Sequence

import numpy as np

from dwl_cli.core.models import PolicyConfig
from dwl_cli.core.progress import Progress

@dataclass(frozen=True)
class SourceData:
    """One source's points: obs (n, 5), act (n, 2) float64, ``kind``, and each point's run and step (n,) int64 or None."""

    obs: np.ndarray
    act: np.ndarray
    kind: str = "teacher"
    runs: np.ndarray | None = None
    steps: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(len(self.obs))


@dataclass(frozen=True)
class WeighInput:
    """What a method may read: the sources (``names`` in order), the policy config, the action scale, and
    what its :class:`Needs` asked for (``values`` u(S) by subset, ``singles``, the ``trusted`` source); a long
    method reports to ``progress(done, total)`` (None: nobody watches)."""

    names: tuple[str, ...]
    sources: Mapping[str, SourceData]
    config: PolicyConfig
    act_scale: tuple[float, float] = (1.0, 0.52)
    values: Mapping[frozenset, float] | None = None
    singles: Mapping[str, Mapping[str, float]] | None = None
    trusted: str | None = None
    progress: Progress | None = field(default=None, compare=False)


@dataclass(frozen=True)
class Weighing:
    """A method's result: ``weights`` (m,) >= 0 summing to 1, in the names' order, and a JSON-able ``detail``."""

    weights: np.ndarray
    detail: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Needs:
    """What a method needs beyond the points: kinds, a trusted source, each source alone on the test runs, or
    the ``subsets`` (names -> subsets) whose value it measures."""

    labels: bool = False
    trusted: bool = False
    singles: bool = False
    subsets: Callable[[Sequence[str]], list[frozenset]] | None = None

    def text(self) -> str:
        parts = [w for w, on in (("the sources' kinds (T/C/A labels)", self.labels), ("a trusted source", self.trusted),
                                 ("each source alone on the test runs (an oracle)", self.singles),
                                 ("evaluation runs of subsets of the sources", self.subsets is not None)) if on]
        return "; ".join(parts) or "the points alone"


@dataclass(frozen=True)
class Method:
    """A weighting method: ``name``, ``family``, ``summary``, ``fn``, :class:`Needs`, whether it is an ``oracle``,
    and the most sources it takes unforced (None: any)."""

    name: str
    family: str
    summary: str
    fn: Callable[[WeighInput], Weighing]
    needs: Needs = Needs()
    oracle: bool = False
    max_sources: int | None = None

    def subsets(self, names: Sequence[str]) -> list[frozenset]:
        return self.needs.subsets(names) if self.needs.subsets is not None else []

    def evaluation_runs(self, m: int, runs: int) -> int:
        n = len(self.subsets([str(i) for i in range(m)])) + (m if self.needs.singles else 0)
        return n * runs


# ---------------------------------------------------------------- shared maths
def utility(success_rate: float, reward: float) -> float:
    """u = success rate + mean reward."""
    return float(success_rate) + float(reward)


def shares(per_source_totals: Sequence[float]) -> np.ndarray:
    """Each source's share of the total, (m,) summing to 1 (equal if the total is 0)."""
    t = np.maximum(np.asarray(per_source_totals, dtype=float), 0.0)
    s = t.sum()
    return t / s if s > 0 else np.full(len(t), 1.0 / len(t))


def values_to_weights(phi: Sequence[float]) -> np.ndarray:
    """Weights from marginal values phi (m,): the positive parts normalised, else the largest share equally."""
    p = np.asarray(phi, dtype=float)
    pos = np.maximum(p, 0.0)
    if pos.sum() > 0:
        return pos / pos.sum()
    best = p == p.max()
    return best / best.sum()


def all_subsets(names: Sequence[str]) -> list[frozenset]:
    """Every non-empty subset of ``names``, smallest first."""
    return [frozenset(c) for k in range(1, len(names) + 1) for c in combinations(names, k)]


def without_each(names: Sequence[str]) -> list[frozenset]:
    """All of ``names`` and, for m >= 2, all but each one."""
    full = frozenset(names)
    return [full] + ([full - {n} for n in names] if len(names) > 1 else [])


def value(values: Mapping[frozenset, float], subset: frozenset) -> float:
    """u(S) from the measured ``values``; u({}) = 0."""
    return 0.0 if not subset else float(values[frozenset(subset)])
