"""What a weight rule is (:class:`RuleInput`, :class:`Rule`) and the paper's update (Eq. 3-5, 7).
Log-weights; a source without data has -inf."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Protocol, Sequence

import numpy as np

from dwl_cli.core.selection import STEP, SourceSelection


@dataclass(frozen=True)
class RuleInput:
    """One execution over m sources as a rule sees it: chosen (k,), p (k, m), reward, earlier rewards and
    ``history`` (oldest first), eta, progress (k,), names (m,), selection, q (k, m) or None, credit."""

    chosen: np.ndarray
    p: np.ndarray
    reward: float
    previous_rewards: Sequence[float] = ()
    eta: float = 1.0
    progress: Optional[np.ndarray] = None
    success: bool = False
    names: tuple[str, ...] = ()
    history: Sequence[RunOutcome] = ()
    selection: SourceSelection = STEP
    q: Optional[np.ndarray] = None
    credit: tuple[tuple[str, float, int], ...] = ()

    @property
    def driver(self) -> str | None:
        if not self.selection.per_run or not len(self.chosen) or not self.names:
            return None
        return self.names[int(self.chosen[0])]

    @property
    def outcome(self) -> RunOutcome:
        return RunOutcome(float(self.reward), bool(self.success), self.driver, tuple(self.credit))


UTILITY_REWARD = 1.0
"""The reward's share of a run's utility u (1: u = r + 1[success]; 0: success alone, a utility that is not the
ranking metric, for the study of docs/measured.md)."""


@dataclass(frozen=True)
class RunOutcome:
    """An earlier execution: reward r, success, the source that drove all of it (or None), credit per source."""

    reward: float
    success: bool = False
    driver: str | None = None
    credit: tuple[tuple[str, float, int], ...] = ()

    @property
    def utility(self) -> float:
        """u = UTILITY_REWARD r + 1[success]: completion first, then reward (r is in [0, 1])."""
        return UTILITY_REWARD * float(self.reward) + (1.0 if self.success else 0.0)


class Rule(Protocol):
    """A weight rule: its ``--update`` name, summary, default eta and selection, ``per_run`` (it needs
    one source per run) and ``update(log_weights (m,), run) -> new (m,)``."""

    name: str
    summary: str
    eta: float
    selection: SourceSelection
    per_run: bool

    def update(self, log_weights: np.ndarray, run: RuleInput) -> np.ndarray:
        ...


@dataclass(frozen=True)
class ExecutionStats:

    k_i: np.ndarray
    k: int
    P: np.ndarray


def execution_stats(chosen: np.ndarray, p: np.ndarray) -> ExecutionStats:
    """Counts and mean selection probabilities: chosen (k,) int in [0, m), p (k, m) float64."""
    p = np.asarray(p, dtype=float)
    m = p.shape[1]
    counts = np.bincount(np.asarray(chosen, dtype=np.int64), minlength=m)[:m]
    return ExecutionStats(counts, int(p.shape[0]), p.mean(axis=0) if p.shape[0] else np.zeros(m))


class CreditedRewardRule:
    """The paper's update, log w_i += eta (r' k_i / k) / P_i for each chosen i (Eq. 3-5, 7), with the
    reward r' a subclass credits (:meth:`credited`)."""

    name: str = ""
    summary: str = ""
    eta: float = 1.0
    selection: SourceSelection = STEP
    per_run: bool = False

    def credited(self, reward: float, previous: Sequence[float]) -> float:
        raise NotImplementedError

    def update(self, log_weights: np.ndarray, run: RuleInput) -> np.ndarray:
        lw = np.array(log_weights, dtype=float)
        stats = execution_stats(run.chosen, run.p)
        if stats.k == 0:
            return lw
        r = self.credited(run.reward, run.previous_rewards)
        used = stats.k_i > 0
        r_i = r * stats.k_i[used] / stats.k
        lw[used] += run.eta * r_i / stats.P[used]
        return lw
