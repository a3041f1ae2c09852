"""`dwl practice`: the learner's practice (paper Fig. 1), one store transaction per run.

Also what practice shares with `dwl advise` (:mod:`dwl_cli.app.advise`): the output row, the check of a
feedback source's kind and the commit of feedback data.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from dwl_cli import cancel, store
from dwl_cli.app.common import Progress, check_count, check_source_name, domain_of, learner_update, settings_of, store_trust
from dwl_cli.app.settings import PracticeSettings
from dwl_cli.core.advisors import ADVISORS as advisor_registry
from dwl_cli.core.advisors import Advisor, ConfirmAdvisor, RelabelAdvisor, make_advisor, needs_judge
from dwl_cli.core.domain import Domain
from dwl_cli.core.practice import Learner, Teaching, policy_of, practice_run
from dwl_cli.core.values import naming
from dwl_cli.core.weights import normalized_weights
from dwl_cli.errors import InputError
from dwl_cli.files.advice import stretch_json
from dwl_cli.files.loaders import load_profile

GENERIC = ("relabel", "confirm")
"""The advisors of any domain: relabel each run by ``--teacher``'s actions (A), confirm a good run (C)."""
ADVISORS: tuple[str, ...] = tuple(advisor_registry)
"""`dwl advise`'s ``--advisor``: the names of the advisor registry (:data:`dwl_cli.core.advisors.ADVISORS`)."""
PRACTICE_ADVISORS: tuple[str, ...] = (*ADVISORS, *GENERIC)
"""`dwl practice`'s ``--advisor``: :data:`ADVISORS` and :data:`GENERIC`."""


@dataclass(frozen=True)
class PracticeRow:
    """One line of `dwl practice` / `dwl advise` output."""

    run: int
    outcome: str
    steps: int
    distance: float
    mean_speed: float
    reward: float
    weights: dict[str, float]
    share: dict[str, float]
    new_points: dict[str, int]
    ret: float | None = None
    """The run's raw return, on a domain that gives one (then distance and speed are not the domain's)."""

    def as_json(self) -> dict:
        """The row as JSON: with its return and no distance or speed on a domain that gives a return, else
        the racetrack's fields alone."""
        d = asdict(self)
        for key in ("distance", "mean_speed") if self.ret is not None else ("ret",):
            del d[key]
        return d


def _learner_inputs(tx: store.Transaction, path: Path) -> tuple[store.StoreSummary, dict, dict[str, float]]:
    s = tx.summary
    points = tx.points()
    if not any(len(o) for o, _ in points.values()):
        raise InputError(f"{path}: the store has no demonstration data yet. Add some with `dwl demonstrate --store {path}`.")
    return s, points, s.log_weights


def check_kind(s: store.StoreSummary, name: str, kind: str, option: str) -> None:
    for src in s.sources:
        if src.name == name and src.kind != kind:
            raise InputError(f"{option}: source '{name}' is of kind '{src.kind}' in the store, not '{kind}'. Pick another name.")


def commit_feedback(tx: store.Transaction, run_id: int, new_data: dict, kinds: dict[str, str], weights: dict[str, float]) -> dict[str, int]:
    """Add the feedback points (creating sources as they are introduced) and the weights.

    A source of another kind than ``kinds`` says is refused here, in the transaction, as before it: another
    process may have added it since (the transaction then writes nothing)."""
    present = set(tx.summary.source_names)
    for name in new_data:
        check_kind(tx.summary, name, kinds[name], _OPTIONS[kinds[name]])
    for name, (obs, act, steps) in new_data.items():
        if name not in present:
            tx.add_source(name, kinds[name], _KIND_TEXT[kinds[name]], introduced_run=run_id, log_weight=weights[name])
        tx.add_points(name, obs, act, run_id=run_id, steps=steps)
    tx.set_log_weights({k: v for k, v in weights.items() if k in set(tx.summary.source_names)})
    return {name: int(len(v[0])) for name, v in new_data.items()}


_OPTIONS = {"confirmation": "--confirm-source", "advice": "--advice-source"}
"""The option that names the source of each kind of feedback."""

_KIND_TEXT = {
    "confirmation": "teacher-confirmed stretches of the learner's executions",
    "advice": "learner executions corrected by advice operators",
    "teacher": "teacher demonstrations",
}


def practice_row(tx: store.Transaction, run_id: int, ep, new_points: dict[str, int]) -> PracticeRow:
    s = tx.summary
    names = s.source_names
    w = normalized_weights(np.array([s.log_weights[n] for n in names]))
    total = sum(x.n_points for x in s.sources) or 1
    return PracticeRow(
        run_id, ep.outcome, ep.steps, ep.distance, ep.mean_speed, ep.reward,
        dict(zip(names, map(float, w))), {x.name: x.n_points / total for x in s.sources}, new_points, ep.ret,
    )


def teacher_actions(teacher: str, domain: Domain, where: str = "--teacher") -> Callable[[np.ndarray], np.ndarray]:
    """``teacher`` (policy:MODULE:ATTR) as a function obs (d,) -> action (q,) clipped to the domain's action bounds;
    what it does wrong (it does not import, raises, returns another shape) an InputError said of ``where``."""
    from dwl_cli.app.env_demonstrate import checked, load_policy  # lazy: start-up time

    def said(e: InputError) -> InputError:
        return InputError(str(e).replace("--teacher", where, 1))

    try:
        act = checked(load_policy(teacher), teacher, domain.action.dim)
    except InputError as e:
        raise said(e) from None

    def relabelled(obs: np.ndarray) -> np.ndarray:
        try:
            return domain.action.clip(act(obs))
        except InputError as e:
            raise said(e) from None
        except Exception as e:  # the user's own function: said in one line
            raise InputError(f"{where} {teacher}: raised {type(e).__name__} ({e}) on an observation of shape "
                             f"{np.shape(obs)}; fix the policy.") from None

    return relabelled


def _advisor(settings: PracticeSettings, domain: Domain) -> tuple[Advisor, dict]:
    """The advisor ``settings`` name and what its feedback record says of it beside its name."""
    advisor, teacher, min_reward = settings.advisor, settings.teacher, settings.confirm_reward
    if teacher is not None and advisor != "relabel":
        raise InputError(f"--teacher: only the relabel advisor takes a teacher, not the {advisor} advisor; "
                         "leave --teacher out or give --advisor relabel.")
    if min_reward is not None and advisor != "confirm":
        raise InputError(f"--confirm-reward: only the confirm advisor takes it, not the {advisor} advisor; "
                         "leave it out or give --advisor confirm.")
    if advisor == "confirm":
        if min_reward is not None and not (isinstance(min_reward, (int, float)) and 0 <= min_reward <= 1):
            raise InputError(f"--confirm-reward: expected a reward in [0, 1], got {min_reward}.")
        return ConfirmAdvisor(min_reward), {} if min_reward is None else {"confirm_reward": float(min_reward)}
    if advisor == "relabel":
        if teacher is None:
            raise InputError("--teacher: the relabel advisor needs a teacher, policy:MODULE:ATTR (e.g. "
                             "policy:dwl_cli.envs.experts:pendulum); give --teacher.")
        return RelabelAdvisor(teacher_actions(teacher, domain), confirm=False), {"teacher": teacher}
    return make_advisor(advisor, load_profile(settings.judge) if needs_judge(advisor) else None), {}


@cancel.cooperative()  # Ctrl-C stops between runs and steps (dwl_cli.cancel)
def practice(path: Path, settings: PracticeSettings | None = None, /, *, progress: Progress | None = None,
             on_run: Callable[[PracticeRow], None] | None = None, **options: Any) -> list[PracticeRow]:
    """Practice ``settings.runs`` times (paper Fig. 1), committing each run as it finishes.

    Parameters
    ----------
    path : the store.
    settings : a :class:`PracticeSettings`, or its fields as keyword ``options`` (``runs=2, update="local"``).
    progress : called with (runs done, runs) as the practice goes.
    on_run : called with each run's row once it is committed.

    An interrupted practice keeps its finished runs; running it again continues the numbering.  Run ``i``
    of the store draws its numbers from (``seed``, ``i``).
    """
    settings = settings_of(PracticeSettings, settings, options)
    runs, advisor, seed = settings.runs, settings.advisor, settings.seed
    confirm_source, advice_source = settings.confirm_source, settings.advice_source
    check_count(runs, "--runs")
    if advisor not in PRACTICE_ADVISORS:
        raise InputError(f"--advisor: expected one of {', '.join(PRACTICE_ADVISORS)}, got '{advisor}'.")
    update = learner_update(settings)
    check_source_name(confirm_source, "--confirm-source")
    check_source_name(advice_source, "--advice-source")
    if confirm_source == advice_source:
        raise InputError("--confirm-source and --advice-source must differ.")
    s0 = store.read_summary(path)
    check_kind(s0, confirm_source, "confirmation", "--confirm-source")
    check_kind(s0, advice_source, "advice", "--advice-source")
    domain = domain_of(s0)
    advice_giver, about = _advisor(settings, domain)
    teacher = about.get("teacher")
    kinds = {confirm_source: "confirmation", advice_source: "advice"}
    rows: list[PracticeRow] = []
    cancel.saying(lambda n: f"the {n} finished run{'s were' if n != 1 else ' was'} kept" if n
                  else "no run had finished; nothing was written")
    held: dict[tuple, tuple] = {}  # the store's identity -> the last run's policy and the points it added
    if progress:
        progress(0, runs)
    for _ in range(runs):
        cancel.check()
        def change(tx: store.Transaction) -> PracticeRow:
            s, points, log_w = _learner_inputs(tx, path)
            run_id = tx.next_run_id()
            history = [r.history_entry() for r in s.runs if r.kind == "practice"]
            # the policy of the last run, grown by its points; built again if another writer added some
            policy = policy_of(s.policy, points, held.get((s.created, s.dwl_version)))
            res = practice_run(
                Learner(s.policy, points, log_w, history, store_trust(tx, s, update, tuple(points)), policy),
                domain, seed=seed, run_index=run_id, teaching=Teaching(advice_giver, confirm_source, advice_source),
                update=update,
            )
            got = tx.add_run(res.trace)
            assert got == run_id
            new_points = commit_feedback(tx, run_id, res.new_data, kinds, res.log_weights)
            tx.put_record("feedback", {"run": run_id, "advisor": advisor, **about,
                                       "stretches": [stretch_json(x, teacher) for x in res.feedback.stretches]})
            return practice_row(tx, run_id, res.trace.episode, new_points), (s.created, s.dwl_version), (policy, res.new_data)

        with naming({"eta": "--eta"}):  # an update that overflows: said of the option
            row, key, last = store.transaction(path, change, timeout=settings.lock_timeout)
        held = {key: last}  # committed: the next run's points are these and the feedback's, unless another writer's
        rows.append(row)
        if on_run:
            on_run(row)
        if progress:
            progress(len(rows), runs)
    return rows
