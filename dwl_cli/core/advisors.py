"""Advisors: who gives feedback on a learner's execution; :data:`ADVISORS` maps ``--advisor`` names to
factories called with ``judge`` (a profile or None).  :class:`RelabelAdvisor` and :class:`ConfirmAdvisor` are for
any domain, made with their teacher or reward criterion (not in the registry)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, ClassVar, Protocol

import numpy as np

from dwl_cli.core.advice import Feedback, confirm_run, relabel, scripted_advice
from dwl_cli.core.domain import Domain, racetrack_of
from dwl_cli.core.models import TeacherProfile
from dwl_cli.core.types import Episode
from dwl_cli.core.values import BadValue


class Advisor(Protocol):
    """Feedback on one execution in a domain: ``feedback(episode, domain) -> Feedback``, stretches within its steps."""

    name: str

    def feedback(self, episode: Episode, domain: Domain) -> Feedback:
        ...


@dataclass(frozen=True)
class ScriptedAdvisor:
    """The scripted advisor, judging with ``judge``'s eye (see :func:`scripted_advice`)."""

    judge: TeacherProfile
    name: ClassVar[str] = "scripted"
    needs_judge: ClassVar[bool] = True

    def feedback(self, episode: Episode, domain: Domain) -> Feedback:
        """:func:`scripted_advice` on the racetrack (an InputError on another domain)."""
        race = racetrack_of(domain, "the scripted advisor")
        return scripted_advice(episode, race.track, race.robot, self.judge)


@dataclass(frozen=True)
class NoAdvisor:
    """No feedback: every execution gets an empty :class:`Feedback`."""

    judge: TeacherProfile | None = None
    name: ClassVar[str] = "none"
    needs_judge: ClassVar[bool] = False

    def feedback(self, episode: Episode, domain: Domain) -> Feedback:
        return Feedback(())


@dataclass(frozen=True)
class RelabelAdvisor:
    """Any domain's advisor: a run that :func:`~dwl_cli.core.advice.confirm_run` confirms (success, or a
    reward of at least ``min_reward``) is confirmed whole, and any other run relabelled whole by ``teacher``
    (obs (d,) -> action (q,)) with :func:`~dwl_cli.core.advice.relabel`; ``confirm=False`` relabels every run,
    as DAgger does.  The domain is not used."""

    teacher: Callable[[np.ndarray], np.ndarray]
    min_reward: float | None = None
    confirm: bool = True
    name: ClassVar[str] = "relabel"
    needs_judge: ClassVar[bool] = False

    def feedback(self, episode: Episode, domain: Domain | None = None) -> Feedback:
        confirmed = confirm_run(episode, self.min_reward) if self.confirm else Feedback(())
        return confirmed if confirmed.stretches else relabel(episode, self.teacher)


@dataclass(frozen=True)
class ConfirmAdvisor:
    """Any domain's confirming advisor: :func:`~dwl_cli.core.advice.confirm_run` confirms a run whole if it
    succeeded, or if its reward in [0, 1] is at least ``min_reward``; no other feedback."""

    min_reward: float | None = None
    name: ClassVar[str] = "confirm"
    needs_judge: ClassVar[bool] = False

    def feedback(self, episode: Episode, domain: Domain | None = None) -> Feedback:
        return confirm_run(episode, self.min_reward)


ADVISORS: dict[str, Callable[..., Advisor]] = {"scripted": ScriptedAdvisor, "none": NoAdvisor}


def needs_judge(name: str) -> bool:
    return bool(getattr(_factory(name), "needs_judge", False))


def make_advisor(name: str, judge: TeacherProfile | None = None) -> Advisor:
    """The advisor called ``name``; BadValue about the ``advisor`` (unknown) or the ``judge`` (missing)."""
    factory = _factory(name)
    if getattr(factory, "needs_judge", False) and judge is None:
        raise BadValue("judge", f"the {name} advisor needs a judge profile, got none.")
    return factory(judge=judge)


def _factory(name: str) -> Callable[..., Advisor]:
    try:
        return ADVISORS[name]
    except (KeyError, TypeError):
        raise BadValue("advisor", f"expected one of {', '.join(ADVISORS)}, got '{name}'.") from None
