"""The ``explore-commit`` rule (Garivier et al. 2016): the least tried source drives until each has
driven ``TRIES`` runs, then the best mean u = r + 1[success] gets log w = 0, the others ``-GAP``."""

from __future__ import annotations

import numpy as np

from dwl_cli.core.rules.bandit import RunRule
from dwl_cli.core.rules.base import RuleInput
from dwl_cli.core.selection import SourceSelection

TRIES = 2
"""Runs each source drives before the rule commits."""
GAP = 1e6
"""How far below the chosen source's log-weight the others are put."""


class ExploreCommit(RunRule):
    """One source per run (run selection, gamma 0): the least tried until each has ``TRIES`` runs, then the best."""

    name = "explore-commit"
    summary = f"one source per run; each tried {TRIES} runs, then the best mean r + 1[success] (eta unused)"
    eta = 1.0
    selection = SourceSelection(hold=0, gamma=0.0)

    def update(self, log_weights: np.ndarray, run: RuleInput) -> np.ndarray:
        lw = np.array(log_weights, dtype=float)
        if not len(run.chosen):
            return lw
        live, tried, _ = self.driven(lw, run)
        fewest = min(len(t) for t in tried)
        if fewest < TRIES:
            pick = next(j for j, t in zip(live, tried) if len(t) == fewest)
        else:
            means = [float(np.mean(t)) for t in tried]
            pick = live[int(np.argmax(means))]
        lw[live] = -GAP
        lw[pick] = 0.0
        return lw


RULE = ExploreCommit()
