"""The DWL weight update on arrays: apply a rule (:mod:`dwl_cli.core.rules`), the entry weight, normalise.
Log-weights; a source without data has -inf; a constant added to all changes no probability."""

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
    """The log-weight an entering source starts at: ``mean`` the log of the mean weight of the sources
    with data, ``one`` 0 (also with no other source)."""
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
