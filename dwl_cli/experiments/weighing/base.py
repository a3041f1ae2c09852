"""What a weighting method is (issue 19): its input, its output, what it needs, and the maths several share.

A method maps a store's sources to one weight per source, the weight DWL's source selection uses
(Eq. 6: p_i(z) = w_i support_i(z) / sum_k w_k support_k(z)), without practising.  It is a pure function
``fn(WeighInput) -> Weighing``; what it needs beyond the points (the sources' kinds, a trusted source,
evaluation runs) is declared in its :class:`Needs`, and the caller measures it first
(:mod:`dwl_cli.experiments.weighing.values`), so that every method meets the same numbers.

**From a per-point weight to a source weight.**  The methods of the literature weight training samples
in a behaviour-cloning loss.  In Nadaraya-Watson regression over pooled data with per-point weights
w_c, a source i of n_i points contributes at z in proportion to w_i n_i f_i(z) (f_i its density of
points), that is to its *share* of the total sample weight.  DWL's Eq. 6 uses the source's support (the
kernel of its nearest point), which does not grow with n_i, so the source weight that gives a source
the same share is that share: W_i = sum_{j in i} w_j / sum_j w_j (:func:`shares`).  Plain
behaviour cloning (every w_j = 1) is then ``proportional``.

**The value of a set of sources** (``leave-one-out``, ``shapley``, ``best-single``):
u(S) = success rate + mean reward of the DWL policy of the sources S at equal weights, per step (the
paper's policy), over R evaluation runs; u({}) = 0 (no data, no motion: reward 0).  Completion first,
then reward, as the benchmark's ground truth ranks sources (reward is in [0, 1]).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import combinations
from typing import Callable, Mapping, Sequence

import numpy as np

from dwl_cli.core.models import PolicyConfig

Subset = frozenset
"""A set of source names (a coalition)."""


@dataclass(frozen=True)
class SourceData:
    """One source's points and what is known of them.

    obs (n, 5), act (n, 2) float64; kind: teacher, confirmation or advice (:data:`~dwl_cli.core.types.SOURCE_KINDS`);
    runs (n,) int64 the run each point came from, steps (n,) int64 its step there (None: one run / file order).
    """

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
    """What a method may read: the m sources (``names`` in order, each with data), the policy config
    (scaling S and bandwidth h), the action scale (v_max, omega_max) residuals are measured in, and what its
    :class:`Needs` asked for:

    values:  u(S) of each subset it listed (evaluation runs on the weighing namespace);
    singles: each source alone on the test runs ({name: {success_rate, reward}}; an oracle's input);
    trusted: the name of the trusted source.
    """

    names: tuple[str, ...]
    sources: Mapping[str, SourceData]
    config: PolicyConfig
    act_scale: tuple[float, float] = (1.0, 0.52)
    values: Mapping[frozenset, float] | None = None
    singles: Mapping[str, Mapping[str, float]] | None = None
    trusted: str | None = None


@dataclass(frozen=True)
class Weighing:
    """A method's result: ``weights`` (m,) float64, >= 0, summing to 1, in the order of the names, and
    ``detail`` (JSON-serialisable: the intermediate numbers a reader checks the weights by)."""

    weights: np.ndarray
    detail: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Needs:
    """What a method needs beyond the points: ``labels`` (the sources' kinds: T/C/A), ``trusted`` (one source
    known to be good), ``singles`` (each source alone on the test runs: an oracle), ``subsets`` (names ->
    the subsets whose value u(S) it measures with evaluation runs of its own)."""

    labels: bool = False
    trusted: bool = False
    singles: bool = False
    subsets: Callable[[Sequence[str]], list[frozenset]] | None = None

    def text(self) -> str:
        """What it needs, in words (the record, `dwl weigh`'s output and the report)."""
        parts = [w for w, on in (("the sources' kinds (T/C/A labels)", self.labels), ("a trusted source", self.trusted),
                                 ("each source alone on the test runs (an oracle)", self.singles),
                                 ("evaluation runs of subsets of the sources", self.subsets is not None)) if on]
        return "; ".join(parts) or "the points alone"


@dataclass(frozen=True)
class Method:
    """A weighting method: ``name`` (``dwl weigh --method``), its ``family`` (the module it lives in), a
    one-line ``summary``, the pure function ``fn``, its :class:`Needs`, whether it is an ``oracle`` (it reads
    the test runs it is scored on) and the most sources it takes without ``--force`` (None: any)."""

    name: str
    family: str
    summary: str
    fn: Callable[[WeighInput], Weighing]
    needs: Needs = Needs()
    oracle: bool = False
    max_sources: int | None = None

    def subsets(self, names: Sequence[str]) -> list[frozenset]:
        """The subsets of ``names`` whose value this method measures (none if it needs no runs)."""
        return self.needs.subsets(names) if self.needs.subsets is not None else []

    def evaluation_runs(self, m: int, runs: int) -> int:
        """Evaluation runs it costs for m sources at ``runs`` runs per condition (an oracle's are the test runs)."""
        n = len(self.subsets([str(i) for i in range(m)])) + (m if self.needs.singles else 0)
        return n * runs


# ---------------------------------------------------------------- shared maths
def utility(success_rate: float, reward: float) -> float:
    """u = success rate + mean reward (completion first, then reward: reward is in [0, 1])."""
    return float(success_rate) + float(reward)


def shares(per_source_totals: Sequence[float]) -> np.ndarray:
    """Each source's share of the total sample weight, (m,) summing to 1 (equal shares if the total is 0)."""
    t = np.maximum(np.asarray(per_source_totals, dtype=float), 0.0)
    s = t.sum()
    return t / s if s > 0 else np.full(len(t), 1.0 / len(t))


def values_to_weights(phi: Sequence[float]) -> np.ndarray:
    """Weights from marginal values phi (m,): the positive parts, normalised (a source whose presence does
    not help gets 0); if no value is positive, the sources of the largest value share the weight equally
    (every source hurts: keep the one that hurts least)."""
    p = np.asarray(phi, dtype=float)
    pos = np.maximum(p, 0.0)
    if pos.sum() > 0:
        return pos / pos.sum()
    best = p == p.max()
    return best / best.sum()


def all_subsets(names: Sequence[str]) -> list[frozenset]:
    """Every non-empty subset of ``names`` (2^m - 1), smallest first."""
    return [frozenset(c) for k in range(1, len(names) + 1) for c in combinations(names, k)]


def without_each(names: Sequence[str]) -> list[frozenset]:
    """All of ``names`` and, for m >= 2, all but each one (m + 1 subsets)."""
    full = frozenset(names)
    return [full] + ([full - {n} for n in names] if len(names) > 1 else [])


def value(values: Mapping[frozenset, float], subset: frozenset) -> float:
    """u(S) from the measured ``values``; u({}) = 0."""
    return 0.0 if not subset else float(values[frozenset(subset)])
