"""One practice run of the paper's Fig. 1: execute the DWL policy, an advisor's feedback, adapt the
weights, add the C and A data (a new source enters at the entry weight).  Returns data, never writes."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Literal, Sequence

import numpy as np

from dwl_cli.core.advice import Feedback
from dwl_cli.core.advisors import Advisor, NoAdvisor
from dwl_cli.core.domain import Domain, domain_name
from dwl_cli.core.models import PolicyConfig
from dwl_cli.core.policy import KernelPolicy, scale
from dwl_cli.core.rollout import Batch, Execution, execute_batches
from dwl_cli.core.rules import RuleInput, RunOutcome, get_rule
from dwl_cli.core.rules.local import PlaceTrust, credit_sums, place_trust
from dwl_cli.core.selection import SourceSelection
from dwl_cli.core.types import Episode, RunKind, RunTrace
from dwl_cli.core.values import BadValue
from dwl_cli.core.weights import entry_log_weight, update_log_weights

Points = dict[str, tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class Update:
    """How the weights are adapted after a run: ``eta`` and ``selection`` None take the rule's own; a
    BadValue about the ``update rule``, ``eta``, ``entry weight`` or ``source selection``."""

    rule: str = "paper"
    eta: float | None = None
    entry: Literal["mean", "one"] = "mean"
    selection: SourceSelection | None = None

    def __post_init__(self) -> None:
        r = get_rule(self.rule)
        if self.eta is None:
            object.__setattr__(self, "eta", float(r.eta))
        if self.selection is None:
            object.__setattr__(self, "selection", r.selection)
        if not (isinstance(self.eta, (int, float)) and self.eta > 0 and np.isfinite(self.eta)):
            raise BadValue("eta", f"expected a positive finite number, got {self.eta}.")
        if self.entry not in ("mean", "one"):
            raise BadValue("entry weight", f"expected mean or one, got '{self.entry}'.")
        if r.per_run and not self.selection.per_run:
            raise BadValue("source selection", f"the {r.name} rule credits the source that drove a whole run, "
                                               f"so it needs run; got {self.selection.label}.")

    @property
    def record(self) -> dict[str, str]:
        return {"rule": self.rule, "eta": repr(self.eta), "entry": self.entry, "select": self.selection.label,
                "gamma": repr(self.selection.gamma)}


def has_credits(domain: Domain | None) -> bool:
    """Whether ``domain`` credits each step of a run (``step_credits``), as the ``local`` rule needs."""
    return callable(getattr(domain, "step_credits", None))


def check_credits(update: Update, domain: Domain) -> None:
    """A BadValue about the ``update rule`` if it learns from step credits and ``domain`` gives none."""
    if getattr(get_rule(update.rule), "by_state", False) and not has_credits(domain):
        raise BadValue("update rule", f"the {update.rule} rule credits each step by the racetrack's speed and "
                                      f"failures, and the domain {domain_name(domain)} has no step credits: "
                                      "expected a rule that reads only the run's reward, e.g. softmax-mean.")


def episode_credits(ep: Episode, domain: Domain) -> np.ndarray:
    """c (k,) of an episode's k steps (the domain's ``step_credits``; the racetrack's blame the steps before
    it left the track); a BadValue if the domain gives none."""
    if not has_credits(domain):
        raise BadValue("domain", f"{domain_name(domain)} has no step credits: expected the racetrack.")
    return domain.step_credits(ep)  # type: ignore[attr-defined]


def run_credit(execution: Execution, names: Sequence[str], domain: Domain) -> tuple[tuple[str, float, int], ...]:
    """Its steps' credits per source that drove one, (name, sum, steps); () on a domain without step credits."""
    if not has_credits(domain):
        return ()
    return credit_sums(execution.chosen, episode_credits(execution.episode, domain), names)


def run_steps(execution: Execution, config: PolicyConfig, domain: Domain) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What a state-dependent trust learns from an execution of k steps: scaled obs (k, d), chosen (k,), credits (k,)."""
    ep = execution.episode
    return (scale(ep.obs, config), np.asarray(execution.chosen),
            episode_credits(ep, domain))


def trace_steps(trace: RunTrace, names: Sequence[str], config: PolicyConfig,
                domain: Domain) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`run_steps` of a stored practice trace, its chosen sources renumbered to ``names`` (-1: not one of them)."""
    ep = trace.episode
    where = {n: i for i, n in enumerate(names)}
    index = np.array([where.get(n, -1) for n in trace.source_names], dtype=np.int64)
    chosen = index[np.asarray(trace.chosen, dtype=np.int64)] if len(trace.source_names) else np.zeros(0, np.int64)
    return scale(ep.obs, config), chosen, episode_credits(ep, domain)


def credit_record(update: Update, credit: Sequence[tuple[str, float, int]]) -> dict[str, str]:
    """What a trace records of its steps' credits (JSON ``[[name, sum, steps], ...]``), for a rule that reads them."""
    return {"credit": json.dumps([list(c) for c in credit])} if getattr(get_rule(update.rule), "by_state", False) else {}


def trust_of(update: Update, names: Sequence[str], steps: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> PlaceTrust | None:
    """The state-dependent trust an update's rule learns from ``steps`` (:func:`run_steps`), or None."""
    if not getattr(get_rule(update.rule), "by_state", False):
        return None
    return place_trust(names, steps, update.eta)


def outcome_of(execution: Execution, names: Sequence[str], selection: SourceSelection,
               domain: Domain | None = None) -> RunOutcome:
    """An execution as the next one's rule history sees it (credits only with a ``domain`` that gives them)."""
    ep = execution.episode
    driver = names[execution.driver] if selection.per_run and execution.driver >= 0 else None
    credit = run_credit(execution, names, domain) if domain is not None else ()
    return RunOutcome(float(ep.reward), ep.outcome == "success", driver, credit)


@dataclass(frozen=True)
class PracticeResult:
    """A finished practice run: trace, feedback, ``new_data`` name -> (obs, act, steps), entering sources, log-weights."""

    trace: RunTrace
    feedback: Feedback
    new_data: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]
    new_sources: tuple[tuple[str, str], ...]
    log_weights: dict[str, float] = field(default_factory=dict)


def drive_record(execution: Execution, names: Sequence[str], selection: SourceSelection) -> dict[str, str]:
    """Under run selection, the draw's ``driver`` and its ``q`` (JSON over ``names``), for `dwl check`."""
    if not selection.per_run or execution.driver < 0 or execution.q is None:
        return {}
    return {"driver": names[execution.driver], "q": json.dumps(execution.q[0].tolist())}


def adapt(
    names: Sequence[str],
    log_weights: dict[str, float] | np.ndarray,
    execution: Execution,
    history: Sequence[RunOutcome],
    update: Update,
    domain: Domain | None = None,
) -> np.ndarray:
    """The log-weights (m,) over ``names`` after ``execution`` under the update's rule."""
    lw = np.array([log_weights[n] for n in names] if isinstance(log_weights, dict) else log_weights, dtype=float)
    ep = execution.episode
    run = RuleInput(execution.chosen, execution.p, ep.reward, [o.reward for o in history], update.eta, ep.progress,
                    ep.outcome == "success", tuple(names), tuple(history), update.selection, execution.q,
                    run_credit(execution, names, domain) if domain is not None else ())
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow is refused below, in one line
        after = update_log_weights(lw, run, update.rule)
    if not np.isfinite(after).all():  # eta times a credit past the largest float
        raise BadValue("eta", f"the {update.rule} update with eta {update.eta:g} overflows (a log-weight becomes "
                              f"{after[~np.isfinite(after)][0]}): expected a smaller eta.")
    return after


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


@dataclass(frozen=True)
class Learner:
    """What a practice run starts from: settings, data, log-weights, earlier runs, a rule's trust, the policy."""

    config: PolicyConfig
    points: Points
    log_weights: dict[str, float]
    history: Sequence[RunOutcome] = ()
    trust: PlaceTrust | None = None
    policy: KernelPolicy | None = None
    """The policy of ``points`` if the caller holds it (:func:`policy_of`); None: built here."""


def policy_of(config: PolicyConfig, points: Points,
              held: tuple[KernelPolicy, dict[str, tuple[np.ndarray, ...]]] | None = None) -> KernelPolicy:
    """The policy of ``points``: ``held`` (the policy of their first points, and the points added since, as
    ``PracticeResult.new_data`` gives them) extended, if it adds up to each source of ``points``; else built
    from every point.  The caller vouches that ``held`` is of the same points (sources only grow)."""
    if held is not None:
        policy, new = held
        sizes = {**{n: k + len(new[n][0]) if n in new else k for n, k in policy.sizes.items()},
                 **{n: len(v[0]) for n, v in new.items() if n not in policy.names}}
        if list(sizes.items()) == [(n, len(o)) for n, (o, _) in points.items()] and policy.config == config:
            return policy.extended({n: (o, a) for n, (o, a, *_) in new.items()})
    return KernelPolicy(config, points)


@dataclass(frozen=True)
class Teaching:
    """Who gives feedback on a practice run and the sources its confirmed and advised points go to."""

    advisor: Advisor = NoAdvisor()
    confirm_source: str = "C"
    advice_source: str = "A"


def practice_run(learner: Learner, domain: Domain, *, seed: int, run_index: int,
                 teaching: Teaching = Teaching(), update: Update = Update(), kind: RunKind = "practice") -> PracticeResult:
    """One iteration of Fig. 1 on the learner's data in ``domain``, the source selected as ``update.selection`` says."""
    check_credits(update, domain)
    config, points, log_weights, history = learner.config, learner.points, learner.log_weights, learner.history
    confirm_source, advice_source = teaching.confirm_source, teaching.advice_source
    names = tuple(points)
    policy = KernelPolicy(config, points) if learner.policy is None else learner.policy
    before = np.array([log_weights[n] for n in names], dtype=float)
    batch = Batch(policy, before, seed, [run_index], selection=update.selection, trust=learner.trust)
    ex = execute_batches([batch], domain)[0][0]
    ep = ex.episode
    after = adapt(names, log_weights, ex, history, update, domain)
    feedback = teaching.advisor.feedback(ep, domain)
    new_data = feedback_data(feedback, ep, domain, confirm_source, advice_source)
    kinds = {confirm_source: "confirmation", advice_source: "advice"}
    weights, entering = incorporate(names, after, points, new_data, kinds, update)
    trace = RunTrace(
        kind=kind, episode=ep, seed=seed, run_index=run_index, track=domain_name(domain), driver="dwl",
        chosen=ex.chosen, p=ex.p, source_names=names, log_weights_before=before, log_weights_after=after,
        extra={**update.record, **drive_record(ex, names, update.selection),
               **credit_record(update, run_credit(ex, names, domain))},
    )
    return PracticeResult(trace, feedback, new_data, entering, weights)


def feedback_data(
    feedback: Feedback, ep: Episode, domain: Domain, confirm_source: str, advice_source: str
) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The feedback's new C and A data of an episode in ``domain``, by the sources they go to (empty ones left out)."""
    (oc, ac, sc), (oa, aa, sa) = feedback.data(ep.obs, ep.act, ep.speed, getattr(domain, "robot", None))
    out = {}
    if len(oc):
        out[confirm_source] = (oc, ac, sc)
    if len(oa):
        out[advice_source] = (oa, aa, sa)
    return out
