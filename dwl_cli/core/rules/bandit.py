"""Run-level bandit rules: one source drives each run, drawn at z_0 from Exp3's q (Auer et al. 2002),
and the run's utility u = r + 1[success] is credited to it alone: ``softmax-mean`` log w_i = eta
mean{u : i drove}; ``exp3-task`` log w_i += eta (u - ubar) / q_i."""

from __future__ import annotations

import numpy as np

from dwl_cli.core.rules.base import RuleInput
from dwl_cli.core.selection import SourceSelection

RUN = SourceSelection(hold=0, gamma=0.3)
"""Both rules' default selection: one source per run, gamma = 0.3."""


def decision_probabilities(p0: np.ndarray, log_weights: np.ndarray, gamma: float) -> np.ndarray:
    """q (m,) of the draw at z_0: (1 - gamma) p(z_0) + gamma / m' over the m' sources with a finite log-weight."""
    avail = np.isfinite(np.asarray(log_weights, dtype=float))
    return (1 - gamma) * np.asarray(p0, dtype=float) + gamma * avail / max(int(avail.sum()), 1)


class RunRule:
    """What both rules share: one source per run by default (:data:`RUN`), and a refusal of any other selection."""

    selection = RUN
    per_run = True
    name = ""

    def check(self, run: RuleInput) -> None:
        if not run.selection.per_run:
            raise ValueError(f"the {self.name} rule credits the source that drove a whole run; it needs run "
                             f"selection, got {run.selection.label}")

    def driven(self, log_weights: np.ndarray, run: RuleInput) -> tuple[np.ndarray, list[list[float]], np.ndarray]:
        self.check(run)
        outcomes = [*run.history, run.outcome]
        u = np.array([o.utility for o in outcomes])
        live = np.flatnonzero(np.isfinite(log_weights))
        return live, [[x for x, o in zip(u, outcomes) if o.driver == run.names[j]] for j in live], u


class SoftmaxMean(RunRule):
    """log w_i = eta * (mean u of the runs source i drove); an untried source: the mean u of all runs."""

    name = "softmax-mean"
    summary = "one source per run; log w_i = eta x the mean of r + 1[success] over the runs i drove"
    eta = 30.0

    def update(self, log_weights: np.ndarray, run: RuleInput) -> np.ndarray:
        lw = np.array(log_weights, dtype=float)
        if not len(run.chosen):
            return lw
        live, mine, u = self.driven(lw, run)
        for j, x in zip(live, mine):
            lw[j] = run.eta * (np.mean(x) if x else u.mean())
        return lw


class Exp3Task(RunRule):
    """log w_i += eta (u - ubar) / q_i for the driver i, ubar the earlier runs' mean u, q the draw's
    probabilities at the start (recorded, or :func:`decision_probabilities`)."""

    name = "exp3-task"
    summary = "one source per run; Exp3: log w_i += eta (u - mean u) / q_i, u = r + 1[success]"
    eta = 2.0

    def update(self, log_weights: np.ndarray, run: RuleInput) -> np.ndarray:
        lw = np.array(log_weights, dtype=float)
        if not len(run.chosen) or not len(run.history):
            return lw
        self.check(run)
        i = int(run.chosen[0])
        q = (np.asarray(run.q)[0] if run.q is not None
             else decision_probabilities(np.asarray(run.p)[0], lw, run.selection.gamma))
        ubar = float(np.mean([o.utility for o in run.history]))
        lw[i] += run.eta * (run.outcome.utility - ubar) / q[i]
        return lw


SOFTMAX_MEAN = SoftmaxMean()
EXP3_TASK = Exp3Task()
