"""The ``explore-commit`` rule: try each source ``TRIES`` whole runs, then keep the best one.

Explore-then-commit (Garivier, Lattimore & Kaufmann 2016, "On explore-then-commit strategies",
NeurIPS; Lattimore & Szepesvári 2020, *Bandit Algorithms*, ch. 6), with no oracle: while a source
with data has driven fewer than ``TRIES`` runs, the next run goes to the least tried (the first in
source order on a tie); after that, to the source of the highest mean u = r + 1[success] over the
runs it drove (the first on a tie).  The chosen source gets log w = 0, the others ``-GAP``, so that
it is selected wherever it has any support at all.  ``eta`` is not used.
"""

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
