"""The DWL weight update as pure functions on arrays: apply a rule, the entry weight, normalise.

After an execution of k steps with reward r, for each source i (paper Eq. 3-5 and 7):

* k_i = number of steps that chose i;           r_i = r' * k_i / k       (Eq. 5)
* P_i = mean over the steps of p_i(z_t)                                  (Eq. 7)
* for each source with k_i > 0:  log w_i += eta * r_i / P_i              (Eq. 3, 4)

where r' is the reward the rule credits (the rules and their registry: :mod:`dwl_cli.core.rules`):

* ``paper``      r' = r (the paper, the default);
* ``baseline``   r' = r - mean of the previous rewards (0 before any);
* ``normalized`` r' = (r - mean) / std of the previous rewards (0 before two;
  the std is floored at ``STD_FLOOR``).

The run-level rules (``softmax-mean``, ``exp3-task``: :mod:`dwl_cli.core.rules.bandit`) credit the
source that drove a whole run instead.

Weights live in log space; a source without data has log w = -inf.  Adding the
same constant to every log-weight changes no probability.
"""

from __future__ import annotations

from typing import Literal, Sequence

import numpy as np

from dwl_cli.core.rules import RULES, Rule, RuleInput, RunOutcome, get_rule
from dwl_cli.core.rules.base import CreditedRewardRule, ExecutionStats, execution_stats
from dwl_cli.core.rules.normalized import STD_FLOOR

__all__ = ["RULES", "STD_FLOOR", "ExecutionStats", "Rule", "RuleInput", "RunOutcome", "credited_reward", "entry_log_weight",
           "execution_stats", "normalized_weights", "update_log_weights"]


def credited_reward(reward: float, previous: Sequence[float], rule: str) -> float:
    """The reward r' a credited-reward rule (paper, baseline, normalized) credits, given the earlier rewards."""
    r = get_rule(rule)
    if not isinstance(r, CreditedRewardRule):
        raise ValueError(f"update rule {rule!r} credits no single reward")
    return r.credited(reward, previous)


def update_log_weights(log_weights: np.ndarray, run: RuleInput, rule: str = "paper") -> np.ndarray:
    """The log-weights (m,) after one execution ``run`` under the rule named ``rule``."""
    return get_rule(rule).update(log_weights, run)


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


WEIGHT_FLOOR = 1e-300
"""Mean weights below this are saved as its log (a finite log-weight for a weight of 0)."""


def mean_log_weights(sources: Sequence[str], mean: Sequence[float]) -> dict[str, float]:
    """The log-weights that make the mean relearned weights ``mean[i]`` of ``sources[i]`` (not logs) a store's."""
    return {n: float(np.log(max(w, WEIGHT_FLOOR))) for n, w in zip(sources, mean)}
