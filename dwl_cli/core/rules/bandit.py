"""Run-level bandit rules (issue 14): one source drives each whole execution, and the execution's
outcome is credited to that source alone.

Why: the paper's rule spreads one scalar per execution over the sources in proportion to their use,
and E[k_i | trajectory] = k P_i, so the credited factor (k_i / k) / P_i has expectation 1 for every
source whatever it did (DESIGN §3; ``tests/test_weights.py``).  When one source drives a run
(``--select run``), the run's outcome measures that source: a multi-armed bandit with the sources
as arms and executions as pulls.

Both rules score an execution by its utility u = r + 1[success] (r in [0, 1], so a completed run
always beats an incomplete one: the task's own order) and draw the run's source at its start
observation z_0 from Exp3's mixture q_i = (1 - gamma) p_i(z_0) + gamma / m', with
p_i(z_0) ∝ w_i support_i(z_0) (Eq. 6) over the m' sources with data (Auer, Cesa-Bianchi, Freund,
Schapire 2002, "The nonstochastic multiarmed bandit problem", SIAM J. Comput. 32(1)).

* ``softmax-mean`` (recommended)   log w_i = eta * mean{u_t : source i drove run t}
  with a source not yet tried at the mean u of all runs so far: Boltzmann (softmax) exploration over
  empirical means (Sutton & Barto 2018, *Reinforcement Learning*, §2.3; Cesa-Bianchi, Gentile,
  Lugosi, Neu 2017, "Boltzmann exploration done right", NeurIPS), with Exp3's gamma-mixing.
* ``exp3-task``                     log w_i += eta * (u - ubar) / q_i      for the source i that drove
  (ubar = the mean u of the earlier runs; no change before any): Exp3's importance-weighted update
  on advantages, a baseline subtracted as in REINFORCE (Williams 1992).
"""

from __future__ import annotations

import numpy as np

from dwl_cli.core.rules.base import RuleInput
from dwl_cli.core.selection import SourceSelection

RUN = SourceSelection(hold=0, gamma=0.3)
"""Both rules' default selection: one source per run, gamma = 0.3 (chosen on the paper track, seeds 0-9)."""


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
        """(the sources with a finite log-weight (m',), per one of them the utilities u of the runs it drove, the u
        of every run so far), the execution itself the newest; checks the selection."""
        self.check(run)
        outcomes = [*run.history, run.outcome]
        u = np.array([o.utility for o in outcomes])
        live = np.flatnonzero(np.isfinite(log_weights))
        return live, [[x for x, o in zip(u, outcomes) if o.driver == run.names[j]] for j in live], u


class SoftmaxMean(RunRule):
    """log w_i = eta * (mean u of the runs source i drove); an untried source: the mean u of all runs.

    u = r + 1[success].  Needs run selection (``per_run``): ``run.history`` holds the earlier runs'
    outcomes and drivers, and the execution itself is the newest.  The weights depend on the runs
    only through each source's mean, so the order of the runs does not matter.
    """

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
    """log w_i += eta (u - ubar) / q_i for the source i that drove the run (Exp3 on advantages).

    u = r + 1[success]; ubar the mean u of ``run.history`` (no change before any); q the draw's
    probabilities at the run's start (``run.q[0]``; when not recorded, :func:`decision_probabilities`
    with the run's gamma).
    """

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
