"""`dwl advise`: a person's advice (a file, or marked on the screen) or the scripted advisor's, applied to a
stored practice run."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from dwl_cli import store
from dwl_cli.app.advice_screen import AdviceScreen, advice_session
from dwl_cli.app.common import check_new_file, check_source_name, domain_of, env_refusal, settings_of
from dwl_cli.app.practice import (
    ADVISORS,
    PracticeRow,
    check_kind,
    commit_feedback,
    practice_row,
    teacher_actions,
)
from dwl_cli.app.screens import terminal_for
from dwl_cli.app.settings import AdviseSettings
from dwl_cli.core.advice import Feedback, Stretch, relabel
from dwl_cli.core.advisors import make_advisor
from dwl_cli.core.practice import Update, feedback_data, incorporate
from dwl_cli.core.track import Track
from dwl_cli.core.domain import Domain, domain_name
from dwl_cli.core.types import Episode, RunTrace
from dwl_cli.errors import Aborted, DwlError, InputError
from dwl_cli.files.advice import Entry, Relabel, check_against_run, load_advice, stretch_json, write_advice
from dwl_cli.files.loaders import load_profile


def advise(path: Path, settings: AdviseSettings | None = None, /, **options: Any) -> PracticeRow:
    """Apply a ``file``'s, the terminal's (``interactive``) or the scripted ``advisor``'s advice to practice run
    ``run`` and add the resulting C and A data (only a source entering the data gets a weight).  ``settings``:
    an :class:`AdviseSettings`, or its fields as keyword ``options``."""
    settings = settings_of(AdviseSettings, settings, options)
    if settings.advisor is not None and settings.advisor not in ADVISORS:
        raise InputError(f"--advisor: expected one of {', '.join(ADVISORS)}, got '{settings.advisor}'.")
    scripted = settings.advisor not in (None, "none")
    if settings.interactive:
        if scripted:
            raise InputError("advise: --interactive is your own advice; leave out --advisor.")
        return advise_interactive(path, settings)
    if settings.save is not None:
        raise InputError("--save: only applies with --interactive (an advice file is already a file).")
    if (settings.file is None) == (not scripted):
        raise InputError("advise: give exactly one of --file PATH, --interactive or --advisor scripted.")
    run_id, file = settings.run, settings.file
    _check_sources(path, settings, any_domain=file is not None)
    stretches = load_advice(Path(file), run_id)[run_id] if file is not None else None
    judge_profile = load_profile(settings.judge) if file is None else None
    return _apply(path, settings, stretches, file, "file" if file else "scripted", judge_profile)


def advise_interactive(path: Path, settings: AdviseSettings | None = None, /, **options: Any) -> PracticeRow:
    """A person marks the stretches of run ``run`` on the terminal (starting from ``file``'s); Enter applies them
    (after writing them to ``save``, if given), ``q`` writes nothing (:class:`~dwl_cli.errors.Aborted`)."""
    settings = settings_of(AdviseSettings, settings, options)
    run_id, advice_file, save = settings.run, settings.file, settings.save
    _check_sources(path, settings)
    if save is not None:
        save = Path(save)
        check_new_file(save, "--save", "an advice file", path)
    trace = store.read_run(path, run_id)
    _check_advisable(trace, run_id, store.read_records(path, "feedback"))
    initial: list[Stretch] = []
    if advice_file is not None:
        initial = load_advice(Path(advice_file), run_id)[run_id]
        if relabels := [x for x in initial if isinstance(x, Relabel)]:
            raise InputError(f"{advice_file}: entry {relabels[0].entry}: field 'relabel': a teacher's relabelling is "
                             "applied with --file, not marked on the screen; leave --interactive out.")
        check_against_run(initial, run_id, trace.episode.steps, Path(advice_file))
    term = terminal_for("--interactive", "Scripts apply an advice file instead: dwl advise --run ID --file PATH.")
    view = AdviceScreen(trace, Track(store.read_summary(path).track), run_id, initial)
    with term:
        stretches = advice_session(term, view)
    if stretches is None:
        raise Aborted(f"advice on run {run_id} not applied (q); nothing was written.")
    if save is not None:
        write_advice(save, run_id, stretches)
    try:
        return _apply(path, settings, stretches, save or "the marked stretches", "interactive", None)
    except DwlError as e:
        if save is not None:  # the marks are not lost
            e.args = (f"{e} The stretches are in {save}; `dwl advise --run {run_id} --file {save}` applies them.",)
        raise


def _check_sources(path: Path, settings: AdviseSettings, any_domain: bool = False) -> None:
    """Refuse the source names, and (unless ``any_domain``, an advice file's) a store of a Gymnasium env."""
    check_source_name(settings.confirm_source, "--confirm-source")
    check_source_name(settings.advice_source, "--advice-source")
    s0 = store.read_summary(path)
    if not any_domain:
        env_refusal(s0, path, "advise --advisor scripted or --interactive")
    check_kind(s0, settings.confirm_source, "confirmation", "--confirm-source")
    check_kind(s0, settings.advice_source, "advice", "--advice-source")


def _check_advisable(trace: RunTrace, run_id: int, feedback: list[dict]) -> None:
    """Refuse advice on a run that is not a practice run, or that has feedback already."""
    if trace.kind != "practice":
        raise InputError(f"--run: run {run_id} is a {trace.kind} run; advice applies to the learner's practice runs.")
    done = [r for r in feedback if r["run"] == run_id and r["stretches"]]
    if done:
        raise InputError(f"--run: run {run_id} already has feedback ({len(done[0]['stretches'])} stretches); advising it again would add its data twice.")


def _relabelled(entries: list[Entry], ep: Episode, domain: Domain, label: Path | str) -> list[Stretch]:
    """The stretches of ``entries``, a :class:`Relabel` one's actions its teacher's on the run's states; an
    operator refused on a domain without the racetrack's robot."""
    out, teachers = [], {}
    for x in entries:
        where = f"{label}: entry {x.entry}"
        if isinstance(x, Relabel):
            if x.teacher not in teachers:
                teachers[x.teacher] = teacher_actions(x.teacher, domain, f"{where}: field 'relabel'")
            (got,) = relabel(ep, teachers[x.teacher], [(x.start, x.end)]).stretches
            out.append(replace(got, entry=x.entry))
        elif x.kind == "advice" and getattr(domain, "robot", None) is None:
            raise InputError(f"{where}: field 'operator': the {x.operator} operator is the racetrack's, and this "
                             f"store is of env '{domain_name(domain)}'; use \"relabel\": \"policy:MODULE:ATTR\" or "
                             "\"confirm\": true. Fix the file and run again.")
        else:
            out.append(x)
    return out


def _apply(path: Path, settings: AdviseSettings, stretches: list[Entry] | None, label: Path | str | None,
           advisor: str, judge_profile) -> PracticeRow:
    """The feedback (``stretches``, named ``label`` in messages; or the scripted advisor's) on run ``settings.run``
    added in one transaction, recorded as from ``advisor``."""
    run_id, confirm_source, advice_source = settings.run, settings.confirm_source, settings.advice_source
    kinds = {confirm_source: "confirmation", advice_source: "advice"}
    def change(tx: store.Transaction) -> PracticeRow:
        trace = tx.run(run_id)
        _check_advisable(trace, run_id, tx.records("feedback"))
        ep = trace.episode
        s = tx.summary
        domain = domain_of(s)
        if stretches is not None:
            check_against_run(stretches, run_id, ep.steps, label)  # type: ignore[arg-type]
            feedback = Feedback(tuple(_relabelled(stretches, ep, domain, label)))  # type: ignore[arg-type]
        else:
            feedback = make_advisor("scripted", judge_profile).feedback(ep, domain)
        new_data = feedback_data(feedback, ep, domain, confirm_source, advice_source)
        points = tx.points()
        names = s.source_names
        lw = np.array([s.log_weights[n] for n in names])
        weights, _ = incorporate(names, lw, points, new_data, kinds, Update())
        new_points = commit_feedback(tx, run_id, new_data, kinds, weights)
        teacher_at = {x.start: x.teacher for x in stretches or () if isinstance(x, Relabel)}
        tx.put_record("feedback", {"run": run_id, "advisor": advisor,
                                   "stretches": [stretch_json(x, teacher_at.get(x.start)) for x in feedback.stretches]})
        return practice_row(tx, run_id, ep, new_points)

    return store.transaction(path, change, timeout=settings.lock_timeout)
