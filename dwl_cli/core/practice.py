"""Learner executions and the practice loop of the paper's Fig. 1 (returns data, never writes).

One practice run: execute the DWL policy (sample a source per step from p(z),
execute its prediction) -> an advisor's feedback (:mod:`dwl_cli.core.advisors`:
confirmed stretches become C data, advice-corrected stretches A data) -> adapt the
weights (also when no data is added) -> add the new data (a new source enters at
the entry weight).  The caller commits the result and rederives the policy from
the store.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Sequence

import numpy as np

from dwl_cli.core.advice import Feedback
from dwl_cli.core.advisors import Advisor, NoAdvisor, ScriptedAdvisor
from dwl_cli.core.models import PolicyConfig, RobotConfig, TeacherProfile
from dwl_cli.core.policy import KernelPolicy
from dwl_cli.core.rollout import Execution, execute
from dwl_cli.core.rules import get_rule
from dwl_cli.core.track import Track
from dwl_cli.core.types import Episode, RunKind, RunTrace
from dwl_cli.core.values import BadValue
from dwl_cli.core.weights import entry_log_weight, update_log_weights

Points = dict[str, tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class Update:
    """How the weights are adapted after a run, checked on construction: a
    :class:`~dwl_cli.core.values.BadValue` about the ``update rule``, the ``eta`` or the ``entry weight``."""

    rule: str = "paper"
    eta: float = 1.0
    entry: Literal["mean", "one"] = "mean"

    def __post_init__(self) -> None:
        get_rule(self.rule)
        if not (self.eta > 0 and np.isfinite(self.eta)):
            raise BadValue("eta", f"expected a positive finite number, got {self.eta}.")
        if self.entry not in ("mean", "one"):
            raise BadValue("entry weight", f"expected mean or one, got '{self.entry}'.")


@dataclass(frozen=True)
class PracticeResult:
    """A finished practice run, ready to commit.

    ``new_data`` maps a source name to (obs (n, 5), act (n, 2), steps (n,) int);
    ``new_sources`` lists (name, kind) of sources that enter the data with this run;
    ``log_weights`` holds every source's log-weight after the run.
    """

    trace: RunTrace
    feedback: Feedback
    new_data: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]
    new_sources: tuple[tuple[str, str], ...]
    log_weights: dict[str, float] = field(default_factory=dict)


def adapt(
    names: Sequence[str],
    log_weights: dict[str, float],
    execution: Execution,
    previous_rewards: Sequence[float],
    update: Update,
) -> np.ndarray:
    """The log-weights (m,) over ``names`` after ``execution`` (Eq. 3-5, 7)."""
    lw = np.array([log_weights[n] for n in names], dtype=float)
    return update_log_weights(
        lw, execution.chosen, execution.p, execution.episode.reward,
        previous_rewards=previous_rewards, rule=update.rule, eta=update.eta,
    )


def incorporate(
    names: Sequence[str],
    log_weights_after: np.ndarray,
    points: Points,
    feedback_data: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
    kinds: dict[str, str],
    update: Update,
) -> tuple[dict[str, float], tuple[tuple[str, str], ...]]:
    """Weights after adding the feedback data: a source that gets its first points enters at the entry weight."""
    weights = dict(zip(names, map(float, log_weights_after)))
    has = [len(points.get(n, ((),))[0]) > 0 for n in names]
    entry = entry_log_weight(log_weights_after, has, update.entry)
    entering = []
    for name, (obs, _, _) in feedback_data.items():
        if len(obs) and not len(points.get(name, ((), ()))[0]):
            weights[name] = entry
            entering.append((name, kinds[name]))
    return weights, tuple(entering)


def practice_run(
    config: PolicyConfig,
    points: Points,
    log_weights: dict[str, float],
    track: Track,
    robot: RobotConfig,
    *,
    seed: int,
    run_index: int,
    advisor: Advisor | None = None,
    judge: TeacherProfile | None = None,
    previous_rewards: Sequence[float] = (),
    update: Update = Update(),
    confirm_source: str = "C",
    advice_source: str = "A",
    kind: RunKind = "practice",
) -> PracticeResult:
    """One iteration of Fig. 1 on the current data, with ``advisor``'s feedback on the execution.

    ``judge`` is the older spelling of ``advisor=ScriptedAdvisor(judge)``; with neither, there is
    no feedback (as ``advisor=NoAdvisor()``).
    """
    if advisor is None:
        advisor = NoAdvisor() if judge is None else ScriptedAdvisor(judge)
    elif judge is not None:
        raise TypeError("practice_run: give an advisor or a judge, not both")
    names = tuple(points)
    policy = KernelPolicy(config, points)
    before = np.array([log_weights[n] for n in names], dtype=float)
    ex = execute(policy, before, track, robot, seed, [run_index])[0]
    ep = ex.episode
    after = adapt(names, log_weights, ex, previous_rewards, update)
    feedback = advisor.feedback(ep, track, robot)
    new_data = feedback_data(feedback, ep, robot, confirm_source, advice_source)
    kinds = {confirm_source: "confirmation", advice_source: "advice"}
    weights, entering = incorporate(names, after, points, new_data, kinds, update)
    trace = RunTrace(
        kind=kind, episode=ep, seed=seed, run_index=run_index, track=track.name, driver="dwl",
        chosen=ex.chosen, p=ex.p, source_names=names, log_weights_before=before, log_weights_after=after,
        extra={"rule": update.rule, "eta": repr(update.eta), "entry": update.entry},
    )
    return PracticeResult(trace, feedback, new_data, entering, weights)


def feedback_data(
    feedback: Feedback, ep: Episode, robot: RobotConfig, confirm_source: str, advice_source: str
) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The feedback's C and A points keyed by source name, only the non-empty ones."""
    (oc, ac, sc), (oa, aa, sa) = feedback.data(ep.obs, ep.act, ep.speed, robot)
    out = {}
    if len(oc):
        out[confirm_source] = (oc, ac, sc)
    if len(oa):
        out[advice_source] = (oa, aa, sa)
    return out
