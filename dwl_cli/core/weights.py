"""The DWL weight update (paper Eq. 3-5 and 7), as pure functions on arrays.

After an execution of k steps with reward r, for each source i:

* k_i = number of steps that chose i;           r_i = r' * k_i / k       (Eq. 5)
* P_i = mean over the steps of p_i(z_t)                                  (Eq. 7)
* for each source with k_i > 0:  log w_i += eta * r_i / P_i              (Eq. 3, 4)

where r' is the reward the rule credits:

* ``paper``      r' = r (the paper, the default);
* ``baseline``   r' = r - mean of the previous rewards (0 before any);
* ``normalized`` r' = (r - mean) / std of the previous rewards (0 before two;
  the std is floored at ``STD_FLOOR``).

Weights live in log space; a source without data has log w = -inf.  Adding the
same constant to every log-weight changes no probability.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Sequence

import numpy as np

Rule = Literal["paper", "baseline", "normalized"]
RULES: tuple[str, ...] = ("paper", "baseline", "normalized")
STD_FLOOR = 1e-6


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


def credited_reward(reward: float, previous: Sequence[float], rule: Rule) -> float:
    """The reward r' the rule credits, given the rewards of earlier executions."""
    if rule == "paper":
        return float(reward)
    prev = np.asarray(previous, dtype=float)
    if rule == "baseline":
        return float(reward - prev.mean()) if prev.size else 0.0
    if rule == "normalized":
        if prev.size < 2:
            return 0.0
        return float((reward - prev.mean()) / max(prev.std(), STD_FLOOR))
    raise ValueError(f"unknown update rule {rule!r}; expected one of {', '.join(RULES)}")


def update_log_weights(
    log_weights: np.ndarray,
    chosen: np.ndarray,
    p: np.ndarray,
    reward: float,
    *,
    previous_rewards: Sequence[float] = (),
    rule: Rule = "paper",
    eta: float = 1.0,
) -> np.ndarray:
    """The log-weights (m,) after one execution (chosen (k,), p (k, m)); see the module docstring."""
    lw = np.array(log_weights, dtype=float)
    stats = execution_stats(chosen, p)
    if stats.k == 0:
        return lw
    r = credited_reward(reward, previous_rewards, rule)
    used = stats.k_i > 0
    r_i = r * stats.k_i[used] / stats.k
    lw[used] += eta * r_i / stats.P[used]
    return lw


def entry_log_weight(log_weights: np.ndarray, has_data: np.ndarray, how: Literal["mean", "one"] = "mean") -> float:
    """The log-weight a source entering the data starts at.

    ``mean``: the mean weight of the sources that have data (log of the
    arithmetic mean of their weights); ``one``: w = 1 as at the start
    (log w = 0).  With no other source it is 0 either way.
    """
    lw = np.asarray(log_weights, dtype=float)[np.asarray(has_data, dtype=bool)]
    lw = lw[np.isfinite(lw)]
    if how == "one" or lw.size == 0:
        return 0.0
    top = lw.max()
    return float(top + np.log(np.mean(np.exp(lw - top))))


def normalized_weights(log_weights: np.ndarray) -> np.ndarray:
    """Weights scaled to sum to 1 (m,) float64; a source at -inf gets 0."""
    lw = np.asarray(log_weights, dtype=float)
    if not np.isfinite(lw).any():
        return np.zeros_like(lw)
    e = np.exp(lw - lw[np.isfinite(lw)].max())
    return e / e.sum()
