"""Advisors: who gives feedback on a learner's execution, as an extension point.

An :class:`Advisor` looks at one executed :class:`~dwl_cli.core.types.Episode` on a track and
returns its :class:`~dwl_cli.core.advice.Feedback` (confirmed and advised stretches).  The
registry :data:`ADVISORS` maps the names users give (``dwl practice --advisor NAME``, the
``advisor`` of the stores' feedback records) to factories; :func:`make_advisor` builds one.

* ``scripted``: :func:`~dwl_cli.core.advice.scripted_advice` with a judge profile's eye;
* ``none``: no feedback (the run adds no data; advise it later).

To add an advisor, write a class with ``name``, ``needs_judge`` and ``feedback(episode, track,
robot) -> Feedback`` (in a module of its own if it is more than a few lines) and add it to
:data:`ADVISORS`.  A factory is called with the keyword ``judge`` (a
:class:`~dwl_cli.core.models.TeacherProfile`, or None when its ``needs_judge`` is false).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, ClassVar, Protocol

from dwl_cli.core.advice import Feedback, scripted_advice
from dwl_cli.core.models import RobotConfig, TeacherProfile
from dwl_cli.core.track import Track
from dwl_cli.core.types import Episode
from dwl_cli.core.values import BadValue


class Advisor(Protocol):
    """Feedback on one execution: ``feedback(episode, track, robot) -> Feedback``.

    ``episode`` is the execution as the simulator recorded it (obs (k, 5), act (k, 2), pose
    (k, 3), speed (k,), outcome); every stretch of the feedback must lie within its k steps.
    """

    name: str

    def feedback(self, episode: Episode, track: Track, robot: RobotConfig) -> Feedback:
        ...


@dataclass(frozen=True)
class ScriptedAdvisor:
    """The scripted advisor, judging with ``judge``'s eye (see :func:`scripted_advice`)."""

    judge: TeacherProfile
    name: ClassVar[str] = "scripted"
    needs_judge: ClassVar[bool] = True

    def feedback(self, episode: Episode, track: Track, robot: RobotConfig) -> Feedback:
        return scripted_advice(episode, track, robot, self.judge)


@dataclass(frozen=True)
class NoAdvisor:
    """No feedback: every execution gets an empty :class:`Feedback`."""

    judge: TeacherProfile | None = None
    name: ClassVar[str] = "none"
    needs_judge: ClassVar[bool] = False

    def feedback(self, episode: Episode, track: Track, robot: RobotConfig) -> Feedback:
        return Feedback(())


ADVISORS: dict[str, Callable[..., Advisor]] = {"scripted": ScriptedAdvisor, "none": NoAdvisor}


def needs_judge(name: str) -> bool:
    """Whether the advisor called ``name`` judges with a teacher profile (so the caller loads one)."""
    return bool(getattr(_factory(name), "needs_judge", False))


def make_advisor(name: str, judge: TeacherProfile | None = None) -> Advisor:
    """The advisor called ``name``; a :class:`BadValue` about the ``advisor`` for an unknown name, or
    about the ``judge`` when it needs one and gets none."""
    factory = _factory(name)
    if getattr(factory, "needs_judge", False) and judge is None:
        raise BadValue("judge", f"the {name} advisor needs a judge profile, got none.")
    return factory(judge=judge)


def _factory(name: str) -> Callable[..., Advisor]:
    try:
        return ADVISORS[name]
    except (KeyError, TypeError):
        raise BadValue("advisor", f"expected one of {', '.join(ADVISORS)}, got '{name}'.") from None
