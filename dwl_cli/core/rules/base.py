"""What a weight rule is: its input (:class:`RuleInput`), its interface (:class:`Rule`) and the
shared maths of the paper's update (Eq. 3-5 and 7), which the credited-reward rules reuse.

Weights live in log space; a source without data has log w = -inf.  Adding the same constant
to every log-weight changes no probability.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Protocol, Sequence

import numpy as np

from dwl_cli.core.selection import STEP, SourceSelection


@dataclass(frozen=True)
class RuleInput:
    """What a rule may use to update the weights after one execution of k steps over m sources.

    chosen:           (k,) int   the source chosen at each step, in [0, m)
    p:                (k, m)     float64 p(z_t) at each step (Eq. 6)
    reward:           float      the execution's reward r
    previous_rewards: (j,)       float64 the rewards of the earlier executions, oldest first
    eta:              float      the step size (> 0)
    progress:         (k,)       float64 progress after each step, m (None when the caller has none)
    success:          bool       the execution completed the track
    names:            (m,)       str the sources' names, in the order of the weights
    history:          (j,)       :class:`RunOutcome` of the earlier executions, oldest first
    selection:        the :class:`~dwl_cli.core.selection.SourceSelection` the execution ran with
    q:                (k, m)     float64 the probabilities of the draw that chose each step's source
                                 (None: not recorded; a rule then derives them from p and the selection)
    credit:           per source that drove a step, (name, sum of its steps' credits, steps)
                                 (:func:`dwl_cli.core.rules.local.step_credits`)

    Fields are only ever added (with defaults), so a rule written against these keeps working.
    """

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
        """The name of the source that drove the whole execution (run selection), else None."""
        if not self.selection.per_run or not len(self.chosen) or not self.names:
            return None
        return self.names[int(self.chosen[0])]

    @property
    def outcome(self) -> RunOutcome:
        """This execution as the next one's history sees it."""
        return RunOutcome(float(self.reward), bool(self.success), self.driver, tuple(self.credit))


UTILITY_REWARD = 1.0
"""The reward's share of a run's utility u (1: u = r + 1[success]; 0: success alone, a utility that is not the
ranking metric, for the study of docs/measured.md)."""


@dataclass(frozen=True)
class RunOutcome:
    """What a rule remembers of an earlier execution: its reward r, whether it completed the track,
    the source that drove all of it (``driver``; None unless one source drove the whole run) and its
    steps' credits per source (``credit``: (name, sum, steps), :mod:`dwl_cli.core.rules.local`)."""

    reward: float
    success: bool = False
    driver: str | None = None
    credit: tuple[tuple[str, float, int], ...] = ()

    @property
    def utility(self) -> float:
        """u = UTILITY_REWARD r + 1[success]: completion first, then reward (r is in [0, 1])."""
        return UTILITY_REWARD * float(self.reward) + (1.0 if self.success else 0.0)


class Rule(Protocol):
    """A weight rule: ``name`` (the value users give, e.g. ``--update paper``), a one-line
    ``summary``, its default step size ``eta`` and source ``selection`` (the ``--eta`` and
    ``--select`` / ``--gamma`` it runs with unless told), ``per_run`` (True: it credits the source
    that drove a whole run, so it needs run selection, and reads p only at the run's first step), and
    ``update(log_weights (m,), run) -> new log-weights (m,)`` (a new array)."""

    name: str
    summary: str
    eta: float
    selection: SourceSelection
    per_run: bool

    def update(self, log_weights: np.ndarray, run: RuleInput) -> np.ndarray:
        ...


@dataclass(frozen=True)
class ExecutionStats:
    """k_i (m,) int64, k, P_i (m,) float64 of one execution."""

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
    """The paper's update with a reward r' that a subclass credits (:meth:`credited`).

    * k_i = number of steps that chose i;           r_i = r' * k_i / k       (Eq. 5)
    * P_i = mean over the steps of p_i(z_t)                                  (Eq. 7)
    * for each source with k_i > 0:  log w_i += eta * r_i / P_i              (Eq. 3, 4)

    An execution of no steps changes nothing.
    """

    name: str = ""
    summary: str = ""
    eta: float = 1.0
    selection: SourceSelection = STEP
    per_run: bool = False

    def credited(self, reward: float, previous: Sequence[float]) -> float:
        """The reward r' credited, given the rewards of the earlier executions."""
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
