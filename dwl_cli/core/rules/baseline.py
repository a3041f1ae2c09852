"""The ``baseline`` weight rule: r' = r - the mean of the previous rewards (0 before any)."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from dwl_cli.core.rules.base import CreditedRewardRule


class Baseline(CreditedRewardRule):
    name = "baseline"
    summary = "the reward less the mean of the earlier rewards"

    def credited(self, reward: float, previous: Sequence[float]) -> float:
        prev = np.asarray(previous, dtype=float)
        return float(reward - prev.mean()) if prev.size else 0.0


RULE = Baseline()
