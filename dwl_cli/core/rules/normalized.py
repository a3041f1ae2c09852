"""The ``normalized`` weight rule: r' = (r - mean) / std of the previous rewards (0 before two;
the std is floored at :data:`STD_FLOOR`)."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from dwl_cli.core.rules.base import CreditedRewardRule

STD_FLOOR = 1e-6


class Normalized(CreditedRewardRule):
    name = "normalized"
    summary = "the reward standardised by the earlier rewards' mean and std"

    def credited(self, reward: float, previous: Sequence[float]) -> float:
        prev = np.asarray(previous, dtype=float)
        if prev.size < 2:
            return 0.0
        return float((reward - prev.mean()) / max(prev.std(), STD_FLOOR))


RULE = Normalized()
