"""The ``paper`` weight rule (the default): r' = r, the paper's Eq. 3-5 and 7 as written."""

from __future__ import annotations

from typing import Sequence

from dwl_cli.core.rules.base import CreditedRewardRule


class Paper(CreditedRewardRule):
    name = "paper"
    summary = "the paper's Eq. 3-7: each source credited its share of the reward"

    def credited(self, reward: float, previous: Sequence[float]) -> float:
        return float(reward)


RULE = Paper()
