"""What a weight rule is: its input (:class:`RuleInput`), its interface (:class:`Rule`) and the
shared maths of the paper's update (Eq. 3-5 and 7), which the credited-reward rules reuse.

Weights live in log space; a source without data has log w = -inf.  Adding the same constant
to every log-weight changes no probability.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Protocol, Sequence

import numpy as np


@dataclass(frozen=True)
class RuleInput:
    """What a rule may use to update the weights after one execution of k steps over m sources.

    chosen:           (k,) int   the source chosen at each step, in [0, m)
    p:                (k, m)     float64 p(z_t) at each step (Eq. 6)
    reward:           float      the execution's reward r
    previous_rewards: (j,)       float64 the rewards of the earlier executions, oldest first
    eta:              float      the step size (> 0)
    progress:         (k,)       float64 progress after each step, m (None when the caller has none)

    Fields are only ever added (with defaults), so a rule written against these keeps working.
    """

    chosen: np.ndarray
    p: np.ndarray
    reward: float
    previous_rewards: Sequence[float] = ()
    eta: float = 1.0
    progress: Optional[np.ndarray] = None


class Rule(Protocol):
    """A weight rule: ``name`` (the value users give, e.g. ``--update paper``), a one-line
    ``summary``, and ``update(log_weights (m,), run) -> new log-weights (m,)`` (a new array)."""

    name: str
    summary: str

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
